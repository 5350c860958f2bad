"""Cost of pushes: linear runs of 200 s and MuJoCo runs of 60 s with up to 25,000 of them.

    python benchmarks/pushes.py [--repeats 5]

Pushes are issue 14's: a 1 N push every 2 ms for 1 ms. Prints, from one run, the median
time per simulation with 0, 2,000, 6,000 and 25,000 pushes and the ratio to the run with
none (the cost should grow no faster than linearly with the pushes; it grew with their
square, issue 14), and, as a baseline for the linear engine, a plain step-by-step numpy
loop of the same run.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

# Run as a script, this file's folder is sys.path[0], and benchmarks/mujoco.py would shadow
# the mujoco package: drop that folder before importing anything.
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _here]

import numpy as np  # noqa: E402

from footlab.sim.design import design  # noqa: E402
from footlab.sim.disturbances import Push, push_forces  # noqa: E402
from footlab.sim.linear_sim import simulate  # noqa: E402
from footlab.sim.model import plant  # noqa: E402
from footlab.sim.mujoco_sim import run  # noqa: E402
from footlab.sim.params import BalanceParams  # noqa: E402


def interleaved(fs: dict, repeats: int) -> dict:
    """Median seconds of each of ``fs``, run in turn ``repeats`` times (so that all see the
    same load on a shared machine)."""
    times: dict = {k: [] for k in fs}
    for _ in range(repeats):
        for k, f in fs.items():
            t0 = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t0)
    return {k: statistics.median(v) for k, v in times.items()}


def pushes(n: int) -> list[Push]:
    return [Push(i * 0.002, 0.001, 1.0) for i in range(n)]


def plain_loop(K: np.ndarray, p: BalanceParams, duration: float, ps: list[Push]) -> np.ndarray:
    A, B = plant(p)
    steps = int(round(duration / p.ts))
    force = push_forces(ps, p.ts, steps)
    M, c = A - B @ K, B @ np.array([0.0, -0.5])
    row = np.array([0.0, p.ts * p.length / p.inertia, 0.0, 0.0])
    x = np.zeros(4)
    for k in range(steps):
        x = M @ x + c + row * force[k]
    return x


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    p = BalanceParams()
    K = design("coupled", p).K
    counts = (0, 2000, 6000, 25_000)
    lists = {n: pushes(n) for n in counts}
    simulate(K, p, duration=200.0)  # warm-up
    lin = interleaved(
        {n: (lambda ps=lists[n]: simulate(K, p, duration=200.0, pushes=ps)) for n in counts}, args.repeats
    )
    print(f"linear engine, 200 s (200,000 steps), medians of {args.repeats} interleaved runs:")
    for n in counts:
        print(f"  {n:6d} pushes: {lin[n] * 1e3:8.1f} ms   x{lin[n] / lin[0]:5.2f} of no pushes")
    t0 = time.perf_counter()
    plain_loop(K, p, 200.0, lists[25_000])
    loop = time.perf_counter() - t0
    print(
        f"  baseline, a plain step loop of the 25,000-push run: {loop * 1e3:.0f} ms ({loop / lin[25_000]:.0f}x)"
    )
    reps = max(1, args.repeats // 2)
    mj = interleaved(
        {n: (lambda ps=lists[n]: run(K, p, duration=60.0, pushes=ps)) for n in (0, 25_000)}, reps
    )
    print(f"MuJoCo engine, 60 s (60,000 steps), medians of {reps}:")
    for n in (0, 25_000):
        print(f"  {n:6d} pushes: {mj[n]:8.2f} s    x{mj[n] / mj[0]:5.2f} of no pushes")


if __name__ == "__main__":
    main()
