"""Speed of the MuJoCo biped: raw mj_step vs the 1 kHz control-and-sensing loop.

    python benchmarks/mujoco.py [--seconds 10] [--repeats 5]

Prints, from one run: raw ``mj_step`` steps/s of the model in quiet stance, steps/s of
``BipedSim.step`` (the case-4 controller, contact sensing and recording in the loop),
their ratio, and the real-time factor; each the median of ``--repeats`` runs.
Goals (issue 3): >= 50x real time with control and sensing, >= 0.5 of raw mj_step.

Then ``BipedSim.step``'s three ways of stepping (``sim.mujoco_kernel``): the Python loop on
the bindings' ``mj_step1/2`` (the baseline), the Python loop on libmujoco through ctypes, and
the compiled standing steps; each alone and beside a thread running pure Python, as viser's
event loop runs beside the scheduler in a lab worker (switch interval 1 ms, as there): CPU
and wall time per step, medians of ``--repeats``, and the ratios to the baseline.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import threading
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


def step_cost(sim: BipedSim, steps: int, busy: bool) -> tuple[float, float]:
    """(CPU, wall) µs per step of ``sim.step`` in chunks of a scheduler tick (31 steps),
    optionally beside a thread spinning in Python."""
    stop = threading.Event()
    spinner = threading.Thread(target=lambda: [None for _ in iter(stop.is_set, True)], daemon=True)
    if busy:
        spinner.start()
        time.sleep(0.05)
    sim.reset()
    c0, w0 = time.thread_time(), time.perf_counter()
    for _ in range(steps // 31):
        sim.step(31)
    cpu, wall = time.thread_time() - c0, time.perf_counter() - w0
    stop.set()
    if busy:
        spinner.join()
    n = steps // 31 * 31
    return cpu / n * 1e6, wall / n * 1e6


def paths(params: BipedParams, K) -> dict[str, BipedSim]:
    """One standing sim per way of stepping (``BipedSim.set_stepping``), the baseline first."""
    out = {}
    for name in ("bindings", "ctypes", "compiled"):
        sim = BipedSim(params, K)
        sim.set_stepping(name)
        sim.step(31)  # compiles the standing steps
        out[name] = sim
    return out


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

    sys.setswitchinterval(0.001)  # as in a lab worker
    sims = paths(params, K)
    n = min(steps, 3100)  # beside a spinning thread a step can take ms of wall time
    cost = {
        (name, busy): [step_cost(s, n, busy) for _ in range(args.repeats)]
        for name, s in sims.items()
        for busy in (False, True)
    }
    med = {key: tuple(statistics.median(r[i] for r in runs) for i in (0, 1)) for key, runs in cost.items()}
    print("\nBipedSim.step, µs per step (median of repeats); x: against the bindings in the same column")
    print(f"{'path':>10} {'alone CPU':>10} {'beside: CPU':>12} {'wall':>9}")
    for name in sims:
        a, b = med[(name, False)][0], med[(name, True)]
        base_a, base_b = med[("bindings", False)][0], med[("bindings", True)]
        print(
            f"{name:>10} {a:7.1f} {base_a / a:3.1f}x {b[0]:8.1f} {base_b[0] / b[0]:4.1f}x"
            f" {b[1]:8.0f} {base_b[1] / b[1]:4.1f}x"
        )


if __name__ == "__main__":
    main()
