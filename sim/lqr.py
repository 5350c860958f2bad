"""Discrete-time LQR, batched: many designs solved together with array operations.

The Riccati equation P = A'PA - A'PB (R + B'PB)^-1 B'PA + Q is solved by the structured
doubling algorithm (SDA; Chu, Fan & Lin 2005), which needs only matrix products and one
small linear solve per iteration, so a stack of N problems is one set of numpy calls, not
N calls of ``control.dlqr``. Three steps per stack:

1. A Möbius shift z -> (z - α)/(1 - αz) of the symplectic pencil. It maps the unit disc
   onto itself, so the stabilising solution is the same, but it moves the eigenvalues:
   a finely sampled plant has its closed-loop poles at z ≈ 1 - s·ts, which the plain
   doubling needs 16-22 iterations to square away at ts = 1 ms; with α = 1 - c·ts they
   land at ≈ (c - s)/(c + s), well inside the disc, and it needs 5-10. (It is the
   discrete form of the Cayley transform that SDA uses for continuous-time equations.)
2. The doubling on the shifted pencil, to ~1e-6.
3. One Newton-Kleinman (Hewer) step, whose Stein equation is solved by the same shifted
   doubling (Smith's method). Newton converges quadratically and works on the residual of
   the original equation, so this restores what the shift and the cofactor inverses lose:
   the answer is more accurate than the plain doubling run to convergence.

Its answers are checked (Riccati residual, closed-loop stability); an item that fails is
solved again without the shift using pivoted LU, then by scipy's QZ solver; a problem
nothing can solve is diagnosed with the PBH test and reported with a message, never
returned as garbage.
"""

from __future__ import annotations

import os
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from sim.checks import DesignError

_MAX_ITER = 64  # 2^64 Riccati steps: far beyond any stable pole we can represent
_RESIDUAL_TOL = 1e-9  # relative Riccati residual accepted
_THREAD_MIN = 2048  # items per thread below which splitting costs more than it saves
_pools: dict[int, ThreadPoolExecutor] = {}


def cores() -> int:
    """Cores this process may run on (the default thread count of ``dlqr_batch``)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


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
    return np.ascontiguousarray(np.moveaxis(out, -1, 0))  # strided operands slow matmul ~20%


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


def _shifted(A, G, Q, alpha, inv) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, G, H) of the pencil shifted by α, in the standard form the doubling starts from.

    The pencil L - zM with L = [[A, 0], [-Q, I]], M = [[I, G], [0, A']] becomes
    (L - αM) - ẑ(M - αL); left-multiplying it by N^-1, N = [[I - αA, -αG], [αQ, I - αA']],
    restores the form, and the new blocks are N^-1 [[A - αI, G], [-Q, A' - αI]]. The 8x8
    solve is done by 4x4 blocks (Schur complement) so it stays vectorised."""
    n = A.shape[-1]
    eye = np.eye(n)
    a = alpha[:, None, None]
    N11 = eye - a * A
    Y = inv(N11)
    Z1, Z2 = Y @ (A - a * eye), Y @ G
    Sinv = inv(_t(N11) + (a * a) * (Q @ Z2))
    X1 = Sinv @ (-Q - a * (Q @ Z1))
    X2 = Sinv @ ((_t(A) - a * eye) - a * (Q @ Z2))
    aZ2 = a * Z2
    Gs = Z2 + aZ2 @ X2
    return Z1 + aZ2 @ X1, (Gs + _t(Gs)) / 2, -(X1 + _t(X1)) / 2


def _doubling(Ak, G, H, inv, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """SDA from (A, G, H): Riccati solutions [N, n, n] and a converged mask [N]."""
    N, n, _ = Ak.shape
    G, H = G.copy(), H.copy()
    eye = np.eye(n)
    P = np.full_like(H, np.nan)
    done = np.zeros(N, bool)
    live = np.arange(N)  # items still iterating; converged ones are compacted away
    for _ in range(_MAX_ITER):
        W = G @ H
        W += eye
        Winv = inv(W)
        AkT = np.ascontiguousarray(_t(Ak))  # matmul with a transposed view is ~2.5x slower
        V1 = Winv @ Ak
        H += AkT @ (H @ V1)
        G += (Ak @ (Winv @ G)) @ AkT
        Ak = Ak @ V1
        # Ak -> 0 like (closed loop)^(2^k) iff the limit is stabilising; what is left of
        # the updates is ~|Ak|^2 |H|, and the Newton step after it squares that error.
        flat = Ak.reshape(len(live), -1)
        ak = np.einsum("ij,ij->i", flat, flat)
        fin = ak <= tol
        stop = fin | ~np.isfinite(ak)
        if stop.any():
            P[live[fin]] = H[fin]
            done[live[fin]] = True
            keep = ~stop
            live, H, G, Ak = live[keep], H[keep], G[keep], Ak[keep]
            if not live.size:
                break
    return (P + _t(P)) / 2, done


def _newton(A, B, Q, R, P, alpha, inv) -> np.ndarray:
    """P + ΔP: one Newton-Kleinman step, ΔP - Ac'ΔP Ac = (residual of P), Ac = A - BK(P).

    The Stein equation is shifted like the pencil, F = (Ac - α)(I - αAc)^-1 and
    W = (1 - α²)(I - αAc')^-1 res (I - αAc)^-1 leave its solution unchanged, and is then
    summed by doubling, X = Σ F'^k W F^k. ΔP is ~1e-6 of P, so it needs few digits:
    stopping the sum at |F|² <= 1e-4 instead of 1e-8 moved no gain by more than 1e-12 on
    10,000 random designs."""
    n = A.shape[-1]
    a = alpha[:, None, None]
    BtP = _t(B) @ P
    K = inv(R + BtP @ B) @ (BtP @ A)
    Ac = A - B @ K
    res = np.ascontiguousarray(_t(Ac)) @ P @ Ac - P + Q + _t(K) @ R @ K
    Uinv = inv(np.eye(n) - a * Ac)
    F = (Ac - a * np.eye(n)) @ Uinv
    X = (1 - a * a) * (np.ascontiguousarray(_t(Uinv)) @ ((res + _t(res)) / 2) @ Uinv)
    dP = np.full_like(X, np.nan)
    live = np.arange(len(X))
    for _ in range(_MAX_ITER):
        X = X + np.ascontiguousarray(_t(F)) @ X @ F
        F = F @ F
        flat = F.reshape(len(live), -1)
        f = np.einsum("ij,ij->i", flat, flat)
        fin = f <= 1e-4
        stop = fin | ~np.isfinite(f)
        if stop.any():
            dP[live[fin]] = X[fin]
            keep = ~stop
            live, X, F = live[keep], X[keep], F[keep]
            if not live.size:
                break
    return P + (dP + _t(dP)) / 2


def _gain(A, B, Q, R, P, inv=None) -> tuple[np.ndarray, np.ndarray]:
    """K = (R + B'PB)^-1 B'PA and the relative Riccati residual per item."""
    BtP = _t(B) @ P
    K = (inv or inv_lapack)(R + BtP @ B) @ (BtP @ A)
    res = _t(A) @ P @ A - P + Q - _t(BtP @ A) @ K
    rel = np.max(np.abs(res), axis=(-2, -1)) / np.maximum(1.0, np.max(np.abs(P), axis=(-2, -1)))
    return K, rel


def _solve(A, B, Q, R, alpha, inv) -> tuple[np.ndarray, ...]:
    """(P, K, rel) of one stack: shift, doubling, Newton step, checks."""
    with np.errstate(all="ignore"):
        G = B @ inv(R) @ _t(B)
        A0, G0, H0 = _shifted(A, G, Q, alpha, inv) if alpha.any() else (A, G, Q)
        P, done = _doubling(A0, G0, H0, inv, tol=1e-6)
        P = _newton(A, B, Q, R, P, alpha, inv)
        K, rel = _gain(A, B, Q, R, P, inv)
    rel[~done] = np.inf
    return P, K, rel


def dlqr_batch(
    A, B, Q, R, state_names: list[str] | None = None, threads: int | None = None, shift=0.0
) -> BatchSolution:
    """Solve N discrete LQR problems at once. Inputs are stacks [N, ...] of checked matrices.

    Items that fail get NaN gains and a message in ``errors``; the rest are unaffected.
    ``shift`` is α in [0, 1), per item or one for all: 0 is the plain doubling; for a plant
    sampled at ts whose closed-loop poles are ~c rad/s, α = 1 - c·ts makes it converge
    several times faster (see the module docstring). It changes the speed, not the answer.
    ``threads`` (default: ``cores()``) splits large stacks into slices run in parallel: numpy's
    batched products release the GIL (the cofactor inverses' small operations mostly do not,
    so two threads gain 1.0-1.4x); the answers do not depend on the split.
    """
    A, B, Q, R = (np.asarray(x, dtype=float) for x in (A, B, Q, R))
    N = A.shape[0]
    alpha = np.clip(np.broadcast_to(np.asarray(shift, float), (N,)), 0.0, 1.0 - 1e-12)
    # Cofactors pay off only for large stacks: per call they cost ~25 numpy operations.
    inv = inv_small if N >= 64 else inv_lapack
    parts = max(1, min(threads or cores(), N // _THREAD_MIN))
    if parts == 1:
        P, K, rel = _solve(A, B, Q, R, alpha, inv)
    else:
        if parts not in _pools:
            _pools[parts] = ThreadPoolExecutor(parts, thread_name_prefix="dlqr")
        cuts = np.array_split(np.arange(N), parts)
        pieces = _pools[parts].map(lambda i: _solve(A[i], B[i], Q[i], R[i], alpha[i], inv), cuts)
        P, K, rel = (np.concatenate(x) for x in zip(*pieces))
    ok = np.isfinite(K).all(axis=(-2, -1)) & (rel <= _RESIDUAL_TOL)
    redo = np.flatnonzero(~ok)
    if redo.size and (alpha.any() or inv is not inv_lapack):  # again, unshifted, pivoted LU
        r = redo
        P[r], K[r], rel[r] = _solve(A[r], B[r], Q[r], R[r], np.zeros(len(r)), inv_lapack)
        ok[r] = np.isfinite(K[r]).all(axis=(-2, -1)) & (rel[r] <= _RESIDUAL_TOL)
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
