"""One lab session per browser: its MuJoCo biped, its controller, its plots.

``LabSession`` is everything a student can do in the lab, with no viser import: the
viewer (``server.lab``) only turns GUI events into calls of these methods and draws what
``frame()`` and ``plots()`` return. Every method takes the session's lock, so GUI
callbacks (viser's thread pool) and the scheduler thread (``server.scheduler``) never see
a half-updated simulation.

Controller switches are live. The integrators a_left, a_right are part of the common
state x = [θ, θ̇, a_left, a_right] that every case reads (each integrates the torque its
own ankle applied), so a switch keeps them, as ``BipedSim.set_controller`` does: the new
gains act on the torque history so far, and the body sees a torque step of
-(K_new - K_old) x. Reset puts the body back in quiet stance with both integrators at 0.

A fall is caught by ``BipedSim``, announced through ``Frame.notices`` and reset, unless
the biped cannot stand anyway (an unstable controller, a removed support) or the student
asked to pause on a fall: then the session stops at the fall, says why, and waits for
Reset instead of falling again every few seconds.

Every change a student makes (case, weights, custom K, offsets, push, support change,
time scale) is an event with its sim time, next to the sim's contact and fall events, and
the export carries them and the settings of every sample, not only the current ones.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from footlab.sim.biped import FEET, BipedParams
from footlab.sim.checks import DesignError, FootlabError, check_choice, check_matrix, check_range
from footlab.sim.contact import CONTACT_STATES
from footlab.sim.design import Design, design, from_gains, weight_shapes
from footlab.sim.disturbances import DEFAULT_OFFSETS, SCENARIOS, Scenario
from footlab.sim.linear_sim import simulate
from footlab.sim.mujoco_sim import BipedSim

log = logging.getLogger("footlab.lab")

LAB_CASES = ("sum", "difference", "independent", "coupled", "robot", "custom")
PAPER_CASES = ("sum", "difference", "independent", "coupled")  # Section III's four designs
CASE_LABELS = {
    "sum": "1 sum",
    "difference": "2 difference",
    "independent": "3 independent",
    "coupled": "4 coupled",
    "robot": "robot (Eq. 10)",
    "custom": "custom K",
}
STATE_NAMES = ("theta", "theta_dot", "a_left", "a_right")
WEIGHT_RANGE = (1e-6, 1e6)  # each Q and R diagonal entry
LOG_WEIGHT_RANGE = (math.log10(WEIGHT_RANGE[0]), math.log10(WEIGHT_RANGE[1]))  # the GUI's log sliders
OFFSET_LIMIT = 20.0  # N m per ankle: a foot carries ~140 N, so ~7 N m puts its CoP at an edge
PUSH_LIMIT = 200.0  # N: a 0.1 s push of this size knocks every design over
DEFAULT_PUSH = 20.0  # N: every paper case survives it (case 4 falls from ~33 N); the heels lift briefly
PUSH_DURATION = 0.1  # s
PUSH_SHOWN = 0.5  # s of sim time a push's arrow stays in view at least (a 0.1 s push is 3 frames)
TIME_SCALES = (0.05, 2.0)  # slowest and fastest playback
SAMPLE_DT = 0.02  # s of sim time at least between plot samples
WINDOW = 10.0  # s of sim time the plots show
HISTORY = 60.0  # s of sim time the export holds
MAX_TICK_SIM = 0.1  # s of sim time one tick may advance: an overloaded server slows, never spirals
STEP_SIM = 0.01  # s one "step" press advances while paused
COMPARE_DURATION = 10.0  # s of linear sim per case in compare()
COMPARE_POINTS = 500
# A CoP within EDGE_TOL of its support's heel or toe edge is at that edge: the foot can only
# turn about it. MuJoCo's contact keeps an edge-loaded CoP ~0.3 mm inside the sole. It is
# released once EDGE_RELEASE away (hysteresis: no chatter of events).
EDGE_TOL, EDGE_RELEASE = 1e-3, 2e-3  # m
MAX_TEXT = 1000  # characters of a typed K (8 numbers need ~60)
SERIES = ("t", "cop_left", "cop_right", "cop_joint", "tau_left", "tau_right", "theta")
# The export's per-sample settings, after SERIES and the two contact states.
SETTING_COLUMNS = ("case", "offset_left", "offset_right", "push", "scenario")
SCENARIO_KINDS = tuple(SCENARIOS)  # history code 1 + 2 i (+1 under the left foot); 0: none
UNITS = {
    "t": "s",
    "cop_left": "m forward of the left ankle",
    "cop_right": "m forward of the right ankle",
    "cop_joint": "m forward of the ankle axis",
    "tau_left": "N m, applied at the left ankle (+ pushes the body forward)",
    "tau_right": "N m, applied at the right ankle (+ pushes the body forward)",
    "theta": "rad, body lean (+ forward)",
    "contact_left": "flat | heel | toe | air (heel/toe: the CoP at that edge of the foot's support)",
    "contact_right": "flat | heel | toe | air",
    "case": "controller case running",
    "offset_left": "N m, left ankle offset torque",
    "offset_right": "N m, right ankle offset torque",
    "push": "N, horizontal push acting on the body (+ forward)",
    "scenario": "support change (foot:kind) or none",
}
_COALESCE = {"offsets", "weights", "time_scale"}  # a slider drag is one event, not fifty


def shown(value, limit: int = 40) -> str:
    """``repr(value)`` as an error message may quote it: at most ``limit`` characters."""
    try:
        r = repr(value)
    except Exception:  # a repr that fails is still no reason for a traceback
        r = f"<{type(value).__name__}>"
    if len(r) > limit:
        r = f"{r[:limit]}… ({len(r)} characters)"
    return r


def clip(text: str, limit: int = 300) -> str:
    """``text`` cut to ``limit`` characters, for a message that quotes what it was given."""
    return text if len(text) <= limit else f"{text[:limit]}… ({len(text)} characters)"


@dataclass(frozen=True)
class DesignView:
    """What the GUI shows of the active controller."""

    case: str
    K: np.ndarray  # 2 x 4 on the common state
    P: float
    D: float
    I1: float
    I2: float
    cross_coupling: float | None
    poles: np.ndarray  # complex, z-plane (one per common state)
    stability_margin: float  # max |z| over the visible modes
    stable: bool
    warning: str | None  # unstable or unsolvable (the previous gains then stay active)
    hidden: np.ndarray = field(default_factory=lambda: np.zeros(4, bool))  # per pole: seen by nothing
    symmetric: bool = True  # rows of K are permutations of each other (Eq. 5)


@dataclass
class Frame:
    """One scene update: poses and what the markers show (world frame, m, N)."""

    t: float
    poses: dict[str, tuple[np.ndarray, np.ndarray]]  # body name -> (position, wxyz)
    cop: dict[str, float]  # per foot, forward of its ankle (nan when airborne)
    cop_world: dict[str, np.ndarray]  # per foot
    grf: dict[str, np.ndarray]  # per foot, ground reaction on the foot
    contact: dict[str, str]  # flat | heel | toe | air (heel/toe: the CoP at that edge of its support)
    cop_joint: float
    theta: float
    tau: tuple[float, float]
    fallen: bool
    notices: list[str] = field(default_factory=list)  # falls and resets since the last frame
    support: dict[str, tuple[float, float] | None] = field(default_factory=dict)  # heel, toe edge per foot, m
    push: float = 0.0  # N on the body now (kept in view PUSH_SHOWN s after a short push)
    stopped: str | None = None  # why the session stopped at a fall (None: it runs or is paused)


class Ring:
    """Fixed-size ring buffer of ``n`` samples (one row per SAMPLE_DT of sim time). With
    ``doubled`` each row is written twice, ``n`` rows apart, so the last ``n`` rows are always
    one block: ``view`` is one copy instead of a concatenation (the plots' ring, read 10 times
    a second; the export's is read once)."""

    def __init__(self, n: int, cols: int, doubled: bool = False):
        self.k, self.doubled = n, doubled
        self.a = np.full((2 * n if doubled else n, cols), np.nan)
        self.n = 0  # rows written in total

    def push(self, row) -> None:
        i = self.n % self.k
        self.a[i] = row
        if self.doubled:
            self.a[i + self.k] = self.a[i]
        self.n += 1

    def clear(self) -> None:
        self.a[:] = np.nan
        self.n = 0

    def view(self) -> np.ndarray:
        """Rows oldest first (a copy)."""
        k = self.k
        if self.n <= k:
            return self.a[: self.n].copy()
        i = self.n % k
        if self.doubled:
            return self.a[i : i + k].copy()
        return np.concatenate([self.a[i:k], self.a[:i]])


def _check_case(case) -> str:
    return check_choice("case", case, LAB_CASES)


def _check_weights(name: str, values, n: int) -> tuple[float, ...]:
    try:
        values = list(values)
    except TypeError:
        raise FootlabError(f"{name} diagonal must be numbers; got {shown(values)}") from None
    if len(values) != n:
        raise FootlabError(f"{name} diagonal must have {n} entries; got {len(values)}")
    lo, hi = WEIGHT_RANGE
    return tuple(check_range(f"{name}[{i}]", x, lo, hi) for i, x in enumerate(values))


def parse_gain(text: str) -> np.ndarray:
    """A 2 x 4 K from text: 8 numbers, row by row, separated by commas, spaces or ';'."""
    text = str(text)
    if len(text) > MAX_TEXT:
        raise FootlabError(f"K must be 8 numbers; got {len(text)} characters of text")
    parts = [p for p in text.replace(";", " ").replace(",", " ").split() if p]
    if len(parts) != 8:
        raise FootlabError(f"K needs 8 numbers (2 rows: theta, theta_dot, a_left, a_right); got {len(parts)}")
    values = []
    for p in parts:
        try:
            values.append(float(p))
        except ValueError:
            raise FootlabError(f"K must be numbers; {shown(p, 20)} is not one") from None
    return check_matrix("K", np.reshape(values, (2, 4)), (2, 4), context="(2 ankles x 4 states)")


def _view(d: Design, warning: str | None = None) -> DesignView:
    s = d.structure
    if warning is None and not s.stable:
        warning = (
            f"unstable closed loop (max |z| = {s.stability_margin:.6f} >= 1): "
            "the biped will fall, and the lab stops at the fall"
        )
    return DesignView(
        d.case,
        np.array(d.K, float),
        s.P,
        s.D,
        s.I1,
        s.I2,
        s.cross_coupling,
        s.poles,
        s.stability_margin,
        s.stable,
        warning,
        np.asarray(s.hidden, bool),
        bool(s.symmetric),
    )


class LabSession:
    """One student's lab: a live ``BipedSim`` and everything the GUI can change.

    Methods raise ``FootlabError`` (a ``ValueError``) on bad input and leave the session
    as it was; they never raise anything else on any input.
    """

    def __init__(self, sid: str, params: BipedParams | None = None, case: str = "coupled") -> None:
        self.sid = sid
        self.params = params or BipedParams()
        self.lock = threading.RLock()
        self.Q = (1.0, 1.0, 1.0, 1.0)  # diagonal, first weight_shapes(case)[0] used
        self.R = (1.0, 1.0)
        self.custom_K = np.array(from_gains(np.zeros((2, 4)), self.params.balance).K)
        self.case = _check_case(case)
        self.offsets = tuple(float(v) for v in DEFAULT_OFFSETS)
        self.scenario: Scenario | None = None
        self.paused = False
        self.pause_on_fall = False
        self.stopped: str | None = None  # why the session stopped at a fall
        self.time_scale = 1.0
        self.created = time.monotonic()
        self.started = time.time()  # wall clock: the export's file name
        self.sim = BipedSim(self.params, design(case, self.params.balance).K, self.offsets, case=case)
        self.design = _view(design(case, self.params.balance))
        half = self.params.foot_length / 2
        self.support: dict[str, tuple[float, float] | None] = dict.fromkeys(FEET, (-half, half))
        self.contact = dict.fromkeys(FEET, "flat")  # the sim's state, or heel/toe at a support edge
        self.events: deque[dict] = deque(maxlen=500)  # the latest contact, fall and settings events
        cols = len(SERIES) + 2 + len(SETTING_COLUMNS)
        self.ring = Ring(int(round(WINDOW / SAMPLE_DT)) + 1, cols, doubled=True)
        self.history = Ring(int(round(HISTORY / SAMPLE_DT)), cols)  # export: the last minute
        self._pending: list[str] = []
        self._last_sample = -math.inf
        self._sensed = None
        self._push: tuple[float, float, float] | None = None  # (start, end s, force N) of the last push
        self._scheduled: list[tuple[float, float]] = []  # (sim time, force N) of pushes to come
        self._record()
        self.errors = 0  # exceptions contained in this session
        self.falls = 0
        self.frames_merged = 0  # frames drawn but merged into one its browser had not been sent yet

    # -- events -----------------------------------------------------------------------------
    def _note(self, kind: str, foot: str | None = None, **fields) -> None:
        """A settings event at the current sim time (consecutive slider moves coalesce)."""
        e = {"t": float(self.sim.t), "kind": kind, "foot": foot, **fields}
        last = self.events[-1] if self.events else None
        if last is not None and kind in _COALESCE and last["kind"] == kind and e["t"] - last["t"] < 0.25:
            self.events[-1] = e
        else:
            self.events.append(e)

    # -- controller -------------------------------------------------------------------------
    def _design(self, case: str) -> Design:
        if case == "custom":
            return from_gains(self.custom_K, self.params.balance)
        if case == "robot":
            return design("robot", self.params.balance)
        n, m = weight_shapes(case)
        return design(case, self.params.balance, Q=self.Q[:n], R=self.R[:m])

    def _apply(self, case: str) -> DesignView:
        """Design ``case`` with the current weights and switch to it; on failure keep the
        gains running and report why."""
        try:
            d = self._design(case)
        except DesignError as e:
            self.design = replace(self.design, warning=f"cannot design: {e}")
            return self.design
        self.sim.set_controller(d.K, d.case)
        if case != self.case:
            self._note("case", value=case)
        self.case = case
        self.design = _view(d)
        return self.design

    def set_case(self, case: str) -> DesignView:
        with self.lock:
            return self._apply(_check_case(case))

    def set_weights(self, Q=None, R=None) -> DesignView:
        """New Q and/or R diagonals (4 and 2 entries; a case uses as many as its native
        state and inputs have); the current case is redesigned live."""
        with self.lock:
            Q = self.Q if Q is None else _check_weights("Q", Q, 4)
            R = self.R if R is None else _check_weights("R", R, 2)
            if (Q, R) != (self.Q, self.R):
                self._note("weights", Q=list(Q), R=list(R))
            self.Q, self.R = Q, R
            if self.case in ("robot", "custom"):
                return self.design
            return self._apply(self.case)

    def set_custom_gain(self, K) -> DesignView:
        """Run a K typed by the user (2 x 4 or text of 8 numbers): case ``custom``."""
        with self.lock:
            K = parse_gain(K) if isinstance(K, str) else check_matrix("K", K, (2, 4))
            self.custom_K = K
            self._note("custom_K", value=K.tolist())
            return self._apply("custom")

    # -- disturbances -----------------------------------------------------------------------
    def set_offsets(self, left: float, right: float) -> None:
        with self.lock:
            vals = [
                check_range(f"{name} offset", v, -OFFSET_LIMIT, OFFSET_LIMIT, "N m")
                for name, v in (("left", left), ("right", right))
            ]
            self.sim.set_offsets(vals)
            if tuple(vals) != self.offsets:
                self._note("offsets", value=vals)
            self.offsets = (vals[0], vals[1])

    def push(self, force: float, duration: float = PUSH_DURATION) -> None:
        """A horizontal push at the body's CoM height: ``force`` N, + forward."""
        with self.lock:
            force = check_range("push force", force, -PUSH_LIMIT, PUSH_LIMIT, "N")
            self._push_now(force, duration)

    def _push_now(self, force: float, duration: float = PUSH_DURATION) -> None:
        self.sim.push(force, duration)
        t = self.sim.t
        self._push = (t, t + duration, force)
        self._note("push", value=force, duration=duration)

    def schedule_push(self, delay: float, force: float) -> None:
        """A push of ``force`` N, ``delay`` s of sim time from now (a lesson's experiment)."""
        with self.lock:
            force = check_range("push force", force, -PUSH_LIMIT, PUSH_LIMIT, "N")
            delay = check_range("push delay", delay, 0.0, WINDOW, "s")
            self._scheduled.append((self.sim.t + delay, force))
            self._scheduled.sort()

    def set_scenario(self, kind: str | None, foot: str = "right") -> None:
        """A support change under ``foot`` now (``None`` or "none": two flat feet)."""
        with self.lock:
            if kind in (None, "none"):
                self.sim.set_scenario(None)
                changed, self.scenario = self.scenario is not None, None
            else:
                check_choice("scenario", kind, ("none", *SCENARIOS))
                check_choice("scenario foot", foot, FEET)
                sc = Scenario(kind, foot=foot)
                self.sim.set_scenario(sc)
                changed, self.scenario = sc != self.scenario, sc
            half = self.params.foot_length / 2
            self.support = dict.fromkeys(FEET, (-half, half))
            sc = self.scenario
            if sc is not None and sc.kind == "short_foot":
                self.support[sc.foot] = (-half + sc.heel_cut, half - sc.toe_cut)
            elif sc is not None and sc.kind == "removed_support":
                self.support[sc.foot] = None
            if changed:
                self._note(
                    "scenario", foot=None if sc is None else sc.foot, value="none" if sc is None else sc.kind
                )

    def reset(self) -> None:
        """Quiet stance, integrators zero, plots cleared; settings kept. Ends a stop at a fall."""
        with self.lock:
            self._reset()

    def _reset(self) -> None:
        self.sim.reset()
        self._sensed = None
        self._push = None
        self._scheduled.clear()
        if self.stopped is not None:
            self.stopped, self.paused = None, False
        self._consume_events()
        self.contact = dict.fromkeys(FEET, "flat")
        self.ring.clear()
        self._record()

    def setup(self, case: str, offsets, scenario: str | None = None, foot: str = "right", push=None) -> None:
        """A lesson's experiment in one step: case, offsets and support change set, the
        biped reset, and ``push`` = (delay s, force N) scheduled if given."""
        with self.lock:
            self.set_case(case)
            self.set_offsets(*offsets)
            self.set_scenario(scenario, foot)
            self._reset()
            self.paused = False
            if push is not None:
                self.schedule_push(*push)

    # -- time -------------------------------------------------------------------------------
    def set_paused(self, paused: bool) -> None:
        """Pause or run; running a session stopped at a fall resets it first."""
        with self.lock:
            if not paused and self.stopped is not None:
                self._reset()
            self.paused = bool(paused)

    def set_pause_on_fall(self, on: bool) -> None:
        with self.lock:
            self.pause_on_fall = bool(on)

    def set_time_scale(self, scale: float) -> None:
        with self.lock:
            scale = check_range("time scale", scale, *TIME_SCALES)
            if scale != self.time_scale:
                self._note("time_scale", value=scale)
            self.time_scale = scale

    def step(self, seconds: float = STEP_SIM) -> None:
        """Advance ``seconds`` of sim time now (the single-step button, while paused)."""
        with self.lock:
            self._advance(max(1, int(round(seconds / self.sim.ts))))

    def advance(self, steps: int) -> int:
        """Advance ``steps`` physics steps unless paused; returns the steps taken."""
        with self.lock:
            if self.paused or steps <= 0:
                return 0
            self._advance(int(steps))
            return int(steps)

    def _advance(self, n: int) -> None:
        # One sim.step per tick (its per-call overhead is ~10 physics steps), split only at a
        # scheduled push; a plot sample whenever SAMPLE_DT of sim time has passed.
        ts = self.sim.ts
        while n > 0:
            k = n
            if self._scheduled:
                due = int(round((self._scheduled[0][0] - self.sim.t) / ts))
                if due <= 0:
                    self._push_now(self._scheduled.pop(0)[1])
                    continue
                k = min(n, due)
            self.sim.step(k)
            n -= k
            self._consume_events()
            if self.stopped is not None:  # stopped at a fall: stay at the fall
                break
        self._update_contact()
        if self.sim.t - self._last_sample >= SAMPLE_DT - 0.5 * ts:
            self._record()

    def _sensors(self):
        """The sim's readings now, decoded once per sim step (frame() and _record share them)."""
        if self._sensed is None or self._sensed.t != self.sim.t:
            self._sensed = self.sim.sensors()
        return self._sensed

    def _update_contact(self) -> None:
        """Each foot's state: the sim's (air, or heel/toe when only that end touches), or
        heel/toe when its CoP is at that edge of its support, which is how a cut sole shows
        its shortened edge (the sim's rule measures a quarter of the whole sole)."""
        s = self._sensors()
        for f in FEET:
            state, cop, old = s.feet[f].contact, s.feet[f].cop, self.contact[f]
            if state == "flat" and self.support[f] is not None and math.isfinite(cop):
                heel, toe = self.support[f]
                near = EDGE_RELEASE if old in ("heel", "toe") else EDGE_TOL
                if cop <= heel + near:
                    state = "heel"
                elif cop >= toe - near:
                    state = "toe"
                if state != "flat" and state != old and not s.fallen:
                    self.events.append(
                        {"t": float(s.t), "kind": "edge", "foot": f, "edge": state, "cop": float(cop)}
                    )
            self.contact[f] = state

    def _record(self) -> None:
        s = self._sensors()
        self._last_sample = s.t
        L, R = s.feet["left"], s.feet["right"]
        code = {"flat": 0, "heel": 1, "toe": 2, "air": 3}
        push = self._push[2] if self._push is not None and self._push[0] <= s.t < self._push[1] else 0.0
        sc = self.scenario
        scen = 0 if sc is None else 1 + 2 * SCENARIO_KINDS.index(sc.kind) + (sc.foot == "left")
        row = (
            s.t,
            L.cop,
            R.cop,
            s.cop_joint,
            s.tau[0],
            s.tau[1],
            s.theta,
            code[self.contact["left"]],
            code[self.contact["right"]],
            LAB_CASES.index(self.case),
            self.offsets[0],
            self.offsets[1],
            push,
            scen,
        )
        self.ring.push(row)
        self.history.push(row)

    def _stop_reason(self) -> str | None:
        """Why the session should stop at a fall rather than reset and fall again."""
        sc = self.scenario
        if sc is not None and sc.kind == "removed_support":
            p = self.params
            return (
                f"with the {sc.foot} foot's support removed the biped stands on one "
                f"{p.foot_width * 100:.0f} cm wide foot with its centre of mass "
                f"{p.stance_width / 2 * 100:.0f} cm to the side: it cannot stand"
            )
        if not self.design.stable:
            return (
                f"the controller is unstable (max |z| = {self.design.stability_margin:.6f}): "
                "it would fall again after every reset"
            )
        if self.pause_on_fall:
            return "pause on fall is on"
        return None

    def _consume_events(self) -> None:
        new = list(self.sim.events)
        self.sim.events.clear()  # the session owns its sim: it keeps its own bounded log
        for e in new:
            self.events.append(e)
            if e["kind"] == "fall":
                self.falls += 1
                why = self.sim.fall_reason or "fall"
                reason = self._stop_reason() if self.stopped is None else None
                if reason is None:
                    self._pending.append(f"The biped fell at t = {e['t']:.2f} s ({why}); it will be reset.")
                    continue
                self.stopped, self.paused = reason, True
                self.events.append({"t": e["t"], "kind": "stop", "foot": None, "reason": reason})
                self._pending.append(
                    f"The biped fell at t = {e['t']:.2f} s ({why}). Stopped: {reason}. Press Reset to try again."
                )
            elif e["kind"] == "reset":
                self._pending.append(f"Reset at t = {e['t']:.2f} s.")

    # -- what the viewer draws --------------------------------------------------------------
    @property
    def samples(self) -> int:
        """Plot samples recorded so far: the plots changed if this did."""
        return self.ring.n

    def frame(self) -> Frame:
        with self.lock:
            s = self._sensors()
            notices, self._pending = self._pending, []
            push = 0.0
            if self._push is not None:
                t0, t1, force = self._push
                if t0 <= s.t < max(t1, t0 + PUSH_SHOWN):
                    push = force
            return Frame(
                t=s.t,
                poses=self.sim.frames(),
                cop={f: s.feet[f].cop for f in FEET},
                cop_world={f: np.array(s.feet[f].cop_world) for f in FEET},
                grf={f: np.array(s.feet[f].grf) for f in FEET},
                contact=dict(self.contact),
                cop_joint=s.cop_joint,
                theta=s.theta,
                tau=s.tau,
                fallen=s.fallen,
                notices=notices,
                support=dict(self.support),
                push=push,
                stopped=self.stopped,
            )

    def plot_rows(self) -> np.ndarray:
        """The rolling window (the last WINDOW s of sim time): a row per sample, oldest first,
        a column per SERIES name (a copy)."""
        with self.lock:
            a = self.ring.view()
        if len(a):  # sim time only grows (a reset clears the ring)
            a = a[np.searchsorted(a[:, 0], a[-1, 0] - WINDOW) :]
        return a[:, : len(SERIES)]

    def plots(self) -> dict[str, np.ndarray]:
        """The rolling window (the last WINDOW s of sim time), one array per SERIES name."""
        a = self.plot_rows()
        return {name: a[:, i] for i, name in enumerate(SERIES)}

    def gain_map(self) -> dict[str, tuple[float, float] | None]:
        """(I1, I2) of each case designed with the current Q and R, of the robot's Eq. 10,
        and of the running gains (``current``); None where a case cannot be designed."""
        with self.lock:
            out: dict[str, tuple[float, float] | None] = {}
            for case in (*PAPER_CASES, "robot"):
                try:
                    st = self._design(case).structure
                    out[case] = (st.I1, st.I2)
                except FootlabError:
                    out[case] = None
            out["current"] = (self.design.I1, self.design.I2)
            return out

    def compare(self, duration: float = COMPARE_DURATION) -> dict[str, dict]:
        """The four cases of Section III on the linear model with the current weights and
        offsets: per case t and the CoP of each foot (m), decimated to COMPARE_POINTS, and
        ``leaves_foot``: the time (s) a CoP first passes a foot's edge (None if never), after
        which the linear model no longer applies and the series are NaN."""
        with self.lock:
            offsets, designs = self.offsets, {}
            for case in PAPER_CASES:
                try:
                    designs[case] = self._design(case)
                except FootlabError:
                    continue
        out = {}
        params = self.params.linear_params()
        half = params.foot_length / 2
        for case, d in designs.items():
            with np.errstate(all="ignore"):
                run = simulate(d.K, params=params, offsets=offsets, duration=duration)
            off = ~(np.abs(run.cop) <= half).all(axis=1)  # past an edge, or not finite
            leaves = float(run.t[np.argmax(off)]) if off.any() else None
            foot = FEET[int(np.argmax(~(np.abs(run.cop[np.argmax(off)]) <= half)))] if off.any() else None
            idx = np.linspace(0, len(run.t) - 1, COMPARE_POINTS).round().astype(int)
            series = {
                "cop_left": run.cop[idx, 0].copy(),
                "cop_right": run.cop[idx, 1].copy(),
                "cop_joint": run.cop_joint[idx].copy(),
            }
            if leaves is not None:
                for v in series.values():
                    v[run.t[idx] > leaves] = np.nan
            out[case] = {"t": run.t[idx], **series, "leaves_foot": leaves, "foot": foot}
        return out

    def settings(self) -> dict:
        with self.lock:
            n, m = weight_shapes(self.case) if self.case not in ("custom",) else (4, 2)
            return {
                "case": self.case,
                "K": self.design.K.tolist(),
                "Q_diag": list(self.Q[:n]) if self.case not in ("robot", "custom") else None,
                "R_diag": list(self.R[:m]) if self.case not in ("robot", "custom") else None,
                "offsets": {"left": self.offsets[0], "right": self.offsets[1]},
                "scenario": None
                if self.scenario is None
                else {"kind": self.scenario.kind, "foot": self.scenario.foot},
                "time_scale": self.time_scale,
                "paused": self.paused,
                "sim_time": self.sim.t,
                "stable": self.design.stable,
            }

    def export(self, fmt: str = "csv") -> tuple[str, bytes]:
        """(filename, content) of the recorded series (up to the last minute), the settings
        in force at every sample, the events in that span and the settings now. The file is
        named for the run: its start, the cases it covers and its span of sim time."""
        check_choice("export format", fmt, ("csv", "json"))
        with self.lock:
            a = self.history.view()
            settings = self.settings()
            events = list(self.events)
        cols = {name: a[:, i] for i, name in enumerate(SERIES)}
        k = len(SERIES)
        contact = {
            f"contact_{f}": [CONTACT_STATES[int(v)] if v == v else "" for v in a[:, k + j]]
            for j, f in enumerate(FEET)
        }
        cases = [LAB_CASES[int(v)] for v in a[:, k + 2]]
        scen = []
        for v in a[:, k + 6]:
            c = int(v) - 1
            scen.append("none" if c < 0 else f"{FEET[1 - c % 2]}:{SCENARIO_KINDS[c // 2]}")
        setting_cols = {
            "case": cases,
            "offset_left": a[:, k + 3],
            "offset_right": a[:, k + 4],
            "push": a[:, k + 5],
            "scenario": scen,
        }
        t0 = float(a[0, 0]) if len(a) else 0.0
        t1 = float(a[-1, 0]) if len(a) else 0.0
        events = [e for e in events if e["t"] >= t0 - 1e-9]
        covered = list(dict.fromkeys(cases)) or [settings["case"]]
        start = time.strftime("%Y%m%d-%H%M%S", time.localtime(self.started))
        stamp = f"footlab-{start}-{'+'.join(covered)}-t{t0:.0f}-{t1:.0f}s"
        run = {
            "started": time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(self.started)),
            "cases": covered,
            "t0": t0,
            "t1": t1,
        }

        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        if fmt == "json":
            body = {
                "run": run,
                "settings": settings,
                "units": UNITS,
                "series": {n: [num(x) for x in v] for n, v in cols.items()}
                | contact
                | {n: v if isinstance(v, list) else [num(x) for x in v] for n, v in setting_cols.items()},
                "events": events,
            }
            return f"{stamp}.json", json.dumps(body, indent=1, allow_nan=False).encode()
        buf = io.StringIO()
        buf.write(
            f"# footlab lab export: run started {run['started']}, sim time {t0:.2f} to {t1:.2f} s, "
            f"cases {', '.join(covered)}\n"
        )
        buf.write(f"# settings now: {json.dumps(settings, allow_nan=False)}\n")
        names = [*SERIES, *contact, *setting_cols]
        buf.write("# units: " + "; ".join(f"{n} [{UNITS[n]}]" for n in names) + "\n")
        for e in events:
            extra = ", ".join(
                f"{key}={json.dumps(v)}" for key, v in e.items() if key not in ("t", "kind") and v is not None
            )
            buf.write(f"# event t={e['t']:.3f} s: {e['kind']}{' (' + extra + ')' if extra else ''}\n")
        w = csv.writer(buf)
        w.writerow(names)
        for i in range(len(a)):
            w.writerow(
                [("" if not math.isfinite(cols[n][i]) else f"{cols[n][i]:.9g}") for n in SERIES]
                + [contact[c][i] for c in contact]
                + [
                    v[i] if isinstance(v, list) else ("" if not math.isfinite(v[i]) else f"{v[i]:.9g}")
                    for v in setting_cols.values()
                ]
            )
        return f"{stamp}.csv", buf.getvalue().encode()
