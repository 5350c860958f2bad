"""The paper's claims checked on the MuJoCo biped: Fig. 3's runs, Eq. 10's gains, Fig. 5.

``mujoco_runs`` are the four cases of Fig. 3 on the biped; ``robot_gains_fall_time`` when
Eq. 10's gains fall on it (a number of claim ``sec4_robot.eq10_nominal``); the claim
``mediolateral`` (Sec. V, Fig. 5): sideways the stance is passively stable and the ankle
torques do not couple.
"""

from __future__ import annotations

import math

import numpy as np

from footlab.reproduce.claim import FOUR_CASES, RUN_SECONDS, Claim, number, verdict
from footlab.sim.biped import BipedParams
from footlab.sim.design import K_ROBOT, design
from footlab.sim.metrics import Run
from footlab.sim.mujoco_sim import BipedSim, run


def mujoco_runs(duration: float = RUN_SECONDS) -> dict[str, Run]:
    """Fig. 3: the four cases on the MuJoCo biped (paper offsets, no auto reset)."""
    bp = BipedParams()
    return {c: run(design(c, bp.balance).K, bp, duration=duration, auto_reset=False) for c in FOUR_CASES}


def fall_time(r: Run) -> float:
    """When a run first fell, s (inf if it did not)."""
    f = [e["t"] for e in r.events if e["kind"] == "fall"]
    return f[0] if f else math.inf


def robot_gains_fall_time(duration: float = RUN_SECONDS) -> float:
    """When Eq. 10's gains fall on the MuJoCo biped (inf if they do not within ``duration``)."""
    return fall_time(run(K_ROBOT, BipedParams(), duration=duration, auto_reset=False))


def claim_mediolateral() -> Claim:
    """Sec. V: sideways the stance is passively stable; tested on the MuJoCo biped."""
    bp = BipedParams()
    K = design("coupled", bp.balance).K
    sim = BipedSim(bp, K, offsets=(0.0, 0.0), auto_reset=False)
    sim.step(500)
    s0 = sim.sensors()
    M = 10.0  # N m about the world x axis (a roll moment on the body)
    b = sim.body_id
    sim.data.xfrc_applied[b, 3] = M
    sim.step(1000)
    s1 = sim.sensors()
    R = sim.data.xmat[b].reshape(3, 3)
    roll = math.atan2(R[2, 1], R[2, 2])
    dF = (s1.feet["right"].load - s0.feet["right"].load) - (s1.feet["left"].load - s0.feet["left"].load)
    frac = dF * bp.stance_width / 2 / M
    stiff = M / abs(roll)
    mgl = bp.balance.ml * bp.balance.g
    tau_change = max(abs(a - c) for a, c in zip(s1.tau, s0.tau, strict=True))
    sim.data.xfrc_applied[b, 3] = 0.0
    # A sideways shove with no frontal-plane actuation at all.
    sim2 = BipedSim(bp, K, offsets=(0.0, 0.0), auto_reset=False)
    sim2.step(100)
    sim2.push(0.0, 0.1, lateral=60.0)
    sim2.step(3000)
    R2 = sim2.data.xmat[sim2.body_id].reshape(3, 3)
    lifted = any(e["kind"] == "airborne" for e in sim2.events)
    fell2 = any(e["kind"] == "fall" for e in sim2.events)
    roll2 = abs(math.atan2(R2[2, 1], R2[2, 2]))
    # About the ankle axis, by contrast, no torque means a fall.
    r0 = run(np.zeros((2, 4)), bp, offsets=(0.0, 0.0), x0=[0.001, 0.0], duration=4.0, auto_reset=False)
    t_fall = fall_time(r0)
    ok = (
        stiff > 10 * mgl
        and lifted
        and not fell2
        and roll2 < 1e-3
        and math.isfinite(t_fall)
        and tau_change < 1e-6
    )
    return Claim(
        "mediolateral",
        "Sec. V, Fig. 5",
        "Sideways (about the axis perpendicular to the ankle-to-ankle vector) the stance is passively stable and the ankle torques do not couple.",
        (
            number("roll under a 10 N m roll moment", roll * 1e3, "mrad", "no frontal-plane actuator at all"),
            number(
                "roll stiffness of the stance", stiff, "N m/rad", f"vs the toppling m g l = {mgl:.0f} N m/rad"
            ),
            number("share of the roll moment carried by vertical load transfer between the feet", frac, ""),
            number("change of the sagittal ankle torques", tau_change, "N m"),
            number("60 N x 0.1 s sideways push: a foot lifts", lifted, ""),
            number("... and it falls", fell2, ""),
            number("... final |roll|", roll2, "rad"),
            number("no ankle torque, 1 mrad forward lean: falls at", t_fall, "s"),
        ),
        verdict(ok),
        "roll stiffness > 10 m g l; a shove that lifts a foot is recovered to < 1 mrad without falling; "
        "the same body with no ankle torque falls about the ankle axis",
        reading="tested on the MuJoCo biped, whose ankles act only about the shared sagittal axis: a roll "
        "moment on the body stands in for a mediolateral ankle torque",
        notes="A roll moment is carried by the floor, not by the ankles: mostly as a vertical load shift "
        "from one foot to the other (the paper's 'only vertical force on the other foot'); the rest as a "
        "sideways CoP shift within each 8 cm wide foot, which the paper's point feet do not have.",
    )
