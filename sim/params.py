"""Table I of the paper, plus what the centre-of-pressure readout needs."""

from __future__ import annotations

from dataclasses import dataclass

from footlab.sim.checks import FootlabError, check_positive

FALL_ANGLE = 0.35  # rad (20°): a body leaning further is falling (and the linear model is void)
TS_MAX = 0.1  # s, the longest time step the Euler model of Eq. 3 is taken at


@dataclass(frozen=True)
class BalanceParams:
    """Single-link inverted pendulum on two ankles (Table I defaults).

    The paper gives only m·l and I. The CoP of a foot needs its vertical load, so the
    mass must be chosen: by default we read the pendulum as a point mass, I = m l², hence
    l = I / (m l) = 1.528 m and m = (m l)² / I = 22.44 kg, each of ``feet`` feet carrying
    m g / feet. Set ``mass`` to use another (the CoP scales as 1 / mass; nothing else in
    the linear model depends on it).
    """

    ml: float = 34.29  # mass x length, kg m
    inertia: float = 52.39  # rotational inertia about the ankle axis, kg m^2
    g: float = 9.81  # gravitational acceleration, m/s^2
    ts: float = 0.001  # controller / simulation time step, s
    mass: float | None = None  # body mass carried by the feet, kg; None -> (ml)^2 / I
    foot_length: float = 0.10  # heel-to-toe length, m; ankle at mid-foot (paper: 10 cm)

    def __post_init__(self) -> None:
        for name, unit in (("ml", "kg m"), ("inertia", "kg m^2"), ("g", "m/s^2"), ("ts", "s")):
            check_positive(name, getattr(self, name), unit)
        if self.mass is not None:
            check_positive("mass", self.mass, "kg")
        check_positive("foot_length", self.foot_length, "m")
        if self.ts > TS_MAX:
            raise FootlabError(f"ts must be <= {TS_MAX:g} s for the Euler model of Eq. 3; got {self.ts}")

    @property
    def length(self) -> float:
        """Pendulum length of the point-mass reading, m."""
        return self.inertia / self.ml

    @property
    def body_mass(self) -> float:
        """Mass carried by the feet, kg."""
        return self.mass if self.mass is not None else self.ml**2 / self.inertia

    def foot_load(self, feet: int = 2) -> float:
        """Vertical load on each foot in quiet stance, N."""
        return self.body_mass * self.g / feet

    def to_dict(self) -> dict[str, float]:
        return {
            "ml": self.ml,
            "inertia": self.inertia,
            "g": self.g,
            "ts": self.ts,
            "mass": self.body_mass,
            "foot_length": self.foot_length,
        }
