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
A diverging sim (a fall, a non-finite state) is caught by ``BipedSim``, announced through
``Frame.notices`` and reset.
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
from dataclasses import dataclass, field

import numpy as np

from footlab.sim.biped import FEET, BipedParams
from footlab.sim.checks import DesignError, FootlabError, check_matrix
from footlab.sim.design import Design, design, from_gains, weight_shapes
from footlab.sim.contact import CONTACT_STATES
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
WEIGHT_RANGE = (1e-6, 1e6)  # each Q and R diagonal entry, as the log sliders allow
OFFSET_LIMIT = 20.0  # N m per ankle: a foot carries ~140 N, so ~7 N m puts its CoP at an edge
PUSH_LIMIT = 500.0  # N
PUSH_DURATION = 0.1  # s
TIME_SCALES = (0.05, 2.0)  # slowest and fastest playback
SAMPLE_DT = 0.02  # s of sim time at least between plot samples (the worker's tick, at 1x: 25 ms)
WINDOW = 10.0  # s of sim time the plots show
MAX_TICK_SIM = 0.1  # s of sim time one tick may advance: an overloaded server slows, never spirals
STEP_SIM = 0.01  # s one "step" press advances while paused
COMPARE_DURATION = 10.0  # s of linear sim per case in compare()
COMPARE_POINTS = 500
SERIES = ("t", "cop_left", "cop_right", "cop_joint", "tau_left", "tau_right", "theta")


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
    poles: np.ndarray  # complex
    stability_margin: float  # max |z| over the visible modes
    stable: bool
    warning: str | None  # unstable or unsolvable (the previous gains then stay active)


@dataclass
class Frame:
    """One scene update: poses and what the markers show (world frame, m, N)."""

    t: float
    poses: dict[str, tuple[np.ndarray, np.ndarray]]  # body name -> (position, wxyz)
    cop: dict[str, float]  # per foot, forward of its ankle (nan when airborne)
    cop_world: dict[str, np.ndarray]  # per foot
    grf: dict[str, np.ndarray]  # per foot, ground reaction on the foot
    contact: dict[str, str]  # flat | heel | toe | air
    cop_joint: float
    theta: float
    tau: tuple[float, float]
    fallen: bool
    notices: list[str] = field(default_factory=list)  # falls and resets since the last frame


class Ring:
    """Fixed-size ring buffer of plot samples (one row per SAMPLE_DT of sim time)."""

    def __init__(self, n: int, cols: int):
        self.a = np.full((n, cols), np.nan)
        self.n = 0  # rows written in total

    def push(self, row) -> None:
        self.a[self.n % len(self.a)] = row
        self.n += 1

    def clear(self) -> None:
        self.a[:] = np.nan
        self.n = 0

    def view(self) -> np.ndarray:
        """Rows oldest first."""
        k = len(self.a)
        if self.n <= k:
            return self.a[: self.n].copy()
        i = self.n % k
        return np.concatenate([self.a[i:], self.a[:i]])


def _check_case(case: str) -> str:
    if case not in LAB_CASES:
        raise FootlabError(f"unknown case {case!r}; choose one of {', '.join(LAB_CASES)}")
    return case


def _as_float(what: str, value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise FootlabError(f"{what} must be a number; got {value!r}") from None


def _check_weights(name: str, values, n: int) -> tuple[float, ...]:
    try:
        v = [float(x) for x in values]
    except (TypeError, ValueError):
        raise FootlabError(f"{name} diagonal must be numbers") from None
    if len(v) != n:
        raise FootlabError(f"{name} diagonal must have {n} entries; got {len(v)}")
    lo, hi = WEIGHT_RANGE
    for i, x in enumerate(v):
        if not (math.isfinite(x) and lo <= x <= hi):
            raise FootlabError(f"{name}[{i}] must be from {lo:g} to {hi:g}; got {x}")
    return tuple(v)


def parse_gain(text: str) -> np.ndarray:
    """A 2 x 4 K from text: 8 numbers, row by row, separated by commas, spaces or ';'."""
    parts = [p for p in str(text).replace(";", " ").replace(",", " ").split() if p]
    if len(parts) != 8:
        raise FootlabError(f"K needs 8 numbers (2 rows: theta, theta_dot, a_left, a_right); got {len(parts)}")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise FootlabError(f"K must be numbers; got {text!r}") from None
    return check_matrix("K", np.reshape(values, (2, 4)), (2, 4), context="(2 ankles x 4 states)")


def _view(d: Design, warning: str | None = None) -> DesignView:
    s = d.structure
    if warning is None and not s.stable:
        warning = (
            f"unstable closed loop (max |z| = {s.stability_margin:.6f} >= 1): "
            "the biped will fall and be reset"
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
        self.time_scale = 1.0
        self.created = time.monotonic()
        self.sim = BipedSim(self.params, design(case, self.params.balance).K, self.offsets, case=case)
        self.design = _view(design(case, self.params.balance))
        self.events: deque[dict] = deque(maxlen=200)  # the latest contact / fall / reset events
        self.ring = Ring(int(round(WINDOW / SAMPLE_DT)) + 1, len(SERIES) + 2)
        self.history = Ring(int(round(60.0 / SAMPLE_DT)), len(SERIES) + 2)  # export: the last minute
        self._pending: list[str] = []
        self._last_sample = -math.inf
        self._sensed = None
        self._record()
        self.errors = 0  # exceptions contained in this session
        self.falls = 0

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
            self.design = DesignView(**{**self.design.__dict__, "warning": f"cannot design: {e}"})
            return self.design
        self.sim.set_controller(d.K, d.case)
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
            self.Q, self.R = Q, R
            if self.case in ("robot", "custom"):
                return self.design
            return self._apply(self.case)

    def set_custom_gain(self, K) -> DesignView:
        """Run a K typed by the user (2 x 4 or text of 8 numbers): case ``custom``."""
        with self.lock:
            K = parse_gain(K) if isinstance(K, str) else check_matrix("K", K, (2, 4))
            self.custom_K = K
            return self._apply("custom")

    # -- disturbances -----------------------------------------------------------------------
    def set_offsets(self, left: float, right: float) -> None:
        with self.lock:
            vals = []
            for name, v in (("left", left), ("right", right)):
                v = _as_float(f"{name} offset", v)
                if not (math.isfinite(v) and abs(v) <= OFFSET_LIMIT):
                    raise FootlabError(f"{name} offset must be within ±{OFFSET_LIMIT:g} N m; got {v}")
                vals.append(v)
            self.sim.set_offsets(vals)
            self.offsets = (vals[0], vals[1])

    def push(self, force: float, duration: float = PUSH_DURATION) -> None:
        """A horizontal push at the body's CoM height: ``force`` N, + forward."""
        with self.lock:
            force = _as_float("push force", force)
            if not (math.isfinite(force) and abs(force) <= PUSH_LIMIT):
                raise FootlabError(f"push force must be within ±{PUSH_LIMIT:g} N; got {force}")
            self.sim.push(force, duration)

    def set_scenario(self, kind: str | None, foot: str = "right") -> None:
        """A support change under ``foot`` now (``None`` or "none": two flat feet)."""
        with self.lock:
            if kind in (None, "none"):
                self.sim.set_scenario(None)
                self.scenario = None
                return
            if kind not in SCENARIOS:
                raise FootlabError(f"unknown scenario {kind!r}; choose none or one of {', '.join(SCENARIOS)}")
            sc = Scenario(kind, foot=foot)
            self.sim.set_scenario(sc)
            self.scenario = sc

    def reset(self) -> None:
        """Quiet stance, integrators zero, plots cleared; settings kept."""
        with self.lock:
            self.sim.reset()
            self._sensed = None
            self._consume_events()
            self.ring.clear()
            self._record()

    # -- time -------------------------------------------------------------------------------
    def set_paused(self, paused: bool) -> None:
        with self.lock:
            self.paused = bool(paused)

    def set_time_scale(self, scale: float) -> None:
        with self.lock:
            scale = _as_float("time scale", scale)
            lo, hi = TIME_SCALES
            if not (math.isfinite(scale) and lo <= scale <= hi):
                raise FootlabError(f"time scale must be from {lo:g} to {hi:g}; got {scale}")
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
        # One sim.step per tick (its per-call overhead is ~10 physics steps); a plot sample
        # whenever SAMPLE_DT of sim time has passed since the last one.
        self.sim.step(n)
        if self.sim.t - self._last_sample >= SAMPLE_DT - 0.5 * self.sim.ts:
            self._record()
        self._consume_events()

    def _sensors(self):
        """The sim's readings now, decoded once per sim step (frame() and _record share them)."""
        if self._sensed is None or self._sensed.t != self.sim.t:
            self._sensed = self.sim.sensors()
        return self._sensed

    def _record(self) -> None:
        s = self._sensors()
        self._last_sample = s.t
        L, R = s.feet["left"], s.feet["right"]
        code = {"flat": 0, "heel": 1, "toe": 2, "air": 3}
        row = (s.t, L.cop, R.cop, s.cop_joint, s.tau[0], s.tau[1], s.theta, code[L.contact], code[R.contact])
        self.ring.push(row)
        self.history.push(row)

    def _consume_events(self) -> None:
        new = list(self.sim.events)
        self.sim.events.clear()  # the session owns its sim: it keeps its own bounded log
        for e in new:
            self.events.append(e)
            if e["kind"] == "fall":
                self.falls += 1
                why = self.sim.fall_reason or "fall"
                self._pending.append(f"The biped fell at t = {e['t']:.2f} s ({why}); it will be reset.")
            elif e["kind"] == "reset":
                self._pending.append(f"Reset at t = {e['t']:.2f} s.")

    # -- what the viewer draws --------------------------------------------------------------
    def frame(self) -> Frame:
        with self.lock:
            s = self._sensors()
            notices, self._pending = self._pending, []
            return Frame(
                t=s.t,
                poses=self.sim.frames(),
                cop={f: s.feet[f].cop for f in FEET},
                cop_world={f: np.array(s.feet[f].cop_world) for f in FEET},
                grf={f: np.array(s.feet[f].grf) for f in FEET},
                contact={f: s.feet[f].contact for f in FEET},
                cop_joint=s.cop_joint,
                theta=s.theta,
                tau=s.tau,
                fallen=s.fallen,
                notices=notices,
            )

    def plots(self) -> dict[str, np.ndarray]:
        """The rolling window (the last WINDOW s of sim time), one array per SERIES name."""
        with self.lock:
            a = self.ring.view()
        if len(a):
            a = a[a[:, 0] >= a[-1, 0] - WINDOW]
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

    def compare(self, duration: float = COMPARE_DURATION) -> dict[str, dict[str, np.ndarray]]:
        """The four cases of Section III on the linear model with the current weights and
        offsets: per case t and the CoP of each foot (m), decimated to COMPARE_POINTS."""
        with self.lock:
            offsets, designs = self.offsets, {}
            for case in PAPER_CASES:
                try:
                    designs[case] = self._design(case)
                except FootlabError:
                    continue
        out = {}
        params = self.params.linear_params()
        for case, d in designs.items():
            with np.errstate(all="ignore"):
                run = simulate(d.K, params=params, offsets=offsets, duration=duration)
            idx = np.linspace(0, len(run.t) - 1, COMPARE_POINTS).round().astype(int)
            out[case] = {
                "t": run.t[idx],
                "cop_left": run.cop[idx, 0],
                "cop_right": run.cop[idx, 1],
                "cop_joint": run.cop_joint[idx],
            }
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
        """(filename, content) of the recorded series (up to the last minute) and settings."""
        if fmt not in ("csv", "json"):
            raise FootlabError(f"export format must be csv or json; got {fmt!r}")
        with self.lock:
            a = self.history.view()
            settings = self.settings()
            events = list(self.events)
        cols = {name: a[:, i] for i, name in enumerate(SERIES)}
        contact = {
            f"contact_{f}": [CONTACT_STATES[int(v)] if v == v else "" for v in a[:, len(SERIES) + j]]
            for j, f in enumerate(FEET)
        }
        stamp = f"footlab-{settings['case']}-t{settings['sim_time']:.0f}s"

        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        if fmt == "json":
            body = {
                "settings": settings,
                "units": {"t": "s", "cop": "m forward of the ankle", "tau": "N m", "theta": "rad"},
                "series": {k: [num(x) for x in v] for k, v in cols.items()} | contact,
                "events": events,
            }
            return f"{stamp}.json", json.dumps(body, indent=1, allow_nan=False).encode()
        buf = io.StringIO()
        buf.write(f"# footlab lab export; settings: {json.dumps(settings, allow_nan=False)}\n")
        w = csv.writer(buf)
        w.writerow([*SERIES, *contact])
        for i in range(len(a)):
            w.writerow(
                [("" if not math.isfinite(cols[k][i]) else f"{cols[k][i]:.9g}") for k in SERIES]
                + [contact[c][i] for c in contact]
            )
        return f"{stamp}.csv", buf.getvalue().encode()
