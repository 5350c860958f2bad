"""The lab's GUI for one student: the controls, composed with the read-only ``Readouts``.

The control panel is docked on the right: the case selector, the status line and the
readout stay at its top whichever tab is open (Lab, Gains, Tour, Display, Export); the
figures (Force plate, Plots, Design, Compare) are docked on the left. The 3D canvas is
what the two leave free, and the camera presets frame the biped in it (``server.camera``).

Callbacks are tiny: they queue the action (``server.actions``: coalesced, off the scheduler,
fair between sessions), which checks the value a browser sent (anything can arrive over the
WebSocket), calls the ``LabSession`` and shows what it answers. Bad input becomes a short
message to this student, a bug is logged and reported to this student, and neither
reaches other sessions (``_guard``). Widgets the server sets to mirror the session (a
lesson's setup) do not act again: a callback acts only on what a browser sent.
"""

from __future__ import annotations

import ipaddress
import logging
import math
from urllib.parse import urlsplit

import numpy as np

from footlab.server.actions import Actions
from footlab.server.camera import DEFAULT_VIEW, PRESETS, frame, geom_corners
from footlab.server.content import CASE_COLOURS, LESSONS, lesson_text, signed
from footlab.server.plots import axis, extent, options
from footlab.server.readouts import Readouts
from footlab.server.scene import Put, Scene
from footlab.server.session import (
    CASE_LABELS,
    DEFAULT_PUSH,
    LAB_CASES,
    LOG_WEIGHT_RANGE,
    OFFSET_LIMIT,
    PAPER_CASES,
    PUSH_LIMIT,
    TIME_SCALES,
    Frame,
    LabSession,
    clip,
)
from footlab.sim.biped import FEET
from footlab.sim.checks import FootlabError, check_choice, check_range
from footlab.sim.design import CASES, native, weight_shapes
from footlab.sim.disturbances import SCENARIOS

log = logging.getLogger("footlab.lab")

CONTROL_WIDTH = 390  # px of the control panel
MAGNIFICATION = (1.0, 50.0)
PLATE_ZOOMS = {"whole soles": 1.0, "×4 around the ankles": 4.0}
Q_NAMES = ("θ", "θ̇", "a1", "a2")
STATE_LABELS = {"theta": "θ", "theta_dot": "θ̇"}
# viser's camera keys (WASD QE and the arrows) act on the 3D view from anywhere in the page,
# except text fields: its CameraControls listens on `document` and skips only INPUT, TEXTAREA,
# SELECT and contentEditable targets, so the arrows on a focused slider thumb (a div) or button
# also turn the camera. This stops those keys at the page's React root, after the widget
# itself has had them, when a widget (not the page body or the canvas) has the focus. viser
# renders GUI HTML with innerHTML, where a <script> does not run and an onerror does.
KEY_GUARD = (
    '<img src="data:," alt="" style="display:none" onerror="if(!window.__footlabKeys){'
    "window.__footlabKeys=1;var k=new Set(['ArrowUp','ArrowDown','ArrowLeft','ArrowRight',"
    "'KeyW','KeyA','KeyS','KeyD','KeyQ','KeyE']);var r=document.getElementById('root');"
    "var f=function(e){var t=e.target;if(k.has(e.code)&amp;&amp;t!==document.body&amp;&amp;"
    "t.tagName!=='CANVAS'){e.stopPropagation();}};"
    "r.addEventListener('keydown',f);r.addEventListener('keyup',f);}\">"
)


def _as_float(value) -> float:
    """A client's value for a number widget as a float; anything but a number (a string, a
    list, null, an integer too large for a float) as NaN, which the callbacks refuse."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return math.nan
    try:
        return float(value)
    except OverflowError:
        return math.nan


def guard_messages(gui_api) -> None:
    """Check every GUI update a browser sends before viser applies it.

    viser casts a client's value for a widget with ``type(current)(sent)`` and asserts the
    property exists, before any callback runs: a string for a slider raised ``ValueError``
    quoting the whole string (10 MiB logged twice), an unknown property an ``AssertionError``.
    This handler runs first on the same message: number widgets get a float (NaN for junk,
    refused with a short message by the callback), properties the widget lacks are dropped."""
    from viser._messages import GuiUpdateMessage

    ws, handles = gui_api._websock_interface, gui_api._gui_input_handle_from_uuid

    def check(_client_id, message) -> None:
        h = handles.get(message.uuid)
        if h is None:
            return
        state = h._impl
        for prop in [p for p in message.updates if not hasattr(state, p)]:
            del message.updates[prop]
        if "value" in message.updates and type(state.value) is float:
            message.updates["value"] = _as_float(message.updates["value"])

    ws.unregister_handler(GuiUpdateMessage, gui_api._handle_gui_updates)
    ws.register_handler(GuiUpdateMessage, check)
    ws.register_handler(GuiUpdateMessage, gui_api._handle_gui_updates)


def _from_browser(event) -> bool:
    """Whether a GUI event came from a browser (not the server mirroring the session)."""
    return getattr(event, "client", None) is not None


def share_text(url: str) -> str:
    text = (
        f"**Watch this session**, read-only (a projector, other screens): [{url}]({url}) — "
        "everyone who opens it sees what you do here, live."
    )
    if not reachable(url):
        text += (
            " Only this computer can open it (so no QR code): for phones and other screens, open the "
            "lab at this computer's address on their network (`footlab serve --host 0.0.0.0` prints it)."
        )
    return text


def reachable(url: str) -> bool:
    """Whether other machines could open ``url``: not a loopback name (a page opened at
    127.0.0.1 gets watch links at 127.0.0.1, which a phone would take for itself), and a
    host at all (the page's origin comes from its request's Host, which a client other than
    a browser may send as ``[x``: urlsplit raises on it)."""
    try:
        host = urlsplit(url).hostname
    except ValueError:
        return False
    return bool(host) and not loopback(host)


def loopback(host: str) -> bool:
    """Whether ``host`` (as ``urlsplit`` gives it: lower case, no brackets) names no machine
    another browser could reach: this one to itself (127.x, ::1, ::ffff:127.x, localhost) or
    none (0.0.0.0, ::)."""
    host = host.rstrip(".")
    if host == "localhost" or host.endswith(".localhost"):
        return True
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:  # a name
        return False
    mapped = getattr(ip, "ipv4_mapped", None)  # ::ffff:127.0.0.1 is 127.0.0.1
    return ip.is_loopback or ip.is_unspecified or bool(mapped and mapped.is_loopback)


def qr_svg(url: str) -> str:
    """The link as a QR code (an inline SVG), for phones in a lecture hall."""
    import segno

    return f'<div style="text-align:center">{segno.make(url, error="m").svg_inline(scale=4)}</div>'


class Panels:
    """One browser's GUI, bound to its ``LabSession`` and its ``Scene`` (display options)."""

    def __init__(
        self,
        client,
        session: LabSession,
        scene: Scene,
        actions: Actions | None = None,
        share: str | None = None,
    ) -> None:
        self.client, self.gui, self.session, self.scene = client, client.gui, session, scene
        self.actions, self.share = actions, share
        self._lesson = 0
        self._view: tuple[str, object] | None = None  # the preset last applied and the View
        self._canvas: tuple[int, int] | None = None
        m, d = session.sim.model, session.sim.data
        self._corners = {k: geom_corners(m, d, k) for k in ("body", "feet")}
        self._build()

    # -- layout ----------------------------------------------------------------------------
    def _build(self) -> None:
        gui, s = self.gui, self.session
        gui.configure_theme(control_width="large", show_logo=False)
        gui.main_panel.dock_right()
        gui.main_panel.set_width(CONTROL_WIDTH)
        gui.add_html(KEY_GUARD)
        guard_messages(gui)
        self.case = gui.add_dropdown(
            "Controller case",
            LAB_CASES,
            initial_value=s.case,
            hint="; ".join(f"{c}: {CASES.get(c, 'the K typed under Gains')}" for c in LAB_CASES),
        )
        self.readouts = ro = Readouts(gui, s)
        self.after_fall = gui.add_button("Reset after the fall", color="red", visible=False)
        tabs = gui.add_tab_group()
        with tabs.add_tab("Lab"):
            self.case_text = gui.add_markdown(self._case_text(s.case))
            self.offset_left = gui.add_slider(
                "Left offset (N m)", -OFFSET_LIMIT, OFFSET_LIMIT, 0.05, s.offsets[0]
            )
            self.offset_right = gui.add_slider(
                "Right offset (N m)", -OFFSET_LIMIT, OFFSET_LIMIT, 0.05, s.offsets[1]
            )
            self.push_size = gui.add_slider("Push size (N)", 0.0, PUSH_LIMIT, 1.0, DEFAULT_PUSH)
            push_fwd = gui.add_button("Push forward")
            push_back = gui.add_button("Push backward")
            self.scenario = gui.add_dropdown("Support change", ("none", *SCENARIOS), initial_value="none")
            self.scenario_foot = gui.add_dropdown("Under foot", FEET[::-1], initial_value="right")
            reset = gui.add_button("Reset")
            self.pause = gui.add_button("Pause")
            self.step_btn = gui.add_button("Step 10 ms", disabled=True)
            self.time_scale = gui.add_slider("Time scale", *TIME_SCALES, 0.05, 1.0)
            self.pause_on_fall = gui.add_checkbox("Pause on fall", False)
        with tabs.add_tab("Gains"):
            ro.add_design()
            self.weights_text = gui.add_markdown(self._weights_text(s.case))
            lo, hi = LOG_WEIGHT_RANGE
            self.q = [gui.add_slider(f"log10 Q {n}", lo, hi, 0.1, 0.0) for n in Q_NAMES]
            self.r = [gui.add_slider(f"log10 R {n}", lo, hi, 0.1, 0.0) for n in ("1", "2")]
            self.custom = gui.add_text("Custom K (8 numbers)", "468 185 0.001 -0.998 468 185 -0.998 0.001")
            use_custom = gui.add_button("Use custom K")
        with tabs.add_tab("Tour"):
            self.lesson_md = gui.add_markdown(self._lesson_text())
            prev_btn = gui.add_button("Previous lesson")
            setup_btn = gui.add_button("Set up this experiment")
            next_btn = gui.add_button("Next lesson")
        with tabs.add_tab("Display"):
            views = gui.add_button_group("View", ("Whole body", "Feet close-up"))
            views2 = gui.add_button_group("View ", ("Side", "From the front"))
            reset_view = gui.add_button("Reset view")
            large = gui.add_checkbox("Large text", False, hint="for a projector: readouts, plots and labels")
            fixed = gui.add_checkbox(
                "Fixed plot axes", False, hint="each plot at the feet's limits: cases compare by eye"
            )
            zoom = gui.add_dropdown("Force plate", tuple(PLATE_ZOOMS), initial_value="whole soles")
            self.mag = gui.add_slider("CoP magnification", *MAGNIFICATION, 1.0, self.scene.magnification)
            markers = gui.add_checkbox("CoP markers", True)
            arrows = gui.add_checkbox("Force arrows", True)
            figures = gui.add_checkbox("Left panel", True, hint="force plate, plots, gain map, compare")
            if self.share:
                gui.add_markdown(share_text(self.share))
                if reachable(self.share):
                    gui.add_html(qr_svg(self.share))
        with tabs.add_tab("Export"):
            gui.add_markdown(
                "The last minute of the run: every 20 ms the CoPs (m), torques (N m), body angle (rad), "
                "contact states and the settings in force (case, offsets, push, support); the events "
                "(your changes, contacts, falls); the settings now. The file is named for the run."
            )
            csv_btn = gui.add_button("Download CSV")
            json_btn = gui.add_button("Download JSON")
        with ro.panel.add_tab("Compare"):
            gui.add_markdown(
                "The four cases on the **linear** model, 10 s with the current Q, R and offsets, each "
                "at its own scale. Solid: left foot, dashed: right foot. A case whose CoP passes a "
                "foot's edge is cut there: the linear model no longer applies."
            )
            compare_btn = gui.add_button("Compare the four cases")
            self.compare_md = gui.add_markdown("")
            self.plot_compare = {case: self._compare_plot(case) for case in PAPER_CASES}
        self._sync_weights()

        # Callbacks: tiny, they check what the browser sent and hand the action to the
        # worker's action queue (``server.actions``), one slot per widget: a slider's latest
        # value wins (``fn`` reads it when it runs), a click while it runs is queued once.
        # ``inline``: what only changes this page's display or steps through text (cheap, and
        # each click counts) runs at once.
        def on(handle, fn, click: bool = False, inline: bool = False):
            key = id(handle)

            def cb(e) -> None:
                if not _from_browser(e):
                    return
                if self.actions is None or inline:
                    self._guard(fn)
                else:
                    self.actions.submit(self.session, key, self._guard, fn)

            (handle.on_click if click else handle.on_update)(cb)

        on(self.case, lambda: self._set_case(self.case.value))
        on(self.offset_left, self._set_offsets)
        on(self.offset_right, self._set_offsets)
        on(push_fwd, lambda: self._push(+1), click=True)
        on(push_back, lambda: self._push(-1), click=True)
        on(self.scenario, self._set_scenario)
        on(self.scenario_foot, self._set_scenario)
        on(reset, self._reset, click=True)
        on(self.after_fall, self._reset, click=True)
        on(self.pause, self._toggle_pause, click=True)
        on(self.step_btn, s.step, click=True, inline=True)
        on(
            self.time_scale,
            lambda: s.set_time_scale(self._value(self.time_scale, "time scale", *TIME_SCALES)),
        )
        on(self.pause_on_fall, lambda: s.set_pause_on_fall(self.pause_on_fall.value is True))
        for sl in (*self.q, *self.r):
            on(sl, self._set_weights)
        on(use_custom, self._use_custom, click=True)
        on(prev_btn, lambda: self._goto(self._lesson - 1), click=True, inline=True)
        on(next_btn, lambda: self._goto(self._lesson + 1), click=True, inline=True)
        on(setup_btn, self._setup_lesson, click=True)
        on(views, lambda: self.set_view(str(views.value)), click=True, inline=True)
        on(views2, lambda: self.set_view(str(views2.value)), click=True, inline=True)
        on(reset_view, lambda: self.set_view(DEFAULT_VIEW), click=True, inline=True)
        on(large, lambda: self._set_large(large.value is True))
        on(fixed, lambda: ro.set_fixed_axes(fixed.value is True))
        on(zoom, lambda: ro.set_zoom(self._choice(zoom.value, PLATE_ZOOMS, "force plate zoom")))
        on(
            self.mag,
            lambda: self.scene.set_magnification(self._value(self.mag, "CoP magnification", *MAGNIFICATION)),
        )
        on(markers, lambda: self._scene_option("show_markers", markers.value is True), inline=True)
        on(arrows, lambda: self._scene_option("show_arrows", arrows.value is True), inline=True)
        on(figures, lambda: self._show_figures(figures.value is True))
        on(csv_btn, lambda: self._export("csv"), click=True)
        on(json_btn, lambda: self._export("json"), click=True)
        on(compare_btn, self._compare, click=True)
        camera = getattr(self.client, "camera", None)
        if camera is not None:  # a ClientHandle (a ViserServer has no one camera)
            camera.on_update(self._camera_moved)

    def _compare_plot(self, case: str):
        series = [{"label": "t (s)"}] + [
            {
                "label": foot,
                "stroke": CASE_COLOURS[case],
                "width": 2,
                **({"dash": [6, 4]} if foot == "right" else {}),
            }
            for foot in FEET
        ]
        return self.gui.add_uplot(
            tuple(np.zeros(2) for _ in series),
            tuple(series),
            title=f"{CASE_LABELS[case]}: CoP (mm)",
            aspect=2.4,
            visible=False,
        )

    # -- checks ----------------------------------------------------------------------------
    @staticmethod
    def _value(handle, name: str, lo: float, hi: float, unit: str = "") -> float:
        return check_range(name, handle.value, lo, hi, unit)

    @staticmethod
    def _choice(value, choices, name: str):
        value = check_choice(name, value, choices)
        return choices[value] if isinstance(choices, dict) else value

    # -- callback bodies ------------------------------------------------------------------
    def _guard(self, fn, *args) -> None:
        """Run a GUI action; bad input becomes a message to this user, a bug is logged and
        reported to this user, and neither reaches other sessions."""
        try:
            fn(*args)
        except FootlabError as e:
            self._mirror()
            self._notify("Not applied", clip(str(e)), "yellow")
        except Exception:
            self.session.errors += 1
            log.exception("lab session %s: error in a GUI callback", self.session.sid)
            self._notify("Internal error", "this action failed (logged); the lab keeps running", None)

    def _notify(self, title: str, text: str, color) -> None:
        add = getattr(self.client, "add_notification", None)
        if add is not None:
            add(title, text, auto_close_seconds=6.0, color=color)

    def _mirror(self) -> None:
        """Put the widgets back to what the session holds (after a value it refused)."""
        s = self.session
        with self.client.atomic():
            self.case.value = s.case
            self.offset_left.value, self.offset_right.value = s.offsets
            self.time_scale.value = s.time_scale
            for sl, v in zip(self.q, s.Q):
                sl.value = round(math.log10(v), 6)
            for sl, v in zip(self.r, s.R):
                sl.value = round(math.log10(v), 6)
            self.mag.value = self.scene.magnification
            self.scenario.value = "none" if s.scenario is None else s.scenario.kind
            if s.scenario is not None:
                self.scenario_foot.value = s.scenario.foot

    def _show_design(self) -> None:
        d = self.session.design
        self.readouts.design_texts(self.session)  # computed here, not in the scheduler's draw
        if d.warning:
            self._notify("Controller", d.warning, "red")

    def _set_case(self, case) -> None:
        self.session.set_case(self._choice(case, LAB_CASES, "case"))
        self.case_text.content = self._case_text(self.session.case)
        self._sync_weights()
        self._show_design()

    def _set_offsets(self) -> None:
        left = self._value(self.offset_left, "left offset", -OFFSET_LIMIT, OFFSET_LIMIT, "N m")
        right = self._value(self.offset_right, "right offset", -OFFSET_LIMIT, OFFSET_LIMIT, "N m")
        self.session.set_offsets(left, right)

    def _push(self, sign: int) -> None:
        self.session.push(sign * self._value(self.push_size, "push size", 0.0, PUSH_LIMIT, "N"))

    def _set_weights(self) -> None:
        lo, hi = LOG_WEIGHT_RANGE
        Q = [10.0 ** self._value(sl, f"log10 Q {n}", lo, hi) for sl, n in zip(self.q, Q_NAMES)]
        R = [10.0 ** self._value(sl, f"log10 R {n}", lo, hi) for sl, n in zip(self.r, ("1", "2"))]
        self.session.set_weights(Q, R)
        self._show_design()

    def _use_custom(self) -> None:
        self.session.set_custom_gain(str(self.custom.value))
        self.case.value = "custom"  # mirrors the session (a server-side assignment does not act)
        self.case_text.content = self._case_text("custom")
        self._sync_weights()
        self._show_design()

    def _set_scenario(self) -> None:
        kind = self._choice(self.scenario.value, ("none", *SCENARIOS), "support change")
        foot = self._choice(self.scenario_foot.value, FEET, "foot")
        self.session.set_scenario(kind, foot)

    def _reset(self) -> None:
        self.session.reset()
        self.readouts.trail.clear()

    def _toggle_pause(self) -> None:
        s = self.session
        s.set_paused(not s.paused)

    def _export(self, fmt: str) -> None:
        name, content = self.session.export(fmt)
        self.client.send_file_download(name, content, save_immediately=True)

    def _set_large(self, on: bool) -> None:
        self.readouts.set_large(on)
        self.scene.set_label_scale(1.4 if on else 1.0)

    def _scene_option(self, name: str, on: bool) -> None:
        setattr(self.scene, name, on)
        self.scene.resend()

    def _show_figures(self, on: bool) -> None:
        self.readouts.show_plots = on
        self.readouts.panel.visible = on

    def _compare(self) -> None:
        res = self.session.compare()
        if not res:
            self.compare_md.content = "No case could be designed with these weights."
            return
        half = self.session.params.foot_length / 2
        lines = []
        with self.client.atomic():
            for case in PAPER_CASES:
                plot, r = self.plot_compare[case], res.get(case)
                if r is None:
                    plot.visible = False
                    lines.append(f"- **{CASE_LABELS[case]}**: cannot be designed with these weights")
                    continue
                ys = (r["cop_left"] * 1e3, r["cop_right"] * 1e3)
                ax = axis(*extent(*ys), 1.0)
                edges = ((-half * 1e3, "heel"), (half * 1e3, "toe"))
                opts = options(ax, "mm", self.readouts.font, edges, x_range=(0.0, float(r["t"][-1])))
                plot.scales, plot.axes, plot.padding = opts["scales"], opts["axes"], opts["padding"]
                plot.data = (r["t"], *ys)
                plot.visible = True
                lines.append(f"- **{CASE_LABELS[case]}**: {self._compare_summary(r)}")
        self.compare_md.content = "\n".join(lines) + f"\n\nFoot edges at ±{half * 1e3:.0f} mm."

    @staticmethod
    def _compare_summary(r: dict) -> str:
        if r["leaves_foot"] is not None:
            return f"leaves the foot at {r['leaves_foot']:.1f} s (the linear model no longer applies)"
        left, right = r["cop_left"][-1] * 1e3, r["cop_right"][-1] * 1e3
        t = r["t"][-1]
        fmt = lambda v: signed(v, 2)  # noqa: E731
        return f"CoP left / right after {t:.0f} s: {fmt(left)} / {fmt(right)} mm (gap {fmt(left - right)} mm)"

    # -- the Tour --------------------------------------------------------------------------
    def _lesson_text(self) -> str:
        les = LESSONS[self._lesson]
        return (
            f"### {les['title']} ({self._lesson + 1}/{len(LESSONS)})\n\n"
            f"{lesson_text(self._lesson, self.session.params)}"
        )

    def _goto(self, i: int) -> None:
        self._lesson = i % len(LESSONS)
        self.lesson_md.content = self._lesson_text()

    def _setup_lesson(self) -> None:
        st = LESSONS[self._lesson]["setup"]
        s = self.session
        s.setup(st["case"], st["offsets"], st.get("scenario"), st.get("foot", "right"), st.get("push"))
        self.readouts.trail.clear()
        with self.client.atomic():  # the widgets mirror the session (these do not act again)
            self.case.value = s.case
            self.offset_left.value, self.offset_right.value = s.offsets
            self.scenario.value = st.get("scenario") or "none"
            self.scenario_foot.value = st.get("foot", "right")
            if "push_size" in st:
                self.push_size.value = st["push_size"]
            self.case_text.content = self._case_text(s.case)
        self._sync_weights()
        self._show_design()

    # -- the camera ------------------------------------------------------------------------
    def set_view(self, name: str) -> None:
        """Frame the biped with preset ``name`` in this browser's canvas."""
        preset = self._choice(name, PRESETS, "view")
        cam = getattr(self.client, "camera", None)
        if cam is None:  # a server's GUI: every viewer has its own camera
            return
        size = (int(cam.image_width), int(cam.image_height))
        v = frame(self._corners[preset.subject], preset, *size)
        with self.client.atomic():
            cam.fov = v.fov
            cam.up_direction = v.up
            cam.position = v.position
            cam.look_at = v.look_at
        self._view, self._canvas = (name, v), size

    def _camera_moved(self, cam) -> None:
        """On the browser's first camera message, and when its canvas changes size while the
        view is still the preset last applied, (re)frame with that preset."""
        size = (int(cam.image_width), int(cam.image_height))
        if size == self._canvas or size[0] <= 0 or size[1] <= 0:
            return
        name = DEFAULT_VIEW
        if self._view is not None:
            name, v = self._view
            if np.linalg.norm(np.subtract(cam.position, v.position)) > 1e-3:
                self._canvas = size  # the student moved the camera: leave it
                return
        self._guard(self.set_view, name)

    # -- texts -----------------------------------------------------------------------------
    def _case_text(self, case: str) -> str:
        return f"*{CASE_LABELS[case]}*: {CASES.get(case, 'your own K, typed under Gains')}"

    def _weights_text(self, case: str) -> str:
        if case in ("robot", "custom"):
            return f"*{case}* has fixed gains: Q and R do not apply."
        nat = native(case)
        m = weight_shapes(case)[1]
        states = ", ".join(STATE_LABELS.get(x, x) for x in nat.states)
        return (
            f"log10 Q, R of *{case}*'s own design ({states}; {m} input{'s' if m > 1 else ''}); unused: off."
        )

    def _sync_weights(self) -> None:
        """Label the Q sliders with the case's own states and turn off those it ignores."""
        case = self.session.case
        fixed = case in ("robot", "custom")
        n, m = (0, 0) if fixed else weight_shapes(case)
        names = [] if fixed else [STATE_LABELS.get(x, x) for x in native(case).states]
        with self.client.atomic():
            for i, sl in enumerate(self.q):
                sl.disabled = i >= n
                sl.label = f"log10 Q {names[i] if i < n else Q_NAMES[i] + ' (unused)'}"
            for j, sl in enumerate(self.r):
                sl.disabled = j >= m
                sl.label = f"log10 R {j + 1}{'' if j < m else ' (unused)'}"
            self.weights_text.content = self._weights_text(case)

    # -- per plot tick ---------------------------------------------------------------------
    def draw(self, session: LabSession, f: Frame, put: Put) -> None:
        """Collect, through ``put``, the panel's updates for frame ``f`` (only what changed)."""
        ro = self.readouts
        ro.draw(session, f, put)
        ro.put_if_changed(self.after_fall, "visible", "after_fall", session.stopped is not None, put)
        ro.put_if_changed(self.pause, "label", "pause", "Run" if session.paused else "Pause", put)
        ro.put_if_changed(self.step_btn, "disabled", "step", not session.paused, put)
