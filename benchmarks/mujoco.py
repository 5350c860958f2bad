"""Speed of the MuJoCo biped: raw mj_step vs the 1 kHz control-and-sensing loop.

    python benchmarks/mujoco.py [--seconds 10] [--repeats 5]

Prints, from one run: raw ``mj_step`` steps/s of the model in quiet stance, steps/s of
``BipedSim.step`` (the case-4 controller, contact sensing and recording in the loop),
their ratio, and the real-time factor; each the median of ``--repeats`` runs.
Goals (issue 3): >= 50x real time with control and sensing, >= 0.5 of raw mj_step.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

# Run as a script, this file's folder is sys.path[0] and its name would shadow the mujoco
# package: drop that folder before importing it.
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _here]

import mujoco  # noqa: E402

from footlab.sim.biped import BipedParams  # noqa: E402
from footlab.sim.design import design  # noqa: E402
from footlab.sim.mujoco_sim import BipedSim, run  # noqa: E402


def raw_steps_per_s(sim: BipedSim, steps: int) -> float:
    """Plain Python loop over mj_step from quiet stance, ctrl fixed at the setpoint."""
    m, d = sim.model, sim.data
    sim.reset()
    d.ctrl[:] = sim._home_ctrl
    step = mujoco.mj_step
    t0 = time.perf_counter()
    for _ in range(steps):
        step(m, d)
    return steps / (time.perf_counter() - t0)


def loop_steps_per_s(sim: BipedSim, steps: int) -> float:
    sim.reset()
    t0 = time.perf_counter()
    sim.step(steps)
    return steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per repeat")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    params = BipedParams()
    K = design("coupled", params.balance).K
    sim = BipedSim(params, K)
    steps = int(round(args.seconds / sim.ts))
    # Raw bursts stay short: with no controller the upright body starts to topple, and a
    # fallen model (other contacts) is not the model we time. Raw and loop repeats are
    # interleaved so that both see the same load on a shared machine.
    burst = min(steps, 2000)
    raws, loops = [], []
    for _ in range(args.repeats):
        raws.append(statistics.median(raw_steps_per_s(sim, burst) for _ in range(max(1, steps // burst))))
        loops.append(loop_steps_per_s(sim, steps))
    raw, loop = statistics.median(raws), statistics.median(loops)
    t0 = time.perf_counter()
    r = run(K, params, duration=args.seconds)
    run_rate = len(r.t) / (time.perf_counter() - t0)
    print(
        f"model: nq={sim.model.nq} nv={sim.model.nv} ncon={sim.data.ncon} ts={sim.ts * 1e3:g} ms, mujoco {mujoco.__version__}"
    )
    print(f"raw mj_step:                  {raw:10.0f} steps/s")
    print(f"control + sensing (step):     {loop:10.0f} steps/s")
    print(f"ratio (goal >= 0.5):          {loop / raw:10.2f}")
    print(f"real-time factor (goal >= 50): {loop * sim.ts:9.1f}x")
    print(f"run() incl. set-up + metrics:  {run_rate:10.0f} steps/s ({run_rate * sim.ts:.1f}x real time)")


if __name__ == "__main__":
    main()
