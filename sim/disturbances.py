"""What acts on the biped besides its controller: offsets, pushes, support changes, noise.

Shared by both simulators (``sim.linear_sim``, ``sim.mujoco_sim``), so a push or an offset
means the same on either engine.

- ``DEFAULT_OFFSETS``: the paper's miscalibration, an extra -0.5 N m on the right ankle.
- ``Push``: a horizontal force at the centre of mass (height l = I / (m l) above the ankle
  axis) for a while. Pushes add up where they overlap; ``push_forces`` turns a list of them
  into the piecewise-constant force per time step that both engines apply.
- ``Scenario`` (``SCENARIOS``): a change of the support under one foot (MuJoCo only).
- ``Noise``: Gaussian noise on what the controller reads (MuJoCo only).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from footlab.sim.biped import FEET
from footlab.sim.checks import (
    FootlabError,
    check_choice,
    check_finite,
    check_positive,
    check_range,
    check_type,
)

DEFAULT_OFFSETS = (0.0, -0.5)  # N m, left and right: the paper's right-ankle miscalibration
# Pushes per run. The cost is linear in their number (a sort and a cumulative sum), so the cap
# only bounds the memory of one request; a 1 MiB REST body holds about 30,000 pushes.
MAX_PUSHES = 25_000
_INF = float("inf")


@dataclass(frozen=True)
class Push:
    """A horizontal force on the body at its centre of mass.

    It acts on the time steps k with round(t / ts) <= k < round((t + duration) / ts), at
    least one step; where pushes overlap their forces add.
    """

    t: float  # start, s
    duration: float  # s
    force: float  # N, + pushes forward

    def __post_init__(self) -> None:
        t, d, f = self.t, self.duration, self.force
        if type(t) is type(d) is type(f) is float and 0.0 <= t < _INF and 0.0 < d < _INF and -_INF < f < _INF:
            return  # the common case in one comparison (a REST request may hold 25,000 pushes)
        check_range("push t", self.t, 0.0, unit="s")
        check_positive("push duration", self.duration, "s")
        check_finite("push force", self.force)


def check_pushes(pushes: Sequence[Push]) -> tuple[Push, ...]:
    """The pushes of one run: ``Push`` objects, at most ``MAX_PUSHES`` of them."""
    pushes = tuple(pushes)
    if len(pushes) > MAX_PUSHES:
        raise FootlabError(f"{len(pushes)} pushes exceed the limit of MAX_PUSHES = {MAX_PUSHES} per run")
    for p in pushes:
        check_type("each push", p, Push, "footlab.sim.disturbances.Push")
    return pushes


def push_forces(pushes: Sequence[Push], ts: float, steps: int) -> np.ndarray:
    """The summed push force on each of ``steps`` time steps of ``ts`` s, N, [steps].

    One pass over the sorted start and end steps (a cumulative sum of the force changes),
    so the cost is linear in the steps plus the pushes, however the pushes overlap.
    """
    change = np.zeros(steps + 1)
    active = np.zeros(steps + 1, dtype=np.int64)
    if pushes:
        t = np.array([p.t for p in pushes])
        end = t + np.array([p.duration for p in pushes])
        f = np.array([p.force for p in pushes])
        # Clamped to the run before rounding, so a push far in the future cannot overflow.
        on = np.rint(np.minimum(t, steps * ts) / ts).astype(np.int64)
        off = np.maximum(np.rint(np.minimum(end, steps * ts) / ts).astype(np.int64), on + 1)
        on, off = np.minimum(on, steps), np.minimum(off, steps)
        np.add.at(change, on, f)
        np.add.at(change, off, -f)
        np.add.at(active, on, 1)
        np.add.at(active, off, -1)
    force = np.cumsum(change[:steps])
    # Where no push acts the force is exactly 0, not the rounding left by adding and
    # subtracting the same forces.
    force[np.cumsum(active[:steps]) == 0] = 0.0
    return force


SCENARIOS = {
    "short_foot": "one foot's contact region shortened (its sole cut at heel and/or toe)",
    "compliant_pad": "one foot stands on a compliant pad (a soft contact)",
    "raised_support": "one foot's support rises by `height` over `ramp` seconds",
    "removed_support": "one foot's support disappears (its contacts are switched off)",
}


@dataclass(frozen=True)
class Scenario:
    """A support change under one foot, switched on at time ``t`` (in a run) or live."""

    kind: str  # one of SCENARIOS
    foot: str = "right"  # "left" | "right"
    t: float = 0.0  # s, when a run switches it on
    heel_cut: float = 0.03  # m of sole removed at the heel (short_foot)
    toe_cut: float = 0.0  # m of sole removed at the toe (short_foot)
    pad_timeconst: float = 0.1  # s, contact time constant of the pad (floor: 0.02): 2.5 mm sink
    pad_dampratio: float = 1.0  # damping ratio of the pad
    height: float = 0.003  # m the support rises (raised_support); the body rolls by height / stance
    ramp: float = 0.5  # s over which it rises

    def __post_init__(self) -> None:
        check_choice("scenario", self.kind, SCENARIOS)
        check_choice("scenario foot", self.foot, FEET)
        check_range("scenario t", self.t, 0.0, unit="s")
        check_range("heel_cut", self.heel_cut, 0.0, unit="m")
        check_range("toe_cut", self.toe_cut, 0.0, unit="m")
        for name, unit in (("pad_timeconst", "s"), ("pad_dampratio", ""), ("height", "m"), ("ramp", "s")):
            check_positive(name, getattr(self, name), unit)


@dataclass(frozen=True)
class Noise:
    """Gaussian sensor noise (standard deviations) on what the controller reads."""

    theta: float = 0.0  # rad
    theta_dot: float = 0.0  # rad/s
    torque: float = 0.0  # N m, on each measured ankle torque fed to the integrators

    def __post_init__(self) -> None:
        for name, unit in (("theta", "rad"), ("theta_dot", "rad/s"), ("torque", "N m")):
            check_range(f"noise {name}", getattr(self, name), 0.0, unit=unit)

    @property
    def active(self) -> bool:
        return self.theta > 0 or self.theta_dot > 0 or self.torque > 0
