"""Camera presets that frame the biped in the canvas the browser reports.

The lab docks its panels (controls on the right, figures on the left), so the 3D canvas is
exactly the part of the window they leave free, and viser reports its size with every
camera message. A preset is a viewing direction, a field of view and the geoms to frame;
``frame`` finds the distance at which their corners (from the compiled MuJoCo model) all
project inside the canvas with a margin, so the view holds at any window size. ``project``
is the pinhole model of three.js's perspective camera (vertical field of view, square
pixels), the same the browser draws with.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

MARGIN = 0.05  # of the canvas' width and height, kept clear around what a preset frames


@dataclass(frozen=True)
class View:
    """A camera pose (world frame, m) and vertical field of view (rad)."""

    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    fov: float
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)


@dataclass(frozen=True)
class Preset:
    """A view direction (azimuth from +x towards +y, elevation; rad), field of view (rad)
    and which geoms to frame ("body": the whole biped; "feet": the feet)."""

    azimuth: float
    elevation: float
    fov: float
    subject: str = "body"
    margin: float = MARGIN  # of the canvas kept clear around the subject


PRESETS = {
    # In front of the right shoulder, a little above the hips: both feet apart on the screen,
    # the forward CoP shifts across it, and the whole body from head to soles.
    "Whole body": Preset(math.radians(-40), math.radians(22), math.radians(40)),
    # Both feet with their markers and the lower legs around them.
    "Feet close-up": Preset(math.radians(-35), math.radians(38), math.radians(40), "feet", 0.22),
    "Side": Preset(math.radians(-90), math.radians(8), math.radians(45)),
    "From the front": Preset(math.radians(0), math.radians(8), math.radians(45)),
}
DEFAULT_VIEW = "Whole body"


def geom_corners(model, data, subject: str = "body") -> np.ndarray:
    """World corners of the bounding boxes of the model's visual geoms (group 2): all of
    them ("body") or the feet's ("feet"), at the pose in ``data``. [N, 3], m."""
    import mujoco

    G = mujoco.mjtGeom
    out = []
    for g in range(model.ngeom):
        if int(model.geom_group[g]) != 2:
            continue
        name = model.geom(g).name
        if subject == "feet" and "foot" not in name:
            continue
        kind, size = int(model.geom_type[g]), model.geom_size[g]
        if kind == G.mjGEOM_BOX:
            half = np.array(size[:3])
        elif kind == G.mjGEOM_SPHERE:
            half = np.full(3, size[0])
        elif kind == G.mjGEOM_CAPSULE:
            half = np.array([size[0], size[0], size[1] + size[0]])
        else:
            continue
        R = data.geom_xmat[g].reshape(3, 3)
        c = data.geom_xpos[g]
        for sign in itertools.product((-1.0, 1.0), repeat=3):
            out.append(c + R @ (np.array(sign) * half))
    return np.array(out)


def basis(view: View) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(right, up, forward) unit vectors of the camera."""
    f = np.subtract(view.look_at, view.position).astype(float)
    f /= np.linalg.norm(f)
    r = np.cross(f, view.up)
    r /= np.linalg.norm(r)
    return r, np.cross(r, f), f


def project(points: np.ndarray, view: View, width: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (x right, y down; [N, 2]) and depths (m, > 0 in front) of world
    ``points`` [N, 3] on a canvas of ``width`` x ``height`` CSS pixels."""
    r, u, f = basis(view)
    v = np.asarray(points, float) - np.asarray(view.position, float)
    x, y, z = v @ r, v @ u, v @ f
    k = (height / 2) / math.tan(view.fov / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        px = np.c_[width / 2 + x / z * k, height / 2 - y / z * k]
    return px, z


def inside(points: np.ndarray, view: View, width: float, height: float, margin: float = 0.0) -> bool:
    """Whether every point projects in front of the camera and inside the canvas, ``margin``
    (a fraction of width and height) clear of its edges."""
    px, z = project(points, view, width, height)
    mx, my = margin * width, margin * height
    return bool(
        (z > 0.05).all()
        and (px[:, 0] >= mx).all()
        and (px[:, 0] <= width - mx).all()
        and (px[:, 1] >= my).all()
        and (px[:, 1] <= height - my).all()
    )


def frame(
    points: np.ndarray, preset: Preset, width: float, height: float, margin: float | None = None
) -> View:
    """The view along ``preset``'s direction that holds ``points`` inside the canvas with
    ``margin`` (default: the preset's), as close as it can: the look-at point is their box's centre and the distance
    is found by bisection (it only has to grow for the points to fit)."""
    lo_pt, hi_pt = points.min(axis=0), points.max(axis=0)
    target = (lo_pt + hi_pt) / 2
    d = np.array(
        [
            math.cos(preset.elevation) * math.cos(preset.azimuth),
            math.cos(preset.elevation) * math.sin(preset.azimuth),
            math.sin(preset.elevation),
        ]
    )
    width, height = max(float(width), 1.0), max(float(height), 1.0)
    margin = preset.margin if margin is None else margin

    def view(dist: float) -> View:
        return View(tuple(target + dist * d), tuple(target), preset.fov)

    near, far = 0.05, 100.0
    for _ in range(40):
        mid = (near + far) / 2
        if inside(points, view(mid), width, height, margin):
            far = mid
        else:
            near = mid
    return view(far)
