"""The lab's 3D scene: the biped built once from the compiled MuJoCo model's geoms, and per
frame the bodies' poses and the markers (CoP markers, force arrows, joint CoP, the push,
contact labels).

``Scene`` works on any viser ``SceneApi``: a client's (``client.scene``, one student) or a
server's (``server.scene``, broadcast to every viewer of a session). ``draw`` only collects
what changed since it last sent it as ``(handle, property, value)`` operations; the caller
applies them in one ``atomic()`` block, so a biped in quiet stance costs nearly nothing to show.

Markers: each foot's centre of pressure is a bead on its sole (left blue, right orange, the
same colours in the plots, the force plate and the readout), with the ground-reaction
force arrow from it (1 m per ``GRF_SCALE`` N); the joint CoP is a dark disc. A CoP offset
of a few mm would not move a marker visibly, so offsets are magnified near the ankle and
compressed towards the edges (``marker_offset``): a marker is always on its own sole, and
reaches the edge of the foot's support exactly when the CoP does. A foot whose CoP is at
an edge of its support gets a strong yellow bar along that edge (the axis it can only turn
about), a foot in the air turns red. A push shows as an arrow at the height it acts.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from footlab.server.camera import DEFAULT_VIEW, PRESETS, View, frame, geom_corners
from footlab.server.content import AIRBORNE, COLOURS, JOINT, ROCKING, signed
from footlab.server.session import Frame, LabSession
from footlab.sim.biped import FEET, BipedParams, build

GRF_SCALE = 500.0  # N per metre of arrow (a foot's quiet-stance load, ~140 N, is 0.28 m)
FOOT_OPACITY, LEG_OPACITY, EDGE_OPACITY = 0.3, 0.25, 0.7
# Display colours that differ from the model's: the feet in their own colours (light), and a
# neutral torso, so that blue and orange mean the left and right foot only.
FOOT_TINT = {"left": (150, 190, 225), "right": (250, 200, 150)}
TORSO = (120, 128, 138)
DEFAULT_MAGNIFICATION = 20.0
PUSH_COLOUR = (142, 68, 173)
PUSH_ARROW = 0.5  # m: a push's arrow (its size is in its label)
BEAD = 0.025  # m, radius of a CoP marker (the sole is 8 cm wide)
EDGE_BAR = 0.012  # m, radius of the bar along the edge a foot rocks about
# What moved less than this since it was last sent is not re-sent: a body's pose (m;
# quaternion components, ~2x rad) and a CoP marker (m). A pixel of the default view is
# ~3 mm at the feet, so these are a fraction of a pixel: nothing visible is lost, and a
# session in slow motion costs a fraction of the encoding and bandwidth.
POSE_TOL = (2e-4, 1e-4)
MARKER_TOL = 1e-3
LABEL_SCALE = 1.3  # scene labels a little larger than viser's default: they are read from afar
LABEL_EVERY = 3  # frames between updates of the feet's CoP labels (~10 Hz at the scene rate)

Put = Callable[[tuple[object, str, object]], None]  # collects one (handle, property, value)


def marker_offset(cop: float, heel: float, toe: float, magnification: float) -> float:
    """Where a CoP ``cop`` m forward of the ankle is drawn, m forward of the ankle: ×
    ``magnification`` near the ankle, then compressed logarithmically so that the support's
    ``heel`` (< 0) and ``toe`` (> 0) edges map onto themselves. Monotonic; never past an edge."""
    edge = toe if cop >= 0 else heel
    if magnification <= 1.0 or edge == 0:
        return max(min(cop, toe), heel)
    u = min(cop / edge, 1.0)  # 0 at the ankle, 1 at the edge
    k = _log_gain(magnification)
    return edge * math.log1p(k * u) / math.log1p(k)


_GAINS: dict[float, float] = {}


def _log_gain(magnification: float) -> float:
    """k with k / ln(1 + k) = magnification: the slope of ln(1 + k u) / ln(1 + k) at u = 0."""
    k = _GAINS.get(magnification)
    if k is None:
        lo, hi = 1e-9, 1e9
        for _ in range(100):
            mid = math.sqrt(lo * hi)
            if mid / math.log1p(mid) < magnification:
                lo = mid
            else:
                hi = mid
        k = _GAINS[magnification] = math.sqrt(lo * hi)
    return k


def initial_view(params: BipedParams | None = None, width: float = 574, height: float = 768) -> View:
    """The default view for a canvas of ``width`` x ``height`` (what the panels leave of a
    1366 x 768 window): every browser starts there, before its own canvas is known."""
    import mujoco

    model = build(params or BipedParams())
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return frame(geom_corners(model, data), PRESETS[DEFAULT_VIEW], width, height)


class Scene:
    """The biped and its markers in one viser scene, drawn from a session's frames."""

    def __init__(self, scene, session: LabSession) -> None:
        self.sc, self.session = scene, session
        self.magnification = DEFAULT_MAGNIFICATION
        self.show_markers = self.show_arrows = True
        self._sent: dict[str, list[float] | bool | str] = {}  # last value sent per node property
        self._contact = dict.fromkeys(FEET, "flat")
        self._frames = 0
        self._support = dict(session.support)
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
        self._keys = {n: (f"{n}.v", f"{n}.p", f"{n}.q") for n in self.frames}  # ``_sent``'s, made once
        self.foot_geoms: dict[str, object] = {}
        self.foot_rgb: dict[str, tuple[int, int, int]] = {}
        G = mujoco.mjtGeom
        for g in range(m.ngeom):
            name, body = m.geom(g).name, m.body(int(m.geom_bodyid[g])).name
            group = int(m.geom_group[g])
            if body == "world" or group == 3:  # floor (the grid) and collision shapes
                continue
            rgb = tuple(int(255 * v) for v in m.geom_rgba[g][:3])
            if name.endswith("_foot_visual"):
                rgb = FOOT_TINT[name.split("_")[0]]
            elif name == "torso":
                rgb = TORSO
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
        # Soles' contact regions on the floor (redrawn on support changes).
        self.outline = sc.add_line_segments(
            "/markers/soles", points=self.sole_segments(), colors=(90, 90, 90), thickness=0.004
        )
        self.cop_nodes = {
            f: sc.add_icosphere(f"/markers/cop_{f}", radius=BEAD, color=COLOURS[f], position=(0, 0, BEAD))
            for f in FEET
        }
        across = (math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0)  # a cylinder along y
        width = float(self.session.params.foot_width)
        self.edge_bars = {
            f: sc.add_cylinder(
                f"/markers/edge_{f}", radius=EDGE_BAR, height=width, color=ROCKING, wxyz=across, visible=False
            )
            for f in FEET
        }
        self.joint_node = sc.add_cylinder(
            "/markers/cop_joint", radius=0.025, height=0.006, color=JOINT, position=(0, 0, 0.003)
        )
        self.arrows = {
            f: sc.add_arrows(
                f"/markers/grf_{f}",
                points=np.zeros((1, 2, 3)),
                colors=COLOURS[f],
                shaft_radius=0.012,
                head_radius=0.03,
                head_length=0.06,
            )
            for f in FEET
        }
        self.push_arrow = sc.add_arrows(
            "/markers/push",
            points=np.zeros((1, 2, 3)),
            colors=PUSH_COLOUR,
            shaft_radius=0.015,
            head_radius=0.04,
            head_length=0.1,
            visible=False,
        )
        big = {"font_screen_scale": LABEL_SCALE}
        self.push_label = sc.add_label("/markers/push_label", "", position=(0, 0, 1.5), visible=False, **big)
        self.mag_label = sc.add_label(
            "/markers/magnification", self.mag_text(), position=(0.25, 0.0, 0.0), anchor="top-center"
        )
        self.contact_labels = {  # each foot's CoP and state, beside it
            f: sc.add_label(
                f"/markers/contact_{f}",
                "",
                position=(0.0, 0.0, 0.25),
                anchor="center-left" if f == "left" else "center-right",
                **big,
            )
            for f in FEET
        }

    def mag_text(self) -> str:
        if self.magnification <= 1:
            return "CoP markers true to scale"
        return f"CoP markers ×{self.magnification:g} near the ankle (log scale: the edges are true)"

    def set_magnification(self, value: float) -> None:
        self.magnification = float(value)
        self.mag_label.text = self.mag_text()
        self.resend()

    def set_label_scale(self, scale: float) -> None:
        """Scene labels ``scale`` times their size (the Large text option)."""
        self.label_scale = float(scale)
        for lab in (self.push_label, *self.contact_labels.values()):
            lab.font_screen_scale = LABEL_SCALE * self.label_scale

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
            v, p, q = self._keys[name]
            if name.endswith("_support"):  # parked below the floor unless a scenario raised it
                up = bool(pos[2] > -0.5)
                self._set_visible(node, v, up, put)
                if not up:
                    continue
            if self._changed(p, pos.tolist(), POSE_TOL[0]):
                put((node, "position", pos))
            if self._changed(q, quat.tolist(), POSE_TOL[1]):
                put((node, "wxyz", quat))
        if f.support != self._support:  # a support change: the soles' outlines follow
            self._support = dict(f.support)
            put((self.outline, "points", self.sole_segments()))
        mag = self.magnification
        half = self.session.params.foot_length / 2
        for foot in FEET:
            ankle = f.poses[f"{foot}_foot"][0]
            cop = f.cop[foot]
            on = math.isfinite(cop) and self.show_markers
            heel, toe = f.support.get(foot) or (-half, half)
            x = float(ankle[0] + marker_offset(cop, heel, toe, mag)) if on else 0.0
            y = float(ankle[1])
            self._set_visible(self.cop_nodes[foot], f"cop_{foot}.v", on, put)
            if on and self._changed(f"cop_{foot}.p", [x, y], MARKER_TOL):
                put((self.cop_nodes[foot], "position", np.array([x, y, BEAD])))
            arrow_on = on and self.show_arrows
            self._set_visible(self.arrows[foot], f"grf_{foot}.v", arrow_on, put)
            if arrow_on:
                tip = (f.grf[foot] / GRF_SCALE).tolist()
                end = [x + tip[0], y + tip[1], 0.006 + tip[2]]
                if self._changed(f"grf_{foot}.pts", [x, y, *end], 2e-3):
                    put((self.arrows[foot], "points", np.array([[[x, y, 0.006], end]])))
            self._show_contact(foot, f.contact[foot], ankle, (heel, toe), put)
            if self._frames % LABEL_EVERY == 0:
                self._foot_label(foot, cop, f.contact[foot], put)
        joint_on = math.isfinite(f.cop_joint) and self.show_markers
        self._set_visible(self.joint_node, "joint.v", joint_on, put)
        if joint_on:
            mid = 0.5 * (f.poses["left_foot"][0][0] + f.poses["right_foot"][0][0])
            x = float(mid + marker_offset(f.cop_joint, -half, half, mag))
            if self._changed("joint.p", [x, 0.0, 0.003], MARKER_TOL):
                put((self.joint_node, "position", np.array([x, 0.0, 0.003])))
        self._show_push(f, put)
        self._frames += 1

    def _show_push(self, f: Frame, put: Put) -> None:
        on = f.push != 0.0
        self._set_visible(self.push_arrow, "push.v", on, put)
        self._set_visible(self.push_label, "push_label.v", on, put)
        if not on:
            return
        pos, quat = f.poses["body"]
        w, qx, qy, qz = quat
        # The push acts l = I / (m l) above the ankle axis along the body's own z axis.
        zx, zy, zz = 2 * (qx * qz + w * qy), 2 * (qy * qz - w * qx), 1 - 2 * (qx * qx + qy * qy)
        length = self.session.params.balance.length
        point = [pos[0] + length * zx, pos[1] + length * zy, pos[2] + length * zz]
        sign = 1.0 if f.push > 0 else -1.0
        start = [point[0] - sign * (PUSH_ARROW + 0.2), point[1], point[2]]
        end = [point[0] - sign * 0.2, point[1], point[2]]  # stops short of the torso's surface
        if self._changed("push.pts", [*start, *end], 2e-3):
            put((self.push_arrow, "points", np.array([[start, end]])))
            put((self.push_label, "position", (start[0], start[1], start[2] + 0.08)))
        text = f"push {abs(f.push):g} N {'forward' if sign > 0 else 'backward'}"
        if self._sent.get("push.text") != text:
            self._sent["push.text"] = text
            put((self.push_label, "text", text))

    def _set_visible(self, node, key: str, on: bool, put: Put) -> None:
        if self._sent.get(key) != on:
            self._sent[key] = on
            put((node, "visible", on))

    def _label_at(self, foot: str, ankle: np.ndarray) -> tuple[float, float, float]:
        """Beside each foot, on its outer side (the labels grow outward: neither covers a foot)."""
        side = 1.0 if foot == "left" else -1.0
        return (float(ankle[0]), float(ankle[1] + side * 0.07), 0.04)

    def _show_contact(self, foot: str, state: str, ankle: np.ndarray, support, put: Put) -> None:
        """A foot in the air turns red; a foot at an edge gets a strong yellow bar along that
        edge, the axis it can only turn about (its marker stays visible in its own colour)."""
        if state != self._contact[foot]:
            self._contact[foot] = state
            air = state == "air"
            put((self.foot_geoms[foot], "color", AIRBORNE if air else self.foot_rgb[foot]))
            put((self.foot_geoms[foot], "opacity", EDGE_OPACITY if air else FOOT_OPACITY))
        edge = state in ("heel", "toe")
        self._set_visible(self.edge_bars[foot], f"bar_{foot}.v", edge, put)
        if edge:
            x = float(ankle[0] + (support[0] if state == "heel" else support[1]))
            if self._changed(f"bar_{foot}.p", [x, float(ankle[1])], 1e-3):
                put((self.edge_bars[foot], "position", np.array([x, ankle[1], EDGE_BAR])))
        if self._changed(f"label_{foot}.p", ankle.tolist(), 0.01):
            put((self.contact_labels[foot], "position", self._label_at(foot, ankle)))

    def _foot_label(self, foot: str, cop: float, state: str, put: Put) -> None:
        """Each foot's CoP in mm beside it (screen-sized text: it reads where the foot is small)."""
        label = self.contact_labels[foot]
        on = self.show_markers
        self._set_visible(label, f"label_{foot}.v", on, put)
        if not on:
            return
        where = {"flat": "", "air": ", in the air"}.get(state, f", at its {state} edge")
        value = "–" if not math.isfinite(cop) else f"{signed(cop * 1e3)} mm"
        text = f"{foot} {value}{where}"
        if self._sent.get(f"label_{foot}.t") != text:
            self._sent[f"label_{foot}.t"] = text
            put((label, "text", text))
