"""The lab's GUI for one student: the left panel's tabs (Lab, Gains, Tour) and the docked
panel (plots, gain map, comparison), with tiny callbacks that call the ``LabSession`` and
show what it answers; and per plot tick the status, readout, event log and plots.

GUI callbacks run on viser's thread pool; bad input becomes a message to this student, a
bug is logged and reported to this student, and neither reaches other sessions (``_guard``).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from footlab.server.content import CASE_COLOURS, HEX, LESSONS, design_markdown, gain_map_svg
from footlab.server.scene import GRF_SCALE, Put, Scene
from footlab.server.session import (
    CASE_LABELS,
    LAB_CASES,
    OFFSET_LIMIT,
    PAPER_CASES,
    DesignView,
    Frame,
    LabSession,
)
from footlab.sim.biped import FEET
from footlab.sim.checks import FootlabError
from footlab.sim.design import CASES
from footlab.sim.mujoco_sim import SCENARIOS

log = logging.getLogger("footlab.lab")


class Panels:
    """One browser's GUI, bound to its ``LabSession`` and its ``Scene`` (display options)."""

    def __init__(self, client, session: LabSession, scene: Scene) -> None:
        self.client, self.gui, self.session, self.scene = client, client.gui, session, scene
        self.show_plots = True
        self._texts: dict[str, str] = {}  # last text sent per panel Markdown
        self._lesson = 0
        self._build()

    def _build(self) -> None:
        gui, s = self.gui, self.session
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
                self.mag = gui.add_slider("CoP magnification", 1.0, 50.0, 1.0, self.scene.magnification)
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

        self.mag.on_update(lambda _e: self.scene.set_magnification(self.mag.value))

        @markers.on_update
        def _(_e) -> None:
            self.scene.show_markers = markers.value
            self.scene.resend()

        @arrows.on_update
        def _(_e) -> None:
            self.scene.show_arrows = arrows.value
            self.scene.resend()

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
        return self.gui.add_uplot(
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
        self.scene.redraw_soles()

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

    def _text(self, handle, key: str, text: str, put: Put) -> None:
        """Send a Markdown/HTML text only when it differs from what this view last sent."""
        if self._texts.get(key) != text:
            self._texts[key] = text
            put((handle, "content", text))

    def draw(self, session: LabSession, f: Frame, put: Put) -> None:
        """Collect, through ``put``, the panel's updates for frame ``f`` (text only when it changed)."""
        self._text(self.status, "status", self._status_text(), put)
        mm = lambda v: "–" if not math.isfinite(v) else f"{v * 1e3:+.2f} mm"  # noqa: E731
        self._text(
            self.readout,
            "readout",
            f'<span style="color:{HEX["left"]}">■ left CoP {mm(f.cop["left"])}</span> ({f.contact["left"]}) · '
            f'<span style="color:{HEX["right"]}">■ right CoP {mm(f.cop["right"])}</span> ({f.contact["right"]})<br>'
            f"joint CoP {mm(f.cop_joint)} · θ = {f.theta * 1e3:+.3f} mrad · "
            f"τ = {f.tau[0]:+.2f} / {f.tau[1]:+.2f} N m<br>"
            f"<small>markers: CoP offsets ×{self.scene.magnification:g}; arrows 1 m per {GRF_SCALE:g} N</small>",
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
