"""The lab's 3D scene: the biped built once from the compiled MuJoCo model's geoms, and per
frame the bodies' poses and the markers (CoP spheres, force arrows, joint CoP, contact labels).

``Scene`` works on any viser ``SceneApi``: a client's (``client.scene``, one student) or a
server's (``server.scene``, broadcast to every viewer of a session). ``draw`` only collects
what changed since it last sent it as ``(handle, property, value)`` operations; the caller
applies them in one ``atomic()`` block, so a biped in quiet stance costs nearly nothing to show.

Markers: each foot's centre of pressure (left blue, right orange, the same colours in the
plots and the readout), the ground-reaction force arrow from it (1 m per ``GRF_SCALE`` N),
and the joint CoP (dark). CoP offsets from the ankle are drawn magnified (``×N``, stated in
the scene), the readout gives them in mm.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from footlab.server.content import AIRBORNE, COLOURS, JOINT, ROCKING
from footlab.server.session import Frame, LabSession
from footlab.sim.biped import FEET

GRF_SCALE = 500.0  # N per metre of arrow (a foot's quiet-stance load, ~140 N, is 0.28 m)
FOOT_OPACITY, LEG_OPACITY = 0.45, 0.6
DEFAULT_MAGNIFICATION = 20.0
# What moved less than this since it was last sent is not re-sent: a body's pose (m;
# quaternion components, ~2x rad) and a CoP marker (m, drawn magnified). From the initial
# camera (2.6 m away, 57° field of view) one pixel of a 720-pixel-high view is ~4 mm, so
# these are 1/20 and 1/4 of a pixel: nothing visible is lost, and a session in slow motion
# costs a fraction of the encoding and bandwidth.
POSE_TOL = (2e-4, 1e-4)
MARKER_TOL = 1e-3

Put = Callable[[tuple[object, str, object]], None]  # collects one (handle, property, value)


class Scene:
    """The biped and its markers in one viser scene, drawn from a session's frames."""

    def __init__(self, scene, session: LabSession) -> None:
        self.sc, self.session = scene, session
        self.magnification = DEFAULT_MAGNIFICATION
        self.show_markers = self.show_arrows = True
        self._sent: dict[str, list[float] | bool] = {}  # last value sent per node property
        self._contact = dict.fromkeys(FEET, "flat")
        self._build()

    def resend(self) -> None:
        """Forget what was sent: the next ``draw`` sends every marker again."""
        self._sent.clear()

    # -- built once ------------------------------------------------------------------------
    def _build(self) -> None:
        import mujoco

        sc, m = self.sc, self.session.sim.model
        sc.add_grid("/floor", width=4.0, height=4.0, cell_size=0.1, section_size=0.5, position=(0, 0, 0))
        self.frames = {}
        for b in range(1, m.nbody):
            name = m.body(b).name
            self.frames[name] = sc.add_frame(f"/biped/{name}", show_axes=False)
        self.foot_geoms: dict[str, object] = {}
        self.foot_rgb: dict[str, tuple[int, int, int]] = {}
        G = mujoco.mjtGeom
        for g in range(m.ngeom):
            name, body = m.geom(g).name, m.body(int(m.geom_bodyid[g])).name
            group = int(m.geom_group[g])
            if body == "world" or group == 3:  # floor (the grid) and collision shapes
                continue
            rgb = tuple(int(255 * v) for v in m.geom_rgba[g][:3])
            pos, quat, size = m.geom_pos[g], m.geom_quat[g], m.geom_size[g]
            path = f"/biped/{body}/{name}"
            kind = int(m.geom_type[g])
            # Feet and legs see-through: the CoP markers and force arrows are inside them.
            see = (
                {"opacity": FOOT_OPACITY}
                if "foot" in name
                else {"opacity": LEG_OPACITY}
                if "leg" in name
                else {}
            )
            if kind == G.mjGEOM_BOX:
                h = sc.add_box(path, color=rgb, dimensions=tuple(2 * size), position=pos, wxyz=quat, **see)
                if name.endswith("_foot_visual"):
                    self.foot_geoms[name.split("_")[0]] = h
                    self.foot_rgb[name.split("_")[0]] = rgb
            elif kind == G.mjGEOM_SPHERE:
                sc.add_icosphere(path, radius=float(size[0]), color=rgb, position=pos, wxyz=quat)
            elif kind == G.mjGEOM_CAPSULE:
                r, half = float(size[0]), float(size[1])
                sc.add_cylinder(path, radius=r, height=2 * half, color=rgb, position=pos, wxyz=quat, **see)
                axis = np.zeros(3)
                mujoco.mju_rotVecQuat(axis, np.array([0.0, 0.0, half]), quat)
                sc.add_icosphere(f"{path}_top", radius=r, color=rgb, position=pos + axis, **see)
                sc.add_icosphere(f"{path}_bottom", radius=r, color=rgb, position=pos - axis, **see)
        # Feet outlines on the floor: the soles' contact regions (redrawn on support changes).
        self.outline = sc.add_line_segments(
            "/markers/soles", points=self.sole_segments(), colors=(90, 90, 90), thickness=0.004
        )
        self.cop_nodes = {
            f: sc.add_icosphere(f"/markers/cop_{f}", radius=0.02, color=COLOURS[f], position=(0, 0, 0.004))
            for f in FEET
        }
        self.joint_node = sc.add_cylinder(
            "/markers/cop_joint", radius=0.03, height=0.006, color=JOINT, position=(0, 0, 0.003)
        )
        self.arrows = {
            f: sc.add_arrows(
                f"/markers/grf_{f}",
                points=np.zeros((1, 2, 3)),
                colors=COLOURS[f],
                shaft_radius=0.006,
                head_radius=0.014,
                head_length=0.04,
            )
            for f in FEET
        }
        self.mag_label = sc.add_label(
            "/markers/magnification", self.mag_text(), position=(0.0, -0.35, 0.02), anchor="top-center"
        )
        self.contact_labels = {
            f: sc.add_label(f"/markers/contact_{f}", "", position=(0.0, 0.0, 0.25), visible=False)
            for f in FEET
        }

    def mag_text(self) -> str:
        return f"CoP offsets drawn ×{self.magnification:g}"

    def set_magnification(self, value: float) -> None:
        self.magnification = float(value)
        self.mag_label.text = self.mag_text()

    def sole_segments(self) -> np.ndarray:
        """Rectangles of the two collision soles at floor level, world frame (feet at home)."""
        m = self.session.sim.model
        segs = []
        for f in FEET:
            g = m.geom(f"{f}_foot").id
            hx, hy = m.geom_size[g][:2]
            cx = m.geom_pos[g][0]
            cy = m.body_pos[m.body(f"{f}_foot").id][1]
            pts = [(cx - hx, cy - hy), (cx + hx, cy - hy), (cx + hx, cy + hy), (cx - hx, cy + hy)]
            for i in range(4):
                a, b = pts[i], pts[(i + 1) % 4]
                segs.append([(a[0], a[1], 0.002), (b[0], b[1], 0.002)])
        return np.array(segs)

    def redraw_soles(self) -> None:
        self.outline.points = self.sole_segments()

    # -- per frame ------------------------------------------------------------------------
    def _changed(self, key: str, value: list[float], tol: float) -> bool:
        """Whether ``value`` (a list of floats) moved more than ``tol`` from what was last
        sent under ``key``; if so it is remembered as sent. Plain floats: numpy on 3- and
        4-vectors costs more than the comparison itself, every node, every frame."""
        old = self._sent.get(key)
        if old is not None and len(old) == len(value):
            for a, b in zip(old, value):
                if abs(a - b) > tol or a != a or b != b:
                    break
            else:
                return False
        self._sent[key] = value
        return True

    def draw(self, f: Frame, put: Put) -> None:
        """Collect, through ``put``, the operations that bring the scene to frame ``f``."""
        for name, node in self.frames.items():
            pos, quat = f.poses[name]
            if name.endswith("_support"):  # parked below the floor unless a scenario raised it
                up = bool(pos[2] > -0.5)
                self._set_visible(node, f"{name}.v", up, put)
                if not up:
                    continue
            if self._changed(f"{name}.p", pos.tolist(), POSE_TOL[0]):
                put((node, "position", pos))
            if self._changed(f"{name}.q", quat.tolist(), POSE_TOL[1]):
                put((node, "wxyz", quat))
        mag = self.magnification
        for foot in FEET:
            ankle = f.poses[f"{foot}_foot"][0]
            cop = f.cop[foot]
            on = math.isfinite(cop) and self.show_markers
            x, y = float(ankle[0] + mag * cop) if on else 0.0, float(ankle[1])
            self._set_visible(self.cop_nodes[foot], f"cop_{foot}.v", on, put)
            if on and self._changed(f"cop_{foot}.p", [x, y, 0.006], MARKER_TOL):
                put((self.cop_nodes[foot], "position", np.array([x, y, 0.006])))
            arrow_on = on and self.show_arrows
            self._set_visible(self.arrows[foot], f"grf_{foot}.v", arrow_on, put)
            if arrow_on:
                tip = (f.grf[foot] / GRF_SCALE).tolist()
                end = [x + tip[0], y + tip[1], 0.006 + tip[2]]
                if self._changed(f"grf_{foot}.pts", [x, y, 0.006, *end], 2e-3):
                    put((self.arrows[foot], "points", np.array([[[x, y, 0.006], end]])))
            self._show_contact(foot, f.contact[foot], ankle, put)
        joint_on = math.isfinite(f.cop_joint) and self.show_markers
        self._set_visible(self.joint_node, "joint.v", joint_on, put)
        if joint_on:
            mid = 0.5 * (f.poses["left_foot"][0][0] + f.poses["right_foot"][0][0])
            x = float(mid + mag * f.cop_joint)
            if self._changed("joint.p", [x, 0.0, 0.003], MARKER_TOL):
                put((self.joint_node, "position", np.array([x, 0.0, 0.003])))

    def _set_visible(self, node, key: str, on: bool, put: Put) -> None:
        if self._sent.get(key) != on:
            self._sent[key] = on
            put((node, "visible", on))

    def _show_contact(self, foot: str, state: str, ankle: np.ndarray, put: Put) -> None:
        if state == self._contact[foot]:
            if state != "flat" and self._changed(f"label_{foot}.p", ankle.tolist(), 0.01):
                put((self.contact_labels[foot], "position", (ankle[0], ankle[1], 0.3)))
            return
        self._contact[foot] = state
        rgb = {"flat": self.foot_rgb[foot], "air": AIRBORNE}.get(state, ROCKING)
        put((self.foot_geoms[foot], "color", rgb))
        label = self.contact_labels[foot]
        put((label, "visible", state != "flat"))
        if state != "flat":
            put((label, "text", f"{foot}: {'in the air' if state == 'air' else 'on its ' + state}"))
            put((label, "position", (ankle[0], ankle[1], 0.3)))
