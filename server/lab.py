"""The live lab: a viser server in which every browser gets its own biped, scene and GUI.

``Lab`` owns one ``viser.ViserServer`` (on a loopback port, reached through
``server.proxy`` at /lab/) and a ``SessionRegistry``. Each connecting browser gets a
``LabView``: the scene (built once from the compiled MuJoCo model's geoms), the GUI (tiny
callbacks that call the ``LabSession``) and a ``render`` hook that the session's worker
thread calls at the scene rate. Per frame only positions, orientations, visibility and
arrow end points are sent, inside one ``client.atomic()``, and only when they changed
(a biped in quiet stance costs nearly nothing to show).

Markers: each foot's centre of pressure (left blue, right orange, the same colours in the
plots and the readout), the ground-reaction force arrow from it (1 m per ``GRF_SCALE`` N),
and the joint CoP (dark). CoP offsets from the ankle are drawn magnified (``×N``, stated in
the scene), the readout gives them in mm.
"""

from __future__ import annotations

import html
import logging
import math
import threading
from dataclasses import dataclass

import numpy as np
from fastapi import APIRouter, Request

from footlab.server.session import (
    CASE_LABELS,
    LAB_CASES,
    OFFSET_LIMIT,
    PAPER_CASES,
    CapacityError,
    DesignView,
    LabSession,
    SessionRegistry,
)
from footlab.sim.biped import FEET
from footlab.sim.checks import FootlabError
from footlab.sim.design import CASES
from footlab.sim.mujoco_sim import SCENARIOS

log = logging.getLogger("footlab.lab")

LEFT, RIGHT, JOINT = (31, 119, 180), (255, 127, 14), (40, 40, 40)  # also the plot colours
COLOURS = {"left": LEFT, "right": RIGHT}
HEX = {"left": "#1f77b4", "right": "#ff7f0e", "joint": "#282828"}
ROCKING, AIRBORNE = (230, 180, 0), (220, 30, 30)  # a foot on heel/toe, a foot in the air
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
CASE_COLOURS = {"sum": "#d62728", "difference": "#9467bd", "independent": "#8c564b", "coupled": "#2ca02c"}
CASE_HEX_ROBOT = "#7f7f7f"

LESSONS: tuple[dict, ...] = (
    {
        "title": "1. Sum of torques",
        "setup": {"case": "sum", "offsets": (0.0, -0.5), "scenario": "none"},
        "text": "One integrator of the **summed** ankle torque; the command is split equally between "
        "the ankles. The right ankle is miscalibrated by −0.5 N m.\n\n"
        "**Watch** the joint CoP (dark) return to the ankle line while the blue and orange markers "
        "stay apart.\n\n**Question:** why can a single integrator of the sum never see the "
        "difference between the feet?",
    },
    {
        "title": "2. Difference of torques",
        "setup": {"case": "difference", "offsets": (0.0, -0.5), "scenario": "none"},
        "text": "One integrator of the torque **difference**.\n\n**Watch** the two feet end up pressing "
        "alike, while the body keeps a small lean and the joint CoP stays off the ankle (see the "
        "body angle plot).\n\n**Question:** which steady-state error does this design leave, and why?",
    },
    {
        "title": "3. Independent ankles",
        "setup": {"case": "independent", "offsets": (0.0, -0.5), "scenario": "none"},
        "text": "Two half-body controllers, one integrator each, **no cross terms**.\n\n"
        "**Watch** the body stay upright while the two CoPs run apart in opposite directions until "
        "one foot rocks onto its heel and the other onto its toe (the foot turns yellow).\n\n"
        "**Question:** the body dynamics see only the sum of the torques; what drives the difference?",
    },
    {
        "title": "4. Cross-coupled integrators",
        "setup": {"case": "coupled", "offsets": (0.0, -0.5), "scenario": "none"},
        "text": "The full dual-integrator LQR of Eq. 5. Open **Gains**: |I2| ≫ |I1| — each ankle "
        "listens mostly to the *other* ankle's integrator.\n\n**Watch** both CoPs and the joint CoP "
        "settle at the ankle despite the miscalibration.\n\n**Question:** change Q for the "
        "integrators; does the cross-coupling survive (see the gain map)?",
    },
    {
        "title": "5. Support changes",
        "setup": {"case": "coupled", "offsets": (0.0, -0.5), "scenario": "short_foot"},
        "text": "The right sole is cut by 3 cm at the heel: its contact region shrinks.\n\n"
        "**Watch** with case 4 the CoPs stay mid-foot; then choose case 1 (sum) and push backward: "
        "the right foot's CoP, already off-centre, reaches its shortened heel first.\n\n"
        "**Question:** why does keeping each CoP centred make the biped more robust to losing "
        "support? Try *removed_support* too.",
    },
)


def gain_map_svg(points: dict[str, tuple[float, float] | None], size: int = 300) -> str:
    """The (I1, I2) plane as an inline SVG: each case's point, and the running gains as a ring."""
    vals = [abs(v) for p in points.values() if p for v in p if math.isfinite(v)]
    lim = max([0.5, *vals]) * 1.2
    pad = 30
    span = size - 2 * pad

    def xy(i1: float, i2: float) -> tuple[float, float]:
        return pad + (i1 + lim) / (2 * lim) * span, pad + (lim - i2) / (2 * lim) * span

    c = size / 2
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{size}" height="{size}" '
        f'viewBox="0 0 {size} {size}" style="font: 11px sans-serif">',
        f'<rect x="{pad}" y="{pad}" width="{span}" height="{span}" fill="#fafafa" stroke="#ccc"/>',
        f'<line x1="{pad}" y1="{c}" x2="{size - pad}" y2="{c}" stroke="#bbb"/>',
        f'<line x1="{c}" y1="{pad}" x2="{c}" y2="{size - pad}" stroke="#bbb"/>',
        # I2 = I1: no cross-coupling beyond the own gain (case 1 sits on it)
        f'<line x1="{pad}" y1="{size - pad}" x2="{size - pad}" y2="{pad}" stroke="#ddd" stroke-dasharray="4 3"/>',
        f'<text x="{size - pad}" y="{c - 4}" text-anchor="end">I1 (own) →</text>',
        f'<text x="{c + 4}" y="{pad + 11}">↑ I2 (other foot)</text>',
        f'<text x="{pad}" y="{size - 8}">±{lim:.3g} 1/s</text>',
    ]
    for name, p in points.items():
        if not p or name == "current" or not all(math.isfinite(v) for v in p):
            continue
        x, y = xy(*p)
        col = CASE_COLOURS.get(name, CASE_HEX_ROBOT)
        parts.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="5" fill="{col}"/>')
        parts.append(f'<text x="{x + 7:.1f}" y="{y + 4:.1f}" fill="{col}">{html.escape(name)}</text>')
    cur = points.get("current")
    if cur and all(math.isfinite(v) for v in cur):
        x, y = xy(*cur)
        x, y = min(max(x, pad), size - pad), min(max(y, pad), size - pad)
        parts.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="9" fill="none" stroke="#000" stroke-width="2"/>')
    parts.append("</svg>")
    return "".join(parts)


def design_markdown(d: DesignView) -> str:
    """K with its structure, poles and any warning, as Markdown."""
    rows = "\n".join(
        f"| {side} | " + " | ".join(f"{v:.4g}" for v in d.K[i]) + " |" for i, side in enumerate(FEET)
    )
    ratio = "–" if d.cross_coupling is None else f"{d.cross_coupling:.3g}"
    poles = ", ".join(f"{abs(p):.6f}" for p in sorted(d.poles, key=abs, reverse=True))
    state = "**stable**" if d.stable else "**UNSTABLE**"
    warn = f"\n\n> ⚠️ {d.warning}" if d.warning else ""
    return (
        f"**K** ({d.case}), u = −K x\n\n| ankle | θ | θ̇ | a_left | a_right |\n|---|---|---|---|---|\n{rows}\n\n"
        f"P = {d.P:.4g}, D = {d.D:.4g}, **I1 = {d.I1:.4g}**, **I2 = {d.I2:.4g}**, |I2|/|I1| = {ratio}\n\n"
        f"closed loop {state}: max |z| = {d.stability_margin:.6f}; |poles| {poles}{warn}"
    )


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


class LabView:
    """One browser's scene and GUI, bound to its ``LabSession``."""

    def __init__(self, client, session: LabSession) -> None:
        self.client, self.session = client, session
        self.magnification = DEFAULT_MAGNIFICATION
        self.show_markers = self.show_arrows = self.show_plots = True
        self._sent: dict[str, list[float] | bool] = {}  # last value sent per node property
        self._texts: dict[str, str] = {}  # last text sent per panel Markdown
        self._contact = dict.fromkeys(FEET, "flat")
        self._lesson = 0
        self._busy = threading.Lock()
        self.renders = 0
        self.closed = False  # set on disconnect: the worker stops drawing before it is joined
        with client.atomic():
            self._build_scene()
            self._build_gui()

    # -- scene ----------------------------------------------------------------------------
    def _build_scene(self) -> None:
        import mujoco

        sc, m = self.client.scene, self.session.sim.model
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
                axis = _rotate(quat, np.array([0.0, 0.0, half]))
                sc.add_icosphere(f"{path}_top", radius=r, color=rgb, position=pos + axis, **see)
                sc.add_icosphere(f"{path}_bottom", radius=r, color=rgb, position=pos - axis, **see)
        # Feet outlines on the floor: the soles' contact regions (redrawn on support changes).
        self.outline = sc.add_line_segments(
            "/markers/soles", points=self._sole_segments(), colors=(90, 90, 90), thickness=0.004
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
            "/markers/magnification", self._mag_text(), position=(0.0, -0.35, 0.02), anchor="top-center"
        )
        self.contact_labels = {
            f: sc.add_label(f"/markers/contact_{f}", "", position=(0.0, 0.0, 0.25), visible=False)
            for f in FEET
        }

    def _mag_text(self) -> str:
        return f"CoP offsets drawn ×{self.magnification:g}"

    def _sole_segments(self) -> np.ndarray:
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

    # -- GUI ------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui, s = self.client.gui, self.session
        gui.configure_theme(control_width="large", show_logo=False)
        tabs = gui.add_tab_group()
        with tabs.add_tab("Lab"):
            self.status = gui.add_markdown(self._status_text())
            self.case = gui.add_dropdown(
                "Controller case",
                LAB_CASES,
                initial_value=s.case,
                hint="; ".join(f"{c}: {CASES.get(c, 'the K typed under Gains')}" for c in LAB_CASES),
            )
            self.case_text = gui.add_markdown(self._case_text(s.case))
            self.offset_left = gui.add_slider(
                "Left offset (N m)", -OFFSET_LIMIT / 2, OFFSET_LIMIT / 2, 0.05, s.offsets[0]
            )
            self.offset_right = gui.add_slider(
                "Right offset (N m)", -OFFSET_LIMIT / 2, OFFSET_LIMIT / 2, 0.05, s.offsets[1]
            )
            self.push_size = gui.add_slider("Push size (N)", 0.0, 300.0, 5.0, 40.0)
            push_fwd = gui.add_button("Push forward")
            push_back = gui.add_button("Push backward")
            self.scenario = gui.add_dropdown("Support change", ("none", *SCENARIOS), initial_value="none")
            self.scenario_foot = gui.add_dropdown("Under foot", ("right", "left"), initial_value="right")
            reset = gui.add_button("Reset")
            self.pause = gui.add_button("Pause")
            step = gui.add_button("Step 10 ms", disabled=True)
            self.time_scale = gui.add_slider("Time scale", 0.05, 2.0, 0.05, 1.0)
            self.readout = gui.add_markdown("")
            self.event_log = gui.add_markdown("")
            with gui.add_folder("Display", expand_by_default=False):
                self.mag = gui.add_slider("CoP magnification", 1.0, 50.0, 1.0, DEFAULT_MAGNIFICATION)
                markers = gui.add_checkbox("CoP markers", True)
                arrows = gui.add_checkbox("Force arrows", True)
                plots = gui.add_checkbox("Plots", True)
            with gui.add_folder("Export", expand_by_default=False):
                csv_btn = gui.add_button("Download CSV")
                json_btn = gui.add_button("Download JSON")
        with tabs.add_tab("Gains"):
            self.design_md = gui.add_markdown(design_markdown(s.design))
            gui.add_markdown("Q and R diagonals (log10); a case uses as many as its own state has.")
            self.q = [
                gui.add_slider(f"log10 Q {n}", -6.0, 6.0, 0.1, 0.0)
                for n in ("θ", "θ̇", "a1 (1st integrator)", "a2 (2nd integrator)")
            ]
            self.r = [gui.add_slider(f"log10 R {n}", -6.0, 6.0, 0.1, 0.0) for n in ("1", "2")]
            self.custom = gui.add_text("Custom K (8 numbers)", "468 185 0.001 -0.998 468 185 -0.998 0.001")
            use_custom = gui.add_button("Use custom K")
        with tabs.add_tab("Tour"):
            self.lesson_md = gui.add_markdown(self._lesson_text())
            prev_btn = gui.add_button("Previous lesson")
            setup_btn = gui.add_button("Set up this experiment")
            next_btn = gui.add_button("Next lesson")

        panel = gui.add_panel()
        with panel.add_tab("Plots"):
            gui.add_markdown(
                f'CoP forward of each ankle, mm: <span style="color:{HEX["left"]}">■ left</span> '
                f'<span style="color:{HEX["right"]}">■ right</span> '
                f'<span style="color:{HEX["joint"]}">■ joint</span>'
            )
            self.plot_cop = self._uplot("CoP (mm)", ("left", "right", "joint"))
            self.plot_tau = self._uplot("ankle torque (N m)", ("left", "right"))
            self.plot_theta = self._uplot("body angle (mrad)", ("θ",))
        with panel.add_tab("Gain map"):
            gui.add_markdown(
                "Integral gains of Eq. 5 for each case, designed with the current Q and R; "
                "the ring is the running controller. Case 4 sits far from the I1 axis: cross-coupling."
            )
            self.map = gui.add_html(gain_map_svg(s.gain_map()))
        with panel.add_tab("Compare"):
            gui.add_markdown(
                "All four cases on the **linear** model, 10 s with the current Q, R and offsets. "
                "Solid: left foot, dashed: right foot."
            )
            compare_btn = gui.add_button("Compare the four cases")
            self.compare_md = gui.add_markdown("")
            half = s.params.foot_length / 2 * 1e3
            series = [{"label": "t (s)"}] + [
                {
                    "label": f"{case} {foot}",
                    "stroke": CASE_COLOURS[case],
                    "width": 1.5,
                    **({"dash": [6, 4]} if foot == "right" else {}),
                }
                for case in PAPER_CASES
                for foot in FEET
            ]
            self.plot_compare = gui.add_uplot(
                tuple(np.zeros(1) for _ in series),
                tuple(series),
                title="CoP per foot, mm (linear model)",
                scales={"x": {"time": False}, "y": {"range": [-1.5 * half, 1.5 * half]}},
                aspect=1.4,
                visible=False,
            )
        panel.dock_left()
        panel.set_width(430)
        self.panel = panel

        # Callbacks: tiny, they call the session and show what it answers.
        @self.case.on_update
        def _(_e) -> None:
            self._guard(self._set_case, self.case.value)

        for slider in (self.offset_left, self.offset_right):

            @slider.on_update
            def _(_e) -> None:
                self._guard(s.set_offsets, self.offset_left.value, self.offset_right.value)

        push_fwd.on_click(lambda _e: self._guard(s.push, self.push_size.value))
        push_back.on_click(lambda _e: self._guard(s.push, -self.push_size.value))

        @self.scenario.on_update
        def _(_e) -> None:
            self._guard(self._set_scenario)

        self.scenario_foot.on_update(lambda _e: self._guard(self._set_scenario))
        reset.on_click(lambda _e: self._guard(s.reset))

        @self.pause.on_click
        def _(_e) -> None:
            s.set_paused(not s.paused)
            self.pause.label = "Run" if s.paused else "Pause"
            step.disabled = not s.paused

        step.on_click(lambda _e: self._guard(s.step))
        self.time_scale.on_update(lambda _e: self._guard(s.set_time_scale, self.time_scale.value))

        @self.mag.on_update
        def _(_e) -> None:
            self.magnification = float(self.mag.value)
            self.mag_label.text = self._mag_text()

        @markers.on_update
        def _(_e) -> None:
            self.show_markers = markers.value
            self._sent.clear()

        @arrows.on_update
        def _(_e) -> None:
            self.show_arrows = arrows.value
            self._sent.clear()

        @plots.on_update
        def _(_e) -> None:
            self.show_plots = plots.value
            self.panel.visible = plots.value

        csv_btn.on_click(lambda _e: self._guard(self._export, "csv"))
        json_btn.on_click(lambda _e: self._guard(self._export, "json"))
        for sl in (*self.q, *self.r):
            sl.on_update(lambda _e: self._guard(self._set_weights))
        use_custom.on_click(lambda _e: self._guard(self._use_custom))
        prev_btn.on_click(lambda _e: self._goto(self._lesson - 1))
        next_btn.on_click(lambda _e: self._goto(self._lesson + 1))
        setup_btn.on_click(lambda _e: self._guard(self._setup_lesson))
        compare_btn.on_click(lambda _e: self._guard(self._compare))

    def _uplot(self, title: str, names: tuple[str, ...], extra: dict | None = None):
        cols = {"left": HEX["left"], "right": HEX["right"], "joint": HEX["joint"], "θ": "#555"}
        series = [{"label": "t (s)"}] + [
            {
                "label": n,
                "stroke": cols.get(n, "#333"),
                "width": 1.5,
                **({"dash": [6, 4]} if n == "joint" else {}),
            }
            for n in names
        ]
        data = tuple(np.zeros(1) for _ in range(len(names) + 1))
        return self.client.gui.add_uplot(
            data, tuple(series), title=title, scales={"x": {"time": False}, **(extra or {})}, aspect=2.2
        )

    # -- callback bodies ------------------------------------------------------------------
    def _guard(self, fn, *args) -> None:
        """Run a GUI action; bad input becomes a message to this user, a bug is logged and
        reported to this user, and neither reaches other sessions."""
        try:
            fn(*args)
        except FootlabError as e:
            self.client.add_notification("Not applied", str(e), auto_close_seconds=6.0, color="yellow")
        except Exception:
            self.session.errors += 1
            log.exception("lab session %s: error in a GUI callback", self.session.sid)
            self.client.add_notification(
                "Internal error", "this action failed (logged); the lab keeps running", auto_close_seconds=6.0
            )

    def _show_design(self, d: DesignView) -> None:
        self.design_md.content = design_markdown(d)
        self.map.content = gain_map_svg(self.session.gain_map())
        if d.warning:
            self.client.add_notification("Controller", d.warning, auto_close_seconds=8.0, color="red")

    def _set_case(self, case: str) -> None:
        d = self.session.set_case(case)
        self.case_text.content = self._case_text(case)
        self._show_design(d)

    def _set_weights(self) -> None:
        Q = [10.0 ** float(sl.value) for sl in self.q]
        R = [10.0 ** float(sl.value) for sl in self.r]
        self._show_design(self.session.set_weights(Q, R))

    def _use_custom(self) -> None:
        d = self.session.set_custom_gain(self.custom.value)
        self.case.value = "custom"  # its callback re-applies the custom case (already active)
        self._show_design(d)

    def _set_scenario(self) -> None:
        self.session.set_scenario(self.scenario.value, self.scenario_foot.value)
        self.outline.points = self._sole_segments()

    def _export(self, fmt: str) -> None:
        name, content = self.session.export(fmt)
        self.client.send_file_download(name, content, save_immediately=True)

    def _compare(self) -> None:
        res = self.session.compare()
        if not res:
            self.compare_md.content = "No case could be designed with these weights."
            return
        t = next(iter(res.values()))["t"]
        data = [t]
        for case in PAPER_CASES:  # a case that cannot be designed shows no line
            r = res.get(case)
            for foot in FEET:
                data.append(
                    np.full(len(t), np.nan) if r is None else np.clip(r[f"cop_{foot}"] * 1e3, -1e3, 1e3)
                )
        half = self.session.params.foot_length / 2 * 1e3
        self.plot_compare.data = tuple(data)
        self.plot_compare.visible = True
        final = ", ".join(
            f"{c}: {r['cop_left'][-1] * 1e3:+.2f} / {r['cop_right'][-1] * 1e3:+.2f} mm"
            for c, r in res.items()
        )
        self.compare_md.content = f"CoP left / right after 10 s: {final}. Foot edges at ±{half:.0f} mm."

    def _lesson_text(self) -> str:
        les = LESSONS[self._lesson]
        return f"### {les['title']} ({self._lesson + 1}/{len(LESSONS)})\n\n{les['text']}"

    def _goto(self, i: int) -> None:
        self._lesson = i % len(LESSONS)
        self.lesson_md.content = self._lesson_text()

    def _setup_lesson(self) -> None:
        setup = LESSONS[self._lesson]["setup"]
        # Widget assignments run their callbacks, so the GUI and the session agree.
        self.case.value = setup["case"]
        self.offset_left.value, self.offset_right.value = setup["offsets"]
        self.session.set_offsets(*setup["offsets"])
        self.scenario_foot.value = "right"
        self.scenario.value = setup["scenario"]
        self.session.reset()

    def _case_text(self, case: str) -> str:
        return f"*{CASE_LABELS[case]}*: {CASES.get(case, 'your own K, typed under Gains')}"

    def _status_text(self) -> str:
        s = self.session
        state = "paused" if s.paused else f"running ×{s.time_scale:g}"
        return f"t = {s.sim.t:7.2f} s · case **{s.case}** · {state}"

    # -- per frame (the session's worker thread) -------------------------------------------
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

    def render(self, session: LabSession, plots: bool) -> None:
        """Draw the session's current frame (and, when ``plots``, the panel and charts).

        What changed is collected first and sent in one ``client.atomic()``; a frame with
        nothing new (quiet stance) sends nothing and does not wake viser's event loop."""
        if self.closed:
            return
        f = session.frame()
        ops: list[tuple[object, str, object]] = []  # (handle, property, value) to assign
        put = ops.append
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
        if plots:
            self._render_panel(session, f, put)
        if ops:
            with self.client.atomic():
                for handle, prop, value in ops:
                    setattr(handle, prop, value)
        for text in f.notices:
            fell = text.startswith("The biped fell")
            self.client.add_notification(
                "Fall" if fell else "Reset", text, auto_close_seconds=4.0, color="red" if fell else "blue"
            )
        self.renders += 1

    def _set_visible(self, node, key: str, on: bool, put) -> None:
        if self._sent.get(key) != on:
            self._sent[key] = on
            put((node, "visible", on))

    def _show_contact(self, foot: str, state: str, ankle: np.ndarray, put) -> None:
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

    def _text(self, handle, key: str, text: str, put) -> None:
        """Send a Markdown/HTML text only when it differs from what this view last sent."""
        if self._texts.get(key) != text:
            self._texts[key] = text
            put((handle, "content", text))

    def _render_panel(self, session: LabSession, f, put) -> None:
        self._text(self.status, "status", self._status_text(), put)
        mm = lambda v: "–" if not math.isfinite(v) else f"{v * 1e3:+.2f} mm"  # noqa: E731
        self._text(
            self.readout,
            "readout",
            f'<span style="color:{HEX["left"]}">■ left CoP {mm(f.cop["left"])}</span> ({f.contact["left"]}) · '
            f'<span style="color:{HEX["right"]}">■ right CoP {mm(f.cop["right"])}</span> ({f.contact["right"]})<br>'
            f"joint CoP {mm(f.cop_joint)} · θ = {f.theta * 1e3:+.3f} mrad · "
            f"τ = {f.tau[0]:+.2f} / {f.tau[1]:+.2f} N m<br>"
            f"<small>markers: CoP offsets ×{self.magnification:g}; arrows 1 m per {GRF_SCALE:g} N</small>",
            put,
        )
        ev = list(session.events)[-5:]
        self._text(
            self.event_log,
            "events",
            "Events: "
            + "; ".join(f"{e['t']:.2f} s {e['kind']}{' ' + e['foot'] if e['foot'] else ''}" for e in ev)
            if ev
            else "",
            put,
        )
        if not self.show_plots:
            return
        p = session.plots()
        t = p["t"]
        if len(t) < 2:
            return
        put((self.plot_cop, "data", (t, p["cop_left"] * 1e3, p["cop_right"] * 1e3, p["cop_joint"] * 1e3)))
        put((self.plot_tau, "data", (t, p["tau_left"], p["tau_right"])))
        put((self.plot_theta, "data", (t, p["theta"] * 1e3)))


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate v by the unit quaternion q (w, x, y, z)."""
    qv = np.r_[0.0, v]
    conj = q * np.array([1.0, -1.0, -1.0, -1.0])
    return _quat_mul(_quat_mul(q, qv), conj)[1:]


class Lab:
    """The viser server of the lab and its sessions (owned by the app's lifespan)."""

    def __init__(self, max_sessions: int = 16, host: str = "127.0.0.1", port: int = 0) -> None:
        import viser

        self.registry = SessionRegistry(max_sessions)
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.server.gui.configure_theme(show_logo=False)
        # Low, from the side and in front: the sagittal lean and the feet's markers in view.
        self.server.initial_camera.position = (1.3, -2.1, 0.9)
        self.server.initial_camera.look_at = (0.0, 0.0, 0.4)
        self.views: dict[int, LabView] = {}
        self._lock = threading.Lock()
        self._building: set[int] = set()  # clients whose session is being built
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)

    @property
    def port(self) -> int:
        return self.server.get_port()

    def _connect(self, client) -> None:
        cid = client.client_id
        if cid not in self.server.get_clients():  # gone before we began: build nothing
            return
        with self._lock:
            self._building.add(cid)
        try:
            session = self.registry.open(f"c{cid}", start=False)
        except CapacityError as e:
            with self._lock:
                self._building.discard(cid)
            client.gui.add_markdown(f"## The lab is full\n\n{e}")
            client.add_notification("The lab is full", str(e), color="red")
            return
        try:
            view = LabView(client, session)
        except Exception:
            with self._lock:
                gone = cid not in self._building
            if gone:  # the tab closed mid-build: viser refuses messages for it
                log.info("lab: client %s left while its view was being built", cid)
            else:
                log.exception("lab: building the view of client %s failed", cid)
            view = None
        # viser unlists a client before it runs its disconnect callbacks, and runs connect and
        # disconnect callbacks on a thread pool: the disconnect may even run before this one.
        connected = cid in self.server.get_clients()
        with self._lock:
            alive = connected and cid in self._building  # False: the tab closed meanwhile
            self._building.discard(cid)
            if alive and view is not None:
                self.views[cid] = view
        if alive and view is not None:
            self.registry.start(session.sid, view.render)
        else:
            self.registry.close(session.sid)

    def _disconnect(self, client) -> None:
        cid = client.client_id
        with self._lock:
            self._building.discard(cid)
            view = self.views.pop(cid, None)
            if view is not None:
                view.closed = True
        self.registry.close(f"c{cid}")

    def stop(self) -> None:
        self.registry.close_all()
        self.server.stop()


@dataclass(frozen=True)
class LabConfig:
    """How ``footlab serve`` runs the lab (``app.state.lab_config``; None: these defaults)."""

    enabled: bool = True
    port: int = 0  # loopback port of the viser server; 0: a free one
    max_sessions: int = 16

    def __post_init__(self) -> None:
        if not isinstance(self.port, int) or not 0 <= self.port <= 65535:
            raise FootlabError(f"lab port must be from 0 to 65535; got {self.port!r}")
        if not isinstance(self.max_sessions, int) or self.max_sessions < 1:
            raise FootlabError(f"max sessions must be an integer >= 1; got {self.max_sessions!r}")


def start_lab(config: LabConfig | None = None) -> Lab | None:
    """Start the lab's viser server on loopback (None if the config disables the lab)."""
    config = config or LabConfig()
    if not config.enabled:
        return None
    return Lab(config.max_sessions, host="127.0.0.1", port=config.port)


router = APIRouter(prefix="/api/lab", tags=["lab"])


@router.get("/sessions")
def sessions(request: Request) -> dict:
    """The live lab sessions: count, cap, and per session its case, sim time, real-time
    factor (sim seconds per wall second, over the time scale asked for) and scene rate."""
    lab: Lab | None = getattr(request.app.state, "lab", None)
    if lab is None:
        return {"count": 0, "cap": 0, "sessions": [], "running": False}
    return {**lab.registry.info(), "running": True}
