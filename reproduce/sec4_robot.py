"""Section IV of the paper: the robot's gains (Eq. 10) on the nominal linear model.

Claim ``eq10_nominal``: D = 1 instead of Eq. 9's 185 is unstable on the model; the
smallest D that is stable, and (given) when the MuJoCo biped falls with these gains
(``mujoco_claims.robot_gains_fall_time``).
"""

from __future__ import annotations

import math

from footlab.reproduce.claim import Claim, bisect, number, table_one, verdict
from footlab.sim.design import K_ROBOT
from footlab.sim.model import plant
from footlab.sim.params import BalanceParams
from footlab.sim.structure import analyse


def claim_eq10_nominal(params: BalanceParams | None = None, mujoco_fall: float | None = None) -> Claim:
    p = table_one(params)
    A, B = plant(p)
    s = analyse(K_ROBOT, A, B)

    def stable(D: float) -> bool:
        K = K_ROBOT.copy()
        K[:, 1] = D
        return analyse(K, A, B).stable

    # The smallest D that stabilises Eq. 10 on the nominal model, between the robot's D = 1
    # and Eq. 9's D = 185.
    _, d_min = bisect(stable, float(K_ROBOT[0, 1]), 185.0, 40)
    nums = [
        number("largest |pole| of Eq. 10 on the nominal linear model", s.spectral_radius, ""),
        number("e-folding time of the growing oscillation", p.ts / math.log(s.spectral_radius), "s"),
        number("smallest D stabilising Eq. 10's P, I1, I2 on the nominal model", d_min, "N m s/rad"),
    ]
    if mujoco_fall is not None:
        nums.append(number("Eq. 10 on the MuJoCo biped: time of fall", mujoco_fall, "s", "inf: no fall"))
    return Claim(
        "eq10_nominal",
        "Sec. IV, Eq. 10",
        "The robot's case-4 gains (D = 1 instead of 185) balance the robot.",
        tuple(nums),
        verdict(s.stable),
        "stable means every closed-loop pole strictly inside the unit circle",
        notes="The paper itself says the gains were scaled 'possibly because of discrepancies between the "
        "linear model and the real robot'. On the nominal model D = 1 is far below the damping needed; the "
        "robot's own joint damping or velocity units must have made up the difference. Our MuJoCo biped "
        "has no ankle damping and falls too.",
    )
