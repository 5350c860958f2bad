"""Designs per second: the batched designer vs a Python loop over control.dlqr, and the
time of one POST /api/simulate (linear, 10 s at 1 kHz) inside the server.

    python benchmarks/design.py [--n 10000] [--repeats 5]

Both designers solve the same N random coupled-case designs (parameters around Table I,
diagonal Q and R over four decades). Figures are medians over repeats; the ratio is
taken between medians measured in this same run, so a busy machine slows both.
"""

from __future__ import annotations

import argparse
import statistics
import time

import control
import numpy as np

from sim.design import design_arrays
from sim.model import integrator_plant


def random_designs(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    ml = rng.uniform(20, 50, n)
    inertia = ml * rng.uniform(1.2, 2.0, n)
    g = np.full(n, 9.81)
    ts = 10 ** rng.uniform(-3.3, -2, n)
    Q = np.array([np.diag(q) for q in 10 ** rng.uniform(-2, 2, (n, 4))])
    R = np.array([np.diag(r) for r in 10 ** rng.uniform(-2, 2, (n, 2))])
    return ml, inertia, g, ts, Q, R


def bench_batched(args) -> float:
    t = time.perf_counter()
    K, _, errors = design_arrays("coupled", *args)
    dt = time.perf_counter() - t
    assert not any(errors), "benchmark designs must all be solvable"
    return dt


def bench_loop(args) -> float:
    ml, inertia, g, ts, Q, R = args
    A, B = integrator_plant(ml, inertia, g, ts, np.eye(2))  # plant building not timed
    t = time.perf_counter()
    for i in range(len(ml)):
        control.dlqr(A[i], B[i], Q[i], R[i], method="scipy")
    return time.perf_counter() - t


def bench_simulate(repeats: int) -> list[float]:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # starlette's httpx/httpx2 notice
        from fastapi.testclient import TestClient

    from server.app import create_app

    body = {"case": "coupled", "engine": "linear", "duration": 10.0, "offsets": [0.0, -0.5]}
    times = []
    with TestClient(create_app()) as client:
        client.post("/api/simulate", json=body)  # warm-up
        for _ in range(repeats):
            r = client.post("/api/simulate", json=body)
            assert r.status_code == 200, r.text
            times.append(float(r.headers["server-timing"].split("dur=")[1]))  # ms inside the app
    return times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=10_000, help="designs per run")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--loop-repeats", type=int, default=1, help="repeats of the (slow) dlqr loop")
    a = ap.parse_args()
    args = random_designs(a.n)
    bench_batched(args)  # warm-up
    batched = statistics.median(bench_batched(args) for _ in range(a.repeats))
    loop = statistics.median(bench_loop(args) for _ in range(a.loop_repeats))
    print(f"designs: N = {a.n} random coupled designs")
    print(
        f"  batched designer : {a.n / batched:12,.0f} designs/s  ({batched * 1e3:8.1f} ms, median of {a.repeats})"
    )
    print(
        f"  control.dlqr loop: {a.n / loop:12,.0f} designs/s  ({loop * 1e3:8.1f} ms, median of {a.loop_repeats})"
    )
    print(f"  ratio            : {loop / batched:12.1f}x  (goal >= 100x)")
    sim = bench_simulate(a.repeats * 4)
    print(
        f"POST /api/simulate (linear, 10 s at 1 kHz): median {statistics.median(sim):.1f} ms in the server "
        f"(Server-Timing; goal < 50 ms), {len(sim)} requests"
    )


if __name__ == "__main__":
    main()
