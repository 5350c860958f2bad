"""Designs per second: the batched designer vs a Python loop over control.dlqr, and the
time of one POST /api/simulate (linear, 10 s at 1 kHz) inside the server.

    python benchmarks/design.py [--n 10000] [--repeats 5]

Both designers solve the same N random coupled-case designs (parameters around Table I,
diagonal Q and R over four decades). The runs are interleaved: each repeat times the
batched designer on all N designs, then the loop on the next N/repeats of them, so a
busy spell on a shared machine slows both; figures are medians over repeats, and the
ratio is the median of the per-repeat ratios. The batched designer is timed on one
thread and with its default (one thread per core); the control.dlqr loop runs on one.
"""

from __future__ import annotations

import os

# One BLAS thread: the loop's LAPACK calls are on 12 x 12 matrices, where OpenBLAS's
# threads only spin; on a busy machine they made control.dlqr several times slower, which
# would flatter the ratio (README, "Benchmarks"). Set before numpy is imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import control  # noqa: E402
import numpy as np  # noqa: E402

from footlab.sim.design import design_arrays, prepare  # noqa: E402
from footlab.sim.lqr import cores  # noqa: E402
from footlab.sim.model import integrator_plant  # noqa: E402


def random_designs(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    ml = rng.uniform(20, 50, n)
    inertia = ml * rng.uniform(1.2, 2.0, n)
    g = np.full(n, 9.81)
    ts = 10 ** rng.uniform(-3.3, -2, n)
    Q = np.array([np.diag(q) for q in 10 ** rng.uniform(-2, 2, (n, 4))])
    R = np.array([np.diag(r) for r in 10 ** rng.uniform(-2, 2, (n, 2))])
    return ml, inertia, g, ts, Q, R


def bench_batched(args, threads: int | None = None) -> float:
    t = time.perf_counter()
    K, _, errors = design_arrays("coupled", *args, threads=threads)
    dt = time.perf_counter() - t
    assert not any(errors), "benchmark designs must all be solvable"
    return dt


def bench_loop(args, items) -> float:
    """Seconds per design of a Python loop over control.dlqr on ``items``."""
    ml, inertia, g, ts, Q, R = args
    A, B = integrator_plant(ml, inertia, g, ts, np.eye(2))  # plant building not timed
    t = time.perf_counter()
    for i in items:
        control.dlqr(A[i], B[i], Q[i], R[i], method="scipy")
    return (time.perf_counter() - t) / len(items)


def bench_simulate(repeats: int) -> list[float]:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # starlette's httpx/httpx2 notice
        from fastapi.testclient import TestClient

    from footlab.server.app import create_app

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
    ap.add_argument(
        "--loop-repeats", type=int, default=1, help="passes of the (slow) dlqr loop over the N designs"
    )
    a = ap.parse_args()
    args = random_designs(a.n)
    t = time.perf_counter()
    prepare()
    print(
        f"kernels ready in {time.perf_counter() - t:.1f} s (a compile on the first run after an install, else numba's cache)"
    )
    bench_batched(args)  # warm-up
    threads = sorted({1, cores()})
    batched = {t: [] for t in threads}  # seconds per design
    loop = []
    slices = np.array_split(np.tile(np.arange(a.n), a.loop_repeats), a.repeats)
    for items in slices:
        for t in threads:
            batched[t].append(bench_batched(args, t) / a.n)
        loop.append(bench_loop(args, items))
    print(f"designs: N = {a.n} random coupled designs, {cores()} cores, {a.repeats} interleaved repeats")
    for t, dt in batched.items():
        label = f"batched, {t} thread{'s' if t > 1 else ''}"
        print(
            f"  {label:19s}: {1 / statistics.median(dt):10,.0f} designs/s  ({statistics.median(dt) * a.n * 1e3:7.1f} ms per N)"
        )
    print(
        f"  control.dlqr loop  : {1 / statistics.median(loop):10,.0f} designs/s  ({sum(map(len, slices))} designs)"
    )
    for t, dt in batched.items():
        ratio = statistics.median(lp / b for lp, b in zip(loop, dt))
        print(f"  ratio, {t} thread{'s' if t > 1 else ' '}    : {ratio:10.1f}x  (goal >= 100x)")
    sim = bench_simulate(a.repeats * 4)
    print(
        f"POST /api/simulate (linear, 10 s at 1 kHz): median {statistics.median(sim):.1f} ms in the server "
        f"(Server-Timing; goal < 50 ms), {len(sim)} requests"
    )


if __name__ == "__main__":
    main()
