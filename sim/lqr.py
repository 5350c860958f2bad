"""Discrete-time LQR, batched: many designs solved together with array operations.

The Riccati equation P = A'PA - A'PB (R + B'PB)^-1 B'PA + Q is solved by the structured
doubling algorithm (SDA; Chu, Fan & Lin 2005), which needs only matrix products and one
small linear solve per iteration, so a stack of N problems is one set of numpy calls, not
N calls of ``control.dlqr``. It converges quadratically: ~16 iterations for the slowest
integrator poles at ts = 1 ms (|z| ≈ 0.999). Its answers are checked (Riccati residual,
closed-loop stability); a problem it cannot solve is diagnosed with the PBH test and
reported with a message, never returned as garbage.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.checks import DesignError

_MAX_ITER = 64  # 2^64 Riccati steps: far beyond any stable pole we can represent
_RESIDUAL_TOL = 1e-9  # relative Riccati residual accepted


@dataclass(frozen=True)
class BatchSolution:
    """Gains K [N, m, n] and Riccati solutions P [N, n, n]; ``errors[i]`` is None or why."""

    K: np.ndarray
    P: np.ndarray
    errors: list[str | None]


def _t(x: np.ndarray) -> np.ndarray:
    return np.swapaxes(x, -1, -2)


def dlqr_batch(A, B, Q, R, state_names: list[str] | None = None) -> BatchSolution:
    """Solve N discrete LQR problems at once. Inputs are stacks [N, ...] of checked matrices.

    Items that fail get NaN gains and a message in ``errors``; the rest are unaffected.
    """
    A, B, Q, R = (np.asarray(x, dtype=float) for x in (A, B, Q, R))
    N, n, m = B.shape
    G = B @ np.linalg.solve(R, _t(B))
    H = Q.copy()
    Ak = A.copy()
    eye = np.eye(n)
    done = np.zeros(N, bool)
    for _ in range(_MAX_ITER):
        with np.errstate(all="ignore"):
            X = np.linalg.solve(eye + G @ H, np.concatenate([Ak, G], axis=-1))
            V1, V2 = X[..., :n], X[..., n:]
            H_new = H + _t(Ak) @ H @ V1
            G = G + Ak @ V2 @ _t(Ak)
            Ak = Ak @ V1
            step = np.max(np.abs(H_new - H), axis=(-2, -1))
            scale = np.max(np.abs(H_new), axis=(-2, -1))
        H = H_new
        ak = np.max(np.abs(Ak), axis=(-2, -1))
        done = (step <= 1e-14 * scale) & (ak <= 1e-12)
        if (done | ~np.isfinite(H).all(axis=(-2, -1))).all():
            break
    P = (H + _t(H)) / 2
    with np.errstate(all="ignore"):
        BtP = _t(B) @ P
        K = np.linalg.solve(R + BtP @ B, BtP @ A)
        res = _t(A) @ P @ A - P + Q - _t(A) @ P @ B @ K
        rel = np.max(np.abs(res), axis=(-2, -1)) / np.maximum(1.0, np.max(np.abs(P), axis=(-2, -1)))
    ok = done & np.isfinite(K).all(axis=(-2, -1)) & (rel <= _RESIDUAL_TOL)
    errors: list[str | None] = [None] * N
    for i in np.flatnonzero(~ok):
        errors[i] = diagnose(A[i], B[i], Q[i], state_names) or (
            f"the Riccati solver did not converge (relative residual {rel[i]:.2g}); "
            "the weights may be too ill-conditioned"
        )
        K[i] = np.nan
        P[i] = np.nan
    return BatchSolution(K=K, P=P, errors=errors)


def dlqr(A, B, Q, R, state_names: list[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One discrete LQR design: (K, P) with u = -K x; raises ``DesignError`` if unsolvable."""
    sol = dlqr_batch(*(np.asarray(x, float)[None] for x in (A, B, Q, R)), state_names)
    if sol.errors[0]:
        raise DesignError(sol.errors[0])
    return sol.K[0], sol.P[0]


def diagnose(A, B, Q, state_names: list[str] | None = None) -> str | None:
    """Why LQR has no stabilising solution, by the PBH test on each mode with |z| >= 1.

    Returns None if the problem is stabilisable and detectable (then failure was numerical).
    """
    n = A.shape[0]
    names = state_names or [f"x{i}" for i in range(n)]
    scale = max(1.0, float(np.max(np.abs(A))))
    for lam, v in zip(*np.linalg.eig(A)):
        if abs(lam) < 1 - 1e-12:
            continue
        z = _fmt(lam)
        pencil = np.hstack([A - lam * np.eye(n), B])
        if np.linalg.matrix_rank(pencil, tol=1e-9 * scale) < n:
            w = np.linalg.svd(pencil.conj().T)[2][-1]  # left null vector of [A - λI, B]
            return (
                f"the system is not stabilisable: the mode at z = {z} "
                f"({_combo(w, names)}) cannot be moved by any input"
            )
        if np.linalg.norm(Q @ v) <= 1e-12 * max(1.0, float(np.max(np.abs(Q)))) * np.linalg.norm(v):
            return (
                f"(A, Q) is not detectable: Q puts no weight on the mode at z = {z} "
                f"({_combo(v, names)}), so nothing makes LQR stabilise it; give it weight in Q"
            )
    return None


def _fmt(lam: complex) -> str:
    return f"{lam.real:.6g}" if abs(lam.imag) < 1e-12 else f"{lam:.6g}"


def _combo(v: np.ndarray, names: list[str]) -> str:
    v = np.real_if_close(v / v[np.argmax(np.abs(v))])
    terms = [f"{c:+.3g}·{nm}" for c, nm in zip(np.atleast_1d(v), names) if abs(c) > 1e-9]
    return " ".join(terms).lstrip("+")
