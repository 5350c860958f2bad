"""The read-only part of the lab's GUI: what a session shows, with no controls.

``Readouts(gui, session)`` builds, on any viser ``GuiApi`` (a client's or a server's: a
presenter's broadcast view works the same), the status line and the readout where the
caller's GUI context is, and a panel docked on the left with the **Force plate**, the
**Plots** and the **Design** (gain map, pole plot, modes, gain ranges); ``add_design()`` adds
K and the design's warnings wherever the caller is. ``draw(session, frame, put)`` collects at the plot
rate what changed, as ``(handle, property, value)`` operations, so an unchanged session
sends nothing. It never needs a ``ClientHandle``: no notifications, no downloads.

Costs per draw are fixed: the texts are short, the force plate's trail has a fixed number
of samples, the plots are sent only when a sample was added, and everything about a design
(gain map, modes, gain range) is computed once per design, not per frame.
"""

from __future__ import annotations

import math
import threading

import numpy as np

from footlab.server import gains, plots
from footlab.server.content import (
    HEX,
    ROCKING_HEX,
    design_markdown,
    foot_load,
    gain_map_svg,
    signed,
)
from footlab.server.forceplate import PlateTrail, forceplate_svg
from footlab.server.scene import Put
from footlab.server.session import CASE_LABELS, SAMPLE_DT, DesignView, Frame, LabSession
from footlab.server.wire import PLOT_DTYPE
from footlab.sim.biped import FEET
from footlab.sim.model import plant

PANEL_WIDTH = 400  # px of the left panel: the force plate and plots at a readable size
PLOT_POINTS = 260  # samples a plot is sent at most: about one per 1.3 px of its width in the panel
_SCALE = np.array([1.0, 1e3, 1e3, 1e3, 1.0, 1.0, 1e3])  # SERIES as plotted: s, mm (CoP), N m, mrad
FONT, LARGE_FONT = 12, 17  # px of plot and figure labels, normal and Large text
LARGE_CSS = (
    "<style>:root{--mantine-scale:1.3 !important}.footlab-readout{font-size:1.35em !important}</style>"
)
EVENT_TEXT = {
    "toe_lift": "{foot} toe lifts (on its heel)",
    "heel_lift": "{foot} heel lifts (on its toe)",
    "airborne": "{foot} foot in the air",
    "fall": "fall",
    "reset": "reset",
    "stop": "stopped",
    "case": "case {value}",
    "weights": "Q, R changed",
    "custom_K": "custom K",
    "time_scale": "time ×{value:g}",
}


def event_text(e: dict) -> str:
    """One event as the log shows it."""
    kind = e["kind"]
    if kind == "edge":
        return f"{e['foot']} CoP at its {e['edge']} edge ({e['cop'] * 1e3:+.1f} mm)"
    if kind == "offsets":
        return f"offsets {e['value'][0]:g} / {e['value'][1]:g} N m"
    if kind == "push":
        return f"push {e['value']:+g} N"
    if kind == "scenario":
        return "support: none" if e["value"] == "none" else f"support: {e['value']} under {e['foot']}"
    tpl = EVENT_TEXT.get(kind, kind)
    return tpl.format(**{k: v for k, v in e.items() if k != "kind"})


def mm(v: float) -> str:
    return "–" if not math.isfinite(v) else f"{signed(v * 1e3, 2)} mm"


class Readouts:
    """Status, readout, force plate, plots, gain map and design readout of one session."""

    def __init__(self, gui, session: LabSession, large: bool = False) -> None:
        self.gui, self.session = gui, session
        self.large = large
        self.fixed_axes = False
        self.zoom = 1.0
        self.show_plots = True
        self._texts: dict[str, object] = {}  # last value sent per (handle, property) key
        self._events: tuple[int, dict, str] | None = None  # (count, last event, text) formatted
        self._axes: dict[str, plots.Axis] = {}
        self._samples = -1
        self._design: DesignView | None = None
        self._design_texts: tuple[DesignView, dict[str, str]] | None = None
        self._design_lock = threading.Lock()
        self.trail = PlateTrail(FEET)
        self._trail_t = -1.0
        p = session.params
        self.A, self.B = plant(p.balance, 2)
        load = foot_load(p)
        self.edge_torque = load * p.foot_length / 2  # N m at one ankle that puts its CoP at an edge
        self.lean_limit = 2 * self.edge_torque / (p.balance.ml * p.balance.g)  # rad both feet can hold
        self._build()

    # -- built once ------------------------------------------------------------------------
    def _build(self) -> None:
        gui, s = self.gui, self.session
        self.style = gui.add_html(LARGE_CSS if self.large else "")
        self.status = gui.add_markdown(self.status_text(s))
        self.readout = gui.add_html("")
        panel = gui.add_panel()
        with panel.add_tab("Force plate"):
            self.plate = gui.add_html("")
            self.event_log = gui.add_markdown("")
        with panel.add_tab("Plots"):
            gui.add_markdown(
                f'CoP forward of each ankle: <span style="color:{HEX["left"]}">■ left</span> '
                f'<span style="color:{HEX["right"]}">■ right</span> '
                f'<span style="color:{HEX["joint"]}">■ joint (dashed)</span>; red dashes: the '
                "feet's limits."
            )
            self.plot_cop = self._uplot("CoP forward of the ankle (mm)", ("left", "right", "joint"))
            self.plot_tau = self._uplot("ankle torque (N m)", ("left", "right"))
            self.plot_theta = self._uplot("body angle θ (mrad)", ("θ",))
        with panel.add_tab("Design"):
            gui.add_markdown(
                "**Gain map**: the integral gains of Eq. 5 for each case, designed with the current Q and R; "
                "the ring is the running controller. Axes linear within ±10⁻³, logarithmic beyond; the "
                "range never moves. Case 4 sits far from the I1 axis: cross-coupling."
            )
            self.map = gui.add_html("")
            gui.add_markdown("**Poles** of the running controller, in continuous time:")
            self.poles = gui.add_html("")
            self.modes_md = gui.add_markdown("")
        panel.dock_left()
        panel.set_width(PANEL_WIDTH)
        self.panel = panel
        self.design_md = self.warnings_md = None

    def add_design(self) -> None:
        """K with its structure and the design's warnings, in the caller's GUI context."""
        self.design_md = self.gui.add_markdown("")
        self.warnings_md = self.gui.add_markdown("")

    def _uplot(self, title: str, names: tuple[str, ...]):
        cols = {"left": HEX["left"], "right": HEX["right"], "joint": HEX["joint"], "θ": "#555"}
        series = [{"label": "t (s)"}] + [
            {
                "label": n,
                "stroke": cols.get(n, "#333"),
                "width": 2,
                **({"dash": [6, 4]} if n == "joint" else {}),
            }
            for n in names
        ]
        data = tuple(np.zeros(2) for _ in range(len(names) + 1))
        return self.gui.add_uplot(data, tuple(series), title=title, aspect=1.9)

    # -- options ---------------------------------------------------------------------------
    @property
    def font(self) -> int:
        return LARGE_FONT if self.large else FONT

    def set_large(self, on: bool) -> None:
        self.large = bool(on)
        self.style.content = LARGE_CSS if self.large else ""
        self.resend()

    def set_fixed_axes(self, on: bool) -> None:
        self.fixed_axes = bool(on)
        self._axes.clear()

    def set_zoom(self, zoom: float) -> None:
        self.zoom = float(zoom)

    def resend(self) -> None:
        """Forget what was sent: the next ``draw`` sends everything again."""
        self._texts.clear()
        self._axes.clear()
        self._samples = -1
        self._design = None

    # -- texts -----------------------------------------------------------------------------
    @staticmethod
    def status_text(s: LabSession) -> str:
        state = "paused" if s.paused else f"running ×{s.time_scale:g}"
        line = f"t = {s.sim.t:.2f} s · case **{CASE_LABELS[s.case]}** · {state}"
        if s.stopped:
            line += f"\n\n**Stopped:** {s.stopped}. Press **Reset** to try again."
        return line

    def readout_text(self, f: Frame) -> str:
        def foot(name: str) -> str:
            st = f.contact[name]
            tag = {"flat": "flat", "air": "in the air"}.get(st, f"{st} edge")
            style = f' style="color:{ROCKING_HEX};font-weight:bold"' if st in ("heel", "toe") else ""
            return (
                f'<span style="color:{HEX[name]};font-weight:bold">■ {name} CoP {mm(f.cop[name])}</span> '
                f"<span{style}>{tag}</span>"
            )

        return (
            f'<div class="footlab-readout" style="font-size:15px;line-height:1.4">{foot("left")}<br>'
            f"{foot('right')}<br>joint CoP {mm(f.cop_joint)} · θ {signed(f.theta * 1e3, 3)} mrad<br>"
            f"τ {signed(f.tau[0], 2)} / {signed(f.tau[1], 2)} N m</div>"
        )

    def events_text(self, session: LabSession) -> str:
        """The last six events, newest first; formatted again only when an event was added or
        replaced (a new dict each time: the cache holds the last one, so its id is not reused)."""
        events = session.events
        try:
            key = (len(events), events[-1])
        except IndexError:
            return ""
        cached = self._events
        if cached is not None and cached[0] == key[0] and cached[1] is key[1]:
            return cached[2]
        ev = list(events)[-6:]
        text = "**Events** (sim time): " + "; ".join(f"{e['t']:.2f} s {event_text(e)}" for e in reversed(ev))
        self._events = (*key, text)
        return text

    def design_texts(self, session: LabSession) -> tuple[DesignView, dict[str, str]]:
        """Everything shown of the session's design, computed once per design (GUI callbacks
        call this right after a change, so the scheduler's draw finds it done)."""
        d = session.design
        with self._design_lock:
            cached = self._design_texts
            if cached is not None and cached[0] is d:
                return cached
        ts = session.params.balance.ts
        ms = gains.modes(d, self.A, self.B, ts)
        warn = gains.warnings(d, self.A, self.B, ts)
        hidden = gains.hidden_sentence(d, self.A, self.B)
        ranges = gains.gain_range(d, self.A, self.B)
        texts = {
            "design": design_markdown(d) + ("" if d.symmetric else "\n\n" + gains.rows_markdown(d)),
            "warnings": "\n\n".join([*(f"> ⚠️ {w}" for w in warn), *([hidden] if hidden else [])]),
            "poles": gains.pole_plot_svg(ms, font=self.font),
            "modes": "**Modes** (s = ln z / t_s; τ = −1/Re s):\n\n"
            + gains.modes_markdown(ms)
            + (f"\n\n{hidden}" if hidden else "")
            + "\n\n"
            + gains.gain_range_markdown(ranges),
            "map": gain_map_svg(session.gain_map(), font=self.font),
        }
        with self._design_lock:
            self._design_texts = (d, texts)
        return d, texts

    # -- per plot tick ---------------------------------------------------------------------
    def put_if_changed(self, handle, prop: str, key: str, value, put: Put) -> None:
        """Send ``value`` only when it differs from what this view last sent under ``key``."""
        if self._texts.get(key) != value:
            self._texts[key] = value
            put((handle, prop, value))

    def draw(self, session: LabSession, f: Frame, put: Put) -> None:
        """Collect, through ``put``, the updates for frame ``f`` (only what changed)."""
        self.put_if_changed(self.status, "content", "status", self.status_text(session), put)
        self.put_if_changed(self.readout, "content", "readout", self.readout_text(f), put)
        self.put_if_changed(self.event_log, "content", "events", self.events_text(session), put)
        self._draw_plate(session, f, put)
        if session.design is not self._design:
            d, texts = self.design_texts(session)
            self._design = d
            self.put_if_changed(self.map, "content", "map", texts["map"], put)
            self.put_if_changed(self.poles, "content", "poles", texts["poles"], put)
            self.put_if_changed(self.modes_md, "content", "modes", texts["modes"], put)
            if self.design_md is not None:
                self.put_if_changed(self.design_md, "content", "design", texts["design"], put)
                self.put_if_changed(self.warnings_md, "content", "warnings", texts["warnings"], put)
        if self.show_plots and session.samples != self._samples:
            self._samples = session.samples
            self._draw_plots(session, f, put)

    def _draw_plate(self, session: LabSession, f: Frame, put: Put) -> None:
        lateral = {}
        for foot in FEET:
            ankle = f.poses[f"{foot}_foot"][0]
            lateral[foot] = (f.cop[foot], float(f.cop_world[foot][1] - ankle[1]))
        if not f.fallen and f.t != self._trail_t:  # paused: the trail holds still
            self._trail_t = f.t
            self.trail.add(lateral)
        p = session.params
        svg = forceplate_svg(
            p.foot_length,
            p.foot_width,
            f.support,
            lateral,
            f.cop_joint,
            f.contact,
            self.trail,
            self.zoom,
            self.font + 1,
        )
        self.put_if_changed(self.plate, "content", "plate", svg, put)

    def _limits(self, f: Frame) -> dict[str, tuple[tuple[float, str], ...]]:
        half = self.session.params.foot_length / 2
        cop: list[tuple[float, str]] = [(-half * 1e3, "heel"), (half * 1e3, "toe")]
        for foot in FEET:
            sup = f.support.get(foot)
            if sup is not None and sup != (-half, half):
                if sup[0] != -half:
                    cop.append((sup[0] * 1e3, f"{foot} cut heel"))
                if sup[1] != half:
                    cop.append((sup[1] * 1e3, f"{foot} cut toe"))
        e = self.edge_torque
        return {
            "cop": tuple(cop),
            "tau": ((e, "CoP at heel"), (-e, "CoP at toe")),
            "theta": ((self.lean_limit * 1e3, "feet's limit"), (-self.lean_limit * 1e3, "feet's limit")),
        }

    def _draw_plots(self, session: LabSession, f: Frame, put: Put) -> None:
        # The whole window in a few numpy calls, not a few per series (numpy's per-call cost
        # was most of a plot round): the ranges from every sample, one thinning for all.
        series = session.plot_rows().T.copy()  # a series per row
        if series.shape[1] < 2:
            return
        lo, hi = ((v * _SCALE).tolist() for v in plots.extents(series))  # scaling keeps the order
        keep = plots.kept(series[0], PLOT_POINTS, SAMPLE_DT)
        shown = (series[:, keep] * _SCALE[:, None]).astype(PLOT_DTYPE)
        limits = self._limits(f)
        half = session.params.foot_length / 2 * 1e3
        plotted = {
            "cop": (self.plot_cop, (1, 2, 3), 1.0, (-1.1 * half, 1.1 * half), "mm"),
            "tau": (self.plot_tau, (4, 5), 0.1, (-1.2 * self.edge_torque, 1.2 * self.edge_torque), "N m"),
            "theta": (
                self.plot_theta,
                (6,),
                0.1,
                (-1.2 * self.lean_limit * 1e3, 1.2 * self.lean_limit * 1e3),
                "mrad",
            ),
        }
        for key, (handle, cols, min_half, fixed, unit) in plotted.items():
            finite = [c for c in cols if lo[c] == lo[c]]  # NaN: a series with no finite value
            lo_c = min(lo[c] for c in finite) if finite else math.nan
            hi_c = max(hi[c] for c in finite) if finite else math.nan
            ax = plots.axis(lo_c, hi_c, min_half, fixed if self.fixed_axes else None, self._axes.get(key))
            self._axes[key] = ax
            opt_key = (ax, limits[key], self.font)
            if self._texts.get(f"{key}.opts") != opt_key:  # new options only when the axis moved
                self._texts[f"{key}.opts"] = opt_key
                opts = plots.options(ax, unit, self.font, limits[key])
                for prop in ("scales", "axes", "padding"):
                    self.put_if_changed(handle, prop, f"{key}.{prop}", opts[prop], put)
            put((handle, "data", (shown[0], *(shown[c] for c in cols))))
