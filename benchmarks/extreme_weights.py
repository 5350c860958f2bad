"""Accuracy on extreme weights: the README's "Extreme weights" figures, measured.

    python benchmarks/extreme_weights.py

The 300 designs of tests/test_sim_lqr.py's test_ill_conditioned_weights_give_a_checked_answer_or_a_reason
(Table I, diagonal Q and R with entries drawn from 1e-12 to 1e12, seed 11). Prints how many
the batched designer solves and refuses (with each refusal's reason), the worst Riccati
residual of the solved ones, how many of their gains are more than 1e-8 of |K| off the
40-digit reference of tests/mp_reference.py (and the worst), and, on the same designs,
how often control.dlqr raises or returns a gain whose closed loop is not stable. The
reference takes about a quarter of a second per design, so the run takes minutes; the
unit test checks the counts and residuals only.
"""

from __future__ import annotations

import os
import sys
import warnings
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the other benchmarks; before numpy

import control  # noqa: E402
import numba  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from mp_reference import dlqr_mp  # noqa: E402

from footlab.sim.lqr import dlqr_batch  # noqa: E402
from footlab.sim.model import integrator_plant  # noqa: E402

N = 300


def main() -> None:
    rng = np.random.default_rng(11)  # the test's draw, in the test's order
    Q = np.array([np.diag(q) for q in 10.0 ** rng.uniform(-12, 12, (N, 4))])
    R = np.array([np.diag(r) for r in 10.0 ** rng.uniform(-12, 12, (N, 2))])
    A, B = integrator_plant(34.29, 52.39, 9.81, 0.001, np.eye(2))
    A, B = np.broadcast_to(A, (N, 4, 4)), np.broadcast_to(B, (N, 4, 2))
    sol = dlqr_batch(A, B, Q, R)
    refused = [i for i in range(N) if sol.errors[i]]
    print(f"numpy {np.__version__}, numba {numba.__version__}")
    print(f"solved {N - len(refused)} of {N}, refused {len(refused)}:")
    for i in refused:
        print(f"  design {i}: {sol.errors[i]}")
    residual, off = [], []
    for i in (i for i in range(N) if not sol.errors[i]):
        a, b, q, r, K, P = A[i], B[i], Q[i], R[i], sol.K[i], sol.P[i]
        gain = np.linalg.solve(r + b.T @ P @ b, b.T @ P @ a)
        res = a.T @ P @ a - P + q - a.T @ P @ b @ gain
        residual.append(np.abs(res).max() / max(1.0, np.abs(P).max()))
        Km = dlqr_mp(a, b, q, r, K, iters=12)
        off.append(np.abs(K - Km).max() / np.abs(Km).max())
    off_a = np.array(off)
    print(f"worst Riccati residual of the solved: {max(residual):.2g} of |P|")
    print(
        f"gains more than 1e-8 of |K| off the 40-digit reference: {(off_a > 1e-8).sum()} "
        f"of {len(off)} (worst {off_a.max():.2g})"
    )
    raises = unstable = 0
    worst = 0.0  # largest |pole| of those not stable
    for i in range(N):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                Kd, _, _ = control.dlqr(A[i], B[i], Q[i], R[i], method="scipy")
            except Exception:  # any failure of the peer counts as one
                raises += 1
                continue
        rho = float(np.abs(np.linalg.eigvals(A[i] - B[i] @ Kd)).max())
        if rho >= 1:
            unstable, worst = unstable + 1, max(worst, rho)
    print(
        f"control.dlqr on the same {N}: raises on {raises}, a closed loop not stable on {unstable} "
        f"(largest |pole| up to {worst:.3g})"
    )


if __name__ == "__main__":
    main()
