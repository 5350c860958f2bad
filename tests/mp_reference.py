"""An independent 40-digit LQR reference: Newton-Kleinman (Hewer) iteration in mpmath.

The float64 problem (A, B, Q, R) is converted exactly (every double is a rational), so the
reference solves the same problem as the code under test, far beyond double precision. It
shares no code with sim/lqr.py (doubling there, Newton with a Kronecker-form Stein solve
here).
"""

from __future__ import annotations

import mpmath as mp
import numpy as np


def dlqr_mp(A, B, Q, R, K0, digits: int = 40, iters: int = 8) -> np.ndarray:
    """Gain K of u = -K x, refined from a stabilising K0 (e.g. control.dlqr's)."""
    with mp.workdps(digits):
        A, B, Q, R, K = (mp.matrix(np.asarray(x, float).tolist()) for x in (A, B, Q, R, K0))
        n = A.rows
        for _ in range(iters):
            Ac = A - B * K
            W = Q + K.T * R * K
            # Stein equation P = Ac' P Ac + W  as  (I - Ac' ⊗ Ac') vec(P) = vec(W)
            M = mp.eye(n * n)
            for i in range(n):
                for j in range(n):
                    for k in range(n):
                        for l in range(n):  # noqa: E741
                            M[i * n + j, k * n + l] -= Ac[k, i] * Ac[l, j]
            w = mp.matrix([W[i, j] for i in range(n) for j in range(n)])
            p = mp.lu_solve(M, w)
            P = mp.matrix(n, n)
            for i in range(n):
                for j in range(n):
                    P[i, j] = p[i * n + j]
            K = mp.inverse(R + B.T * P * B) * (B.T * P * A)
        return np.array(K.tolist(), dtype=float)
