"""Robustness on the MuJoCo biped, beyond the paper: what each case survives.

Per case (the four of Sec. III and Eq. 10's robot gains): the largest right-ankle
miscalibration and the largest forward push survived (by bisection over short runs), and
which support changes under the right foot it stands through.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from footlab.reproduce.claim import bisect, plain
from footlab.reproduce.mujoco_claims import fall_time
from footlab.sim.biped import BipedParams
from footlab.sim.design import K_ROBOT, design
from footlab.sim.disturbances import SCENARIOS, Push, Scenario
from footlab.sim.mujoco_sim import run

PUSH_AT = 0.5  # s, when the robustness pushes and scenarios start
_CONTACT_EVENTS = ("toe_lift", "heel_lift", "airborne")
ROBUST_CASES = ("sum", "difference", "independent", "coupled", "robot")


@dataclass(frozen=True)
class Robustness:
    """Per case: largest right-ankle miscalibration and forward push survived, scenario survival."""

    cases: tuple[str, ...]
    max_offset: dict  # case -> N m (largest |d_R| with no fall within offset_horizon)
    max_push: dict  # case -> N s (force x push_duration), with the paper's offsets
    scenarios: dict  # case -> {scenario: survived (no fall)}
    flat_throughout: dict  # case -> {scenario: survived with no foot ever rocking or lifting}
    offset_horizon: float  # s
    push_horizon: float  # s
    push_duration: float  # s
    scenario_horizon: float  # s
    offset_range: tuple[float, float]  # N m searched
    push_range: tuple[float, float]  # N s searched
    iterations: int
    field_notes: str = field(default="")

    def to_dict(self) -> dict:
        return {
            k: plain(v) if not isinstance(v, dict) else {kk: plain(vv) for kk, vv in v.items()}
            for k, v in self.__dict__.items()
        }


def _largest(survives, lo: float, hi: float, iterations: int) -> float:
    """Largest x in [lo, hi] with survives(x), assuming survival is monotone in x."""
    if survives(hi):
        return hi
    if not survives(lo):
        return lo
    return bisect(survives, lo, hi, iterations)[0]


def robustness(
    iterations: int = 7,
    offset_horizon: float = 6.0,
    push_horizon: float = 3.0,
    scenario_horizon: float = 5.0,
    offset_range: tuple[float, float] = (0.0, 40.0),
    push_range: tuple[float, float] = (0.0, 8.0),
    push_duration: float = 0.1,
) -> Robustness:
    """Bisection over short MuJoCo runs (no auto reset; survival = no fall event)."""
    bp = BipedParams()
    gains = {c: (K_ROBOT if c == "robot" else design(c, bp.balance).K) for c in ROBUST_CASES}

    def ok(K, duration, **kw) -> bool:
        return not math.isfinite(fall_time(run(K, bp, duration=duration, auto_reset=False, **kw)))

    max_offset, max_push, scen, flat_end = {}, {}, {}, {}
    for c, K in gains.items():
        max_offset[c] = _largest(
            lambda x, K=K: ok(K, offset_horizon, offsets=(0.0, -x)), *offset_range, iterations
        )
        max_push[c] = _largest(
            lambda J, K=K: ok(K, push_horizon, pushes=[Push(PUSH_AT, push_duration, J / push_duration)]),
            *push_range,
            iterations,
        )
        res, flat = {}, {}
        for kind in ("none", *SCENARIOS):
            sc = [] if kind == "none" else [Scenario(kind, foot="right", t=PUSH_AT)]
            r = run(K, bp, duration=scenario_horizon, auto_reset=False, scenarios=sc)
            res[kind] = not math.isfinite(fall_time(r))
            flat[kind] = res[kind] and not any(e["kind"] in _CONTACT_EVENTS for e in r.events)
        scen[c] = res
        flat_end[c] = flat
    return Robustness(
        cases=ROBUST_CASES,
        max_offset=max_offset,
        max_push=max_push,
        scenarios=scen,
        flat_throughout=flat_end,
        offset_horizon=offset_horizon,
        push_horizon=push_horizon,
        push_duration=push_duration,
        scenario_horizon=scenario_horizon,
        offset_range=offset_range,
        push_range=push_range,
        iterations=iterations,
        field_notes="offset: right ankle d_R = -x, left 0; push: forward at the CoM height l = I/(m l) at "
        "t = 0.5 s with the paper's offsets (0, -0.5) N m; scenarios on the right foot at t = 0.5 s with the "
        "paper's offsets; 'none' is the same run with no scenario. Survival: no fall event (tilt past "
        f"{bp.fall_angle:g} rad, CoM below half height) within the horizon; 'flat': survived with no foot "
        "ever rocking "
        "or lifting. Resolution: range / 2^iterations.",
    )
