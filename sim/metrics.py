"""Centres of pressure and what a run did: final values, peaks, settling, foot-edge events.

Shared by the linear and the MuJoCo simulators so both report the same fields.
Sign conventions: x forward; θ > 0 leans forward; τ_i > 0 is an ankle torque on the body
pushing it forward. A foot in equilibrium carries -τ_i about the ankle, which the floor
balances by moving that foot's CoP to x_i = -τ_i / F_i (F_i its vertical load), so the
forward lean resisted by τ < 0 puts the CoP in front of the ankle, as in a person.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, TypedDict, overload

import numpy as np
from numpy.typing import ArrayLike

from footlab.sim.params import FALL_ANGLE


def foot_names(feet: int) -> list[str]:
    return ["left", "right"] if feet == 2 else [str(i + 1) for i in range(feet)]


def cop_from_torque(tau: np.ndarray, load: np.ndarray | float) -> np.ndarray:
    """CoP forward of the ankle, m, of a foot applying ankle torque ``tau`` under ``load`` N."""
    return -np.asarray(tau) / load


@overload  # a tuple of floats is array-like too: for one, this first signature is the one meant
def joint_cop(cop: tuple[float, ...], load: tuple[float, ...]) -> float: ...  # type: ignore[overload-overlap]
@overload
def joint_cop(cop: ArrayLike, load: ArrayLike) -> np.ndarray: ...
def joint_cop(cop: Any, load: Any) -> Any:
    """Load-weighted mean of the feet's CoPs (the ZMP of the feet together), m.

    ``cop`` and ``load`` (N) are [..., feet] (or, for one instant, tuples of floats: then a
    float). A foot without load (in the air, its CoP NaN) counts for nothing; NaN where no
    foot carries load.
    """
    if isinstance(cop, tuple):  # one instant as Python floats (the live readout): numpy costs ~10x
        total = sum(load)
        moment = sum(c * w for c, w in zip(cop, load, strict=True) if w != 0)
        return moment / total if total > 0 else math.nan
    cop = np.asarray(cop, float)
    load = np.broadcast_to(np.asarray(load, float), cop.shape)
    moment = np.einsum("...i,...i->...", np.where(load != 0, cop, 0.0), load)
    total = np.einsum("...i->...", load)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(total > 0, moment / total, np.nan)


class Event(TypedDict):
    """Something that happened in a run: a foot rocking or lifting, a fall, a reset."""

    t: float  # s
    kind: str  # heel_lift | toe_lift | airborne | fall | reset
    foot: str | None  # left | right (or 1..N), None for the whole body


@dataclass(frozen=True)
class Run:
    """Time series of one simulation; arrays over time t [T], per-foot arrays [T, feet]."""

    t: np.ndarray  # s
    theta: np.ndarray  # rad
    theta_dot: np.ndarray  # rad/s
    tau: np.ndarray  # applied ankle torque, N m
    cop: np.ndarray  # per-foot CoP forward of its ankle, m
    cop_joint: np.ndarray  # m
    load: np.ndarray  # vertical load per foot, N
    integrators: np.ndarray  # a_i, N m s
    foot_length: float  # m; ankle at mid-foot
    events: list[Event] = field(default_factory=list)
    extra_series: dict[str, list[str]] = field(default_factory=dict)  # per sample (MuJoCo: contact states)

    @property
    def feet(self) -> int:
        return int(self.tau.shape[1])

    def signals(self) -> dict[str, np.ndarray]:
        """Named 1-D series: θ, θ̇, τ and CoP per foot, joint CoP."""
        out = {"theta": self.theta, "theta_dot": self.theta_dot}
        for i, name in enumerate(foot_names(self.feet)):
            out[f"tau_{name}"] = self.tau[:, i]
        for i, name in enumerate(foot_names(self.feet)):
            out[f"cop_{name}"] = self.cop[:, i]
        out["cop_joint"] = self.cop_joint
        if self.feet == 2:
            out["tau_diff"] = self.tau[:, 0] - self.tau[:, 1]
            out["tau_sum"] = self.tau[:, 0] + self.tau[:, 1]
            out["cop_diff"] = self.cop[:, 0] - self.cop[:, 1]
        return out


# Settling bands: a signal has settled once it stays within 2% of its largest excursion
# from its final value, or within these floors (below what any plot or sensor resolves).
_FLOOR = {"theta": 1e-5, "tau": 1e-3, "cop": 1e-5}  # rad (and rad/s), N m, m


def settling_time(t: np.ndarray, y: np.ndarray, floor: float) -> float | None:
    """Time after which y stays within the band of its final value; None if it does not
    settle within the first 80% of the run (diverging or still moving)."""
    if not np.all(np.isfinite(y)):
        return None
    dev = np.abs(y - y[-1])
    band = max(0.02 * float(dev.max()), floor)
    outside = np.flatnonzero(dev > band)
    ts = float(t[outside[-1] + 1]) if outside.size else float(t[0])
    return ts if ts <= t[0] + 0.8 * (t[-1] - t[0]) else None


def edge_events(run: Run) -> list[Event]:
    """Where a flat foot would start to rock: its CoP reaching the toe (heel lifts) or the
    heel (toe lifts). The linear model keeps feet flat, so these are predictions."""
    half = run.foot_length / 2
    events: list[Event] = []
    for i, name in enumerate(foot_names(run.feet)):
        c = run.cop[:, i]
        for kind, hit in (("heel_lift", c >= half), ("toe_lift", c <= -half)):
            k = np.flatnonzero(hit)
            if k.size:
                events.append({"t": float(run.t[k[0]]), "kind": kind, "foot": name})
    return sorted(events, key=lambda e: e["t"])


def summarise(run: Run) -> dict[str, Any]:
    """Final values, peaks (max |y|), settling times and events of a run.

    A foot in the air has no CoP (NaN); that is not divergence, so ``finite`` ignores it.
    ``fell`` is a lean past ``FALL_ANGLE``, a non-finite state, or a "fall" event.
    """
    sig = run.signals()
    airborne = run.load <= 0
    finite = all(np.all(np.isfinite(v)) for k, v in sig.items() if not k.startswith("cop")) and bool(
        np.all(np.isfinite(run.cop) | airborne)
    )
    final, peak, settle = {}, {}, {}
    for name, y in sig.items():
        final[name] = float(y[-1])
        with np.errstate(invalid="ignore"):
            peak[name] = float(np.nanmax(np.abs(y))) if np.any(np.isfinite(y)) else float("nan")
        settle[name] = settling_time(run.t, y, _FLOOR[name.split("_")[0]])
    fell = not finite or not peak["theta"] <= FALL_ANGLE or any(e["kind"] == "fall" for e in run.events)
    return {
        "duration": float(run.t[-1] - run.t[0]),
        "final": final,
        "peak": peak,
        "settling_time": settle,
        "finite": bool(finite),
        "fell": bool(fell),
        "events": list(run.events),
    }


def series(run: Run, max_points: int = 2000) -> dict[str, list[Any]]:
    """The run's signals decimated by a fixed stride to at most ``max_points`` samples
    (first and last kept), as lists."""
    T = run.t.shape[0]
    stride = max(1, -(-(T - 1) // max(1, max_points - 1)))
    idx = np.unique(np.r_[np.arange(0, T, stride), T - 1])
    out: dict[str, list[Any]] = {"t": run.t[idx].tolist()}
    for name, y in run.signals().items():
        out[name] = y[idx].tolist()
    for name, labels in run.extra_series.items():
        out[name] = [labels[i] for i in idx]
    return out
