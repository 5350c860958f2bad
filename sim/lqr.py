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

import warnings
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


def inv_small(W: np.ndarray) -> np.ndarray:
    """Inverse of a stack [N, n, n]. For n <= 4 by cofactors, vectorised over N: LAPACK's
    per-matrix call overhead is ~6x the arithmetic at this size. Not backward stable like
    pivoted LU, so ``dlqr_batch`` re-solves any item that fails its checks with LAPACK."""
    n = W.shape[-1]
    if n > 4:
        return inv_lapack(W)
    a = np.ascontiguousarray(np.moveaxis(W, 0, -1))  # [n, n, N]: each entry a contiguous vector
    out = np.empty_like(a)
    if n == 1:
        out[0, 0] = 1.0 / a[0, 0]
    elif n == 2:
        det = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
        out[0, 0], out[0, 1], out[1, 0], out[1, 1] = (
            a[1, 1] / det,
            -a[0, 1] / det,
            -a[1, 0] / det,
            a[0, 0] / det,
        )
    elif n == 3:
        for i in range(3):
            for j in range(3):  # out[j, i] = cofactor(i, j) / det
                r, c = [k for k in range(3) if k != i], [k for k in range(3) if k != j]
                out[j, i] = (-1) ** (i + j) * (a[r[0], c[0]] * a[r[1], c[1]] - a[r[0], c[1]] * a[r[1], c[0]])
        out /= a[0, 0] * out[0, 0] + a[0, 1] * out[1, 0] + a[0, 2] * out[2, 0]
    else:  # Laplace expansion in 2x2 minors of the top and bottom row pairs
        (a00, a01, a02, a03), (a10, a11, a12, a13), (a20, a21, a22, a23), (a30, a31, a32, a33) = a
        s0, s1, s2 = a00 * a11 - a10 * a01, a00 * a12 - a10 * a02, a00 * a13 - a10 * a03
        s3, s4, s5 = a01 * a12 - a11 * a02, a01 * a13 - a11 * a03, a02 * a13 - a12 * a03
        c5, c4, c3 = a22 * a33 - a32 * a23, a21 * a33 - a31 * a23, a21 * a32 - a31 * a22
        c2, c1, c0 = a20 * a33 - a30 * a23, a20 * a32 - a30 * a22, a20 * a31 - a30 * a21
        r = 1.0 / (s0 * c5 - s1 * c4 + s2 * c3 + s3 * c2 - s4 * c1 + s5 * c0)
        out[0] = (
            a11 * c5 - a12 * c4 + a13 * c3,
            -a01 * c5 + a02 * c4 - a03 * c3,
            a31 * s5 - a32 * s4 + a33 * s3,
            -a21 * s5 + a22 * s4 - a23 * s3,
        )
        out[1] = (
            -a10 * c5 + a12 * c2 - a13 * c1,
            a00 * c5 - a02 * c2 + a03 * c1,
            -a30 * s5 + a32 * s2 - a33 * s1,
            a20 * s5 - a22 * s2 + a23 * s1,
        )
        out[2] = (
            a10 * c4 - a11 * c2 + a13 * c0,
            -a00 * c4 + a01 * c2 - a03 * c0,
            a30 * s4 - a31 * s2 + a33 * s0,
            -a20 * s4 + a21 * s2 - a23 * s0,
        )
        out[3] = (
            -a10 * c3 + a11 * c1 - a12 * c0,
            a00 * c3 - a01 * c1 + a02 * c0,
            -a30 * s3 + a31 * s1 - a32 * s0,
            a20 * s3 - a21 * s1 + a22 * s0,
        )
        out *= r
    return np.moveaxis(out, -1, 0)


def inv_lapack(W: np.ndarray) -> np.ndarray:
    """Pivoted-LU inverse of a stack; a singular item becomes NaN instead of failing the stack."""
    try:
        return np.linalg.inv(W)
    except np.linalg.LinAlgError:
        out = np.full_like(W, np.nan)
        for i, w in enumerate(W):
            try:
                out[i] = np.linalg.inv(w)
            except np.linalg.LinAlgError:
                pass
        return out


def _sda(A, B, Q, R, inv) -> tuple[np.ndarray, np.ndarray]:
    """Stabilising Riccati solutions [N, n, n] and a converged mask [N]."""
    N, n, _ = A.shape
    G = B @ inv(R) @ _t(B)
    H = Q.copy()
    Ak = A.copy()
    eye = np.eye(n)
    P = np.full_like(H, np.nan)
    done = np.zeros(N, bool)
    live = np.arange(N)  # items still iterating; converged ones are compacted away
    with np.errstate(all="ignore"):
        for _ in range(_MAX_ITER):
            W = G @ H
            W += eye
            Winv = inv(W)
            if inv is inv_small:  # one Newton-Schulz step restores what cofactors lose
                E = W @ Winv
                np.subtract(eye, E, out=E)
                Winv += Winv @ E
            V1 = Winv @ Ak
            H += _t(Ak) @ (H @ V1)
            G += (Ak @ (Winv @ G)) @ _t(Ak)
            Ak = Ak @ V1
            # Ak = (A - BK)^(2^k) -> 0 iff the limit is stabilising; once |Ak| < 1e-8 the
            # next update of H is ~|Ak|^2 |H|, below rounding.
            flat = Ak.reshape(len(live), -1)
            ak = np.einsum("ij,ij->i", flat, flat)
            fin = ak <= 1e-16
            stop = fin | ~np.isfinite(ak)
            if stop.any():
                P[live[fin]] = H[fin]
                done[live[fin]] = True
                keep = ~stop
                live, H, G, Ak = live[keep], H[keep], G[keep], Ak[keep]
                if not live.size:
                    break
    return (P + _t(P)) / 2, done


def _gain(A, B, Q, R, P) -> tuple[np.ndarray, np.ndarray]:
    """K = (R + B'PB)^-1 B'PA and the relative Riccati residual per item."""
    with np.errstate(all="ignore"):
        BtP = _t(B) @ P
        K = inv_lapack(R + BtP @ B) @ (BtP @ A)
        res = _t(A) @ P @ A - P + Q - _t(BtP @ A) @ K
        rel = np.max(np.abs(res), axis=(-2, -1)) / np.maximum(1.0, np.max(np.abs(P), axis=(-2, -1)))
    return K, rel


def dlqr_batch(A, B, Q, R, state_names: list[str] | None = None) -> BatchSolution:
    """Solve N discrete LQR problems at once. Inputs are stacks [N, ...] of checked matrices.

    Items that fail get NaN gains and a message in ``errors``; the rest are unaffected.
    """
    A, B, Q, R = (np.asarray(x, dtype=float) for x in (A, B, Q, R))
    N = A.shape[0]
    # Cofactors pay off only for large stacks: per call they cost ~25 numpy operations.
    P, done = _sda(A, B, Q, R, inv_small if N >= 64 else inv_lapack)
    K, rel = _gain(A, B, Q, R, P)
    ok = done & np.isfinite(K).all(axis=(-2, -1)) & (rel <= _RESIDUAL_TOL)
    redo = np.flatnonzero(~ok)
    if redo.size and N >= 64:  # second chance with pivoted LU before declaring failure
        P2, done2 = _sda(A[redo], B[redo], Q[redo], R[redo], inv_lapack)
        K2, rel2 = _gain(A[redo], B[redo], Q[redo], R[redo], P2)
        P[redo], K[redo], rel[redo] = P2, K2, rel2
        ok[redo] = done2 & np.isfinite(K2).all(axis=(-2, -1)) & (rel2 <= _RESIDUAL_TOL)
    for i in np.flatnonzero(~ok):  # last chance, one by one: scipy's QZ solver, then Newton
        rescued = _rescue(A[i], B[i], Q[i], R[i], P[i])
        if rescued is not None:
            P[i], K[i], rel[i] = rescued
            ok[i] = True
    errors: list[str | None] = [None] * N
    for i in np.flatnonzero(~ok):
        with np.errstate(all="ignore"):
            errors[i] = diagnose(A[i], B[i], Q[i], state_names) or (
                f"the Riccati solver did not converge (relative residual {rel[i]:.2g}); "
                "the weights may be too ill-conditioned"
            )
        K[i] = np.nan
        P[i] = np.nan
    return BatchSolution(K=K, P=P, errors=errors)


def _rescue(A, B, Q, R, P0, newton_steps: int = 4):
    """(P, K, rel) for one problem the doubling could not solve to tolerance, or None.

    Candidates: the doubling's own P and scipy's ``solve_discrete_are`` (QZ, balanced);
    each stabilising one is polished by Newton-Kleinman (Hewer) steps, whose Stein
    equations scipy solves, and accepted only if it passes the same checks."""
    from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov

    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ill-conditioning warnings: the checks below decide
        candidates = [P0]
        try:
            candidates.append(solve_discrete_are(A, B, Q, R))
        except (ValueError, np.linalg.LinAlgError):
            pass
        for P in candidates:
            if not np.all(np.isfinite(P)):
                continue
            for _ in range(newton_steps + 1):
                K, rel = _gain(A[None], B[None], Q[None], R[None], P[None])
                K, rel = K[0], float(rel[0])
                if not np.all(np.isfinite(K)) or np.max(np.abs(np.linalg.eigvals(A - B @ K))) >= 1:
                    break
                if rel <= _RESIDUAL_TOL:
                    return (P + P.T) / 2, K, rel
                try:
                    Ac = A - B @ K
                    P = solve_discrete_lyapunov(Ac.T, Q + K.T @ R @ K)
                except (ValueError, np.linalg.LinAlgError):
                    break
    return None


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
        weight = np.linalg.norm(Q @ v) / np.linalg.norm(v)
        qmax = float(np.max(np.abs(Q)))
        if weight <= 1e-300:
            return (
                f"(A, Q) is not detectable: Q puts no weight on the mode at z = {z} "
                f"({_combo(v, names)}), so nothing makes LQR stabilise it; give it weight in Q"
            )
        if weight <= 1e-12 * qmax:
            return (
                f"(A, Q) is numerically undetectable: Q's weight on the mode at z = {z} "
                f"({_combo(v, names)}) is {weight / qmax:.1g} of its largest weight, below what "
                "double precision can resolve; bring the weights within ~1e12 of each other"
            )
    return None


def _fmt(lam: complex) -> str:
    return f"{lam.real:.6g}" if abs(lam.imag) < 1e-12 else f"{lam:.6g}"


def _combo(v: np.ndarray, names: list[str]) -> str:
    v = np.real_if_close(v / v[np.argmax(np.abs(v))])
    v = v * np.sign(v[np.flatnonzero(np.abs(v) > 1e-9)[0]].real)  # first term positive
    terms = [f"{c:+.3g}·{nm}" for c, nm in zip(np.atleast_1d(v), names) if abs(c) > 1e-9]
    return " ".join(terms).lstrip("+")
