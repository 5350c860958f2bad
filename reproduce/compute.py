"""Every check of the paper, computed once: the claims in the paper's order, the runs and
studies the figures show, and ``results`` (every number of the report, JSON-ready).

Pure numerics, no files: ``reproduce.report`` writes them.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from footlab.reproduce.claim import VERDICTS, Claim, plain, table_one
from footlab.reproduce.mujoco_claims import claim_mediolateral, mujoco_runs, robot_gains_fall_time
from footlab.reproduce.robustness import Robustness, robustness
from footlab.reproduce.sec2_model import (
    Sweep,
    claim_eq4_input_row,
    claim_eq5_structure,
    claim_eq6_eq7,
    claim_eq8_conclusion,
    claim_eq8_printed_step,
    claim_eq8_single_actuator,
    claim_i1_much_less_than_i2,
    sweep,
)
from footlab.reproduce.sec3_cases import (
    claim_case1,
    claim_case2,
    claim_case3,
    claim_case4,
    claim_eq9_gains,
    claim_single_integrator,
    linear_runs,
)
from footlab.reproduce.sec4_robot import claim_eq10_nominal
from footlab.reproduce.sec5_discussion import (
    claim_eq11_minimum_phase,
    claim_eq12_13_equalities,
    claim_eq12_13_form,
    claim_three_feet,
)
from footlab.sim.metrics import Run, summarise
from footlab.sim.params import BalanceParams

# What compute() is doing, in order (the progress it reports, e.g. to GET /api/reproduce).
STAGES = (
    "the four cases on the linear model (Fig. 2)",
    "the sweep of |I2|/|I1| over the time step and the weights",
    "the claims of Sections II-V",
    "the four cases on the MuJoCo biped (Fig. 3)",
    "the robustness study on the MuJoCo biped",
)


def all_claims(
    params: BalanceParams | None = None,
    runs: dict[str, Run] | None = None,
    sw: Sweep | None = None,
    mujoco: bool = True,
) -> list[Claim]:
    """Every claim, in the paper's order. ``runs`` (the linear Fig. 2 runs) and ``sw`` (the
    sweep) are computed if not given; ``mujoco=False`` skips the MuJoCo claims' MuJoCo parts."""
    p = table_one(params)
    runs = runs if runs is not None else linear_runs(p)
    out = [
        claim_eq4_input_row(p),
        claim_eq5_structure(p),
        claim_i1_much_less_than_i2(p, sw),
        claim_eq6_eq7(p),
        claim_eq8_single_actuator(p),
        claim_eq8_printed_step(p),
        claim_eq8_conclusion(p),
        claim_case1(p, runs),
        claim_case2(p, runs),
        claim_case3(p, runs),
        claim_case4(p, runs),
        claim_single_integrator(p),
        claim_eq9_gains(p),
        claim_eq10_nominal(p, robot_gains_fall_time() if mujoco else None),
        claim_eq11_minimum_phase(p),
        claim_eq12_13_form(p),
        claim_eq12_13_equalities(p),
    ]
    if mujoco:
        out.append(claim_mediolateral())
    out.append(claim_three_feet(p))
    return out


def run_summary(r: Run) -> dict:
    """A run's final values, peaks, fall and events, JSON-ready."""
    s = summarise(r)
    return plain({k: s[k] for k in ("duration", "final", "peak", "fell", "events")})


@dataclass(frozen=True)
class Reproduction:
    """Everything the report shows."""

    claims: list[Claim]
    sweep: Sweep
    robustness: Robustness
    linear: dict[str, Run]
    mujoco: dict[str, Run]
    seconds: float  # wall time of the computation

    def results(self) -> dict:
        """results.json: every number in the report."""
        counts = {v: sum(c.verdict == v for c in self.claims) for v in VERDICTS}
        return plain(
            {
                "paper": "Coordinating Feet in Bipedal Balance (2006)",
                "params": BalanceParams().to_dict(),
                "verdict_counts": counts,
                "claims": [c.to_dict() for c in self.claims],
                "sweep": self.sweep.to_dict(),
                "robustness": self.robustness.to_dict(),
                "runs": {
                    "linear": {c: run_summary(r) for c, r in self.linear.items()},
                    "mujoco": {c: run_summary(r) for c, r in self.mujoco.items()},
                },
                "compute_seconds": self.seconds,
            }
        )


def compute(progress: Callable[[int, str], None] | None = None) -> Reproduction:
    """Run every check on the paper's defaults; ``progress(i, stage)`` is told each of
    ``STAGES`` as it starts."""
    tell = progress or (lambda i, stage: None)
    t0 = time.perf_counter()
    p = BalanceParams()
    tell(0, STAGES[0])
    linear = linear_runs(p)
    tell(1, STAGES[1])
    sw = sweep(p)
    tell(2, STAGES[2])
    claims = all_claims(p, runs=linear, sw=sw)
    tell(3, STAGES[3])
    mujoco = mujoco_runs()
    tell(4, STAGES[4])
    rob = robustness()
    return Reproduction(claims, sw, rob, linear, mujoco, time.perf_counter() - t0)
