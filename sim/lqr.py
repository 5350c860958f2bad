"""Discrete-time LQR, batched: many designs solved together in one call.

The Riccati equation P = A'PA - A'PB (R + B'PB)^-1 B'PA + Q is solved by the structured
doubling algorithm (SDA; Chu, Fan & Lin 2005), which needs only matrix products and one
small linear solve per iteration. A stack of N problems is one call of a compiled kernel
(``sim.lqr_kernel``), not N calls of ``control.dlqr``. Three steps per item:

1. A Möbius shift z -> (z - α)/(1 - αz) of the symplectic pencil. It maps the unit disc
   onto itself, so the stabilising solution is the same, but it moves the eigenvalues:
   a finely sampled plant has its closed-loop poles at z ≈ 1 - s·ts, which the plain
   doubling needs many iterations to square away; with α = 1 - c·ts they land at
   ≈ (c - s)/(c + s), well inside the disc, and it needs a fraction of them (README, "The
   gain designer"). (It is the discrete form of the Cayley transform that SDA uses for
   continuous-time equations.)
2. The doubling on the shifted pencil, to ~1e-6.
3. Newton-Kleinman (Hewer) steps, whose Stein equations are solved by the same shifted
   doubling (Smith's method): one, or up to four while the residual is large on some
   state's own scale. Newton converges quadratically and works on the residual of the
   original equation, so this restores what the shift loses: the answer is more accurate
   than the plain doubling run to convergence.

Its answers are checked: the doubling must converge (A_k -> 0, which happens only if its
limit is the stabilising solution), so must each Stein sum (only if that closed loop is
stable), and the Riccati residual must be small. An item that fails is solved again
without the shift, then by scipy's QZ solver, whose answers must also have a stable closed
loop; a problem nothing can solve is diagnosed with the PBH test and reported with a
message, never returned as garbage.
"""

from __future__ import annotations

import os
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from footlab.sim.checks import DesignError
from footlab.sim.lqr_kernel import NEWTON_TOL, Kernel, kernel

_RESIDUAL_TOL = 1e-9  # relative Riccati residual accepted
_THREAD_MIN = 256  # items per thread below which splitting costs more than it saves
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


def _gain(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, P: np.ndarray
) -> tuple[np.ndarray, float, bool]:
    """For one problem: K = (R + B'PB)^-1 B'PA, the relative Riccati residual, and whether
    the residual is small on each state's own scale (the kernel's test for more Newton steps)."""
    BtP = B.T @ P
    try:
        K = np.linalg.solve(R + BtP @ B, BtP @ A)
    except np.linalg.LinAlgError:  # singular: no gain, the checks below refuse it
        K = np.full((B.shape[1], A.shape[0]), np.nan)
    res = A.T @ P @ A - P + Q - (BtP @ A).T @ K
    rel = float(np.max(np.abs(res)) / max(1.0, np.max(np.abs(P))))
    d = np.abs(np.diag(P))
    return K, rel, bool(np.all(res**2 <= NEWTON_TOL**2 * np.outer(d, d)))


def solver_kernel(n: int, m: int) -> Kernel:
    """The kernel for n-state, m-input problems: compiled on first use, then from numba's disk cache."""
    return kernel(max(n, m))


def _solve(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, alpha: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(P, K, rel) of one stack by the compiled kernel (shift, doubling, Newton steps, checks)."""
    (N, n, _), m = A.shape, B.shape[-1]
    P, K, rel = np.empty((N, n, n)), np.empty((N, m, n)), np.empty(N)
    c = np.ascontiguousarray
    solver_kernel(n, m)(c(A), c(B), c(Q), c(R), c(alpha), P, K, rel)
    return P, K, rel


def dlqr_batch(
    A: ArrayLike,
    B: ArrayLike,
    Q: ArrayLike,
    R: ArrayLike,
    state_names: list[str] | None = None,
    threads: int | None = None,
    shift: ArrayLike = 0.0,
) -> BatchSolution:
    """Solve N discrete LQR problems at once. Inputs are stacks [N, ...] of checked matrices.

    Items that fail get NaN gains and a message in ``errors``; the rest are unaffected.
    ``shift`` is α in [0, 1), per item or one for all: 0 is the plain doubling; for a plant
    sampled at ts whose closed-loop poles are ~c rad/s, α = 1 - c·ts makes it converge
    several times faster (see the module docstring). It changes the speed, not the answer.
    ``threads`` (default: ``cores()``) splits large stacks into slices run in parallel (the
    kernel releases the GIL); the answers do not depend on the split.
    """
    A, B, Q, R = (np.asarray(x, dtype=float) for x in (A, B, Q, R))
    N = A.shape[0]
    alpha = np.clip(np.broadcast_to(np.asarray(shift, float), (N,)), 0.0, 1.0 - 1e-12)
    parts = max(1, min(threads or cores(), N // _THREAD_MIN))
    if parts == 1:
        P, K, rel = _solve(A, B, Q, R, alpha)
    else:
        # setdefault: two callers racing keep one pool (a pool starts no thread until used)
        pool = _pools.get(parts) or _pools.setdefault(
            parts, ThreadPoolExecutor(parts, thread_name_prefix="dlqr")
        )
        cuts = np.array_split(np.arange(N), parts)
        pieces = pool.map(lambda i: _solve(A[i], B[i], Q[i], R[i], alpha[i]), cuts)
        P, K, rel = (np.concatenate(x) for x in zip(*pieces))
    ok = np.isfinite(K).all(axis=(-2, -1)) & (rel <= _RESIDUAL_TOL)
    redo = np.flatnonzero(~ok)
    if redo.size and alpha.any():  # again, unshifted
        r = redo
        P[r], K[r], rel[r] = _solve(A[r], B[r], Q[r], R[r], np.zeros(len(r)))
        ok[r] = np.isfinite(K[r]).all(axis=(-2, -1)) & (rel[r] <= _RESIDUAL_TOL)
    for i in np.flatnonzero(~ok):  # last chance, one by one: scipy's QZ solver, then Newton
        rescued = _rescue(A[i], B[i], Q[i], R[i], P[i])
        if rescued is not None:
            P[i], K[i], rel[i] = rescued
            ok[i] = True
    errors: list[str | None] = [None] * N
    for i in np.flatnonzero(~ok):
        errors[i] = _why(A[i], B[i], Q[i], R[i], state_names, rel[i])
        K[i] = np.nan
        P[i] = np.nan
    return BatchSolution(K=K, P=P, errors=errors)


def _why(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, state_names: list[str] | None, rel: float
) -> str:
    """The reason an item has no answer: a problem not finite in double precision (extreme
    parameters overflow the plant), the PBH diagnosis, or a solver that did not converge."""
    for name, x in (("A", A), ("B", B), ("Q", Q), ("R", R)):
        if not np.all(np.isfinite(x)):
            return (
                f"the plant is not finite in double precision ({name} has {np.size(x) - np.isfinite(x).sum()} "
                "entries that overflowed); the parameters are too extreme to design for"
            )
    with np.errstate(all="ignore"):
        try:
            reason = diagnose(A, B, Q, state_names)
        except np.linalg.LinAlgError:  # eig or SVD did not converge: nothing to diagnose with
            reason = None
    return reason or (
        f"the Riccati solver did not converge (relative residual {rel:.2g}); "
        "the weights may be too ill-conditioned"
    )


def _rescue(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, P0: np.ndarray, newton_steps: int = 8
) -> tuple[np.ndarray, np.ndarray, float] | None:
    """(P, K, rel) for one problem the doubling could not solve to tolerance, or None.

    Candidates: the doubling's own P and scipy's ``solve_discrete_are`` (QZ, balanced);
    each stabilising one is polished by Newton-Kleinman (Hewer) steps, whose Stein
    equations scipy solves, and accepted only if it passes the same checks. Like the
    kernel, it goes on stepping while the residual is large on some state's own scale (with
    weights ~20 decades apart, stopping at the first pass left gains off the 40-digit
    reference that the residual let through)."""
    from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov

    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ill-conditioning warnings: the checks below decide
        candidates = [P0]
        try:
            candidates.append(solve_discrete_are(A, B, Q, R))
        except (ValueError, np.linalg.LinAlgError):
            pass
        best = None  # the last answer that passed the checks
        for P in candidates:
            if not np.all(np.isfinite(P)):
                continue
            for _ in range(newton_steps + 1):
                K, rel, fine = _gain(A, B, Q, R, P)
                if not np.all(np.isfinite(K)) or not _stabilises(A - B @ K):
                    break
                if rel <= _RESIDUAL_TOL:
                    best = (P + P.T) / 2, K, rel
                    if fine:
                        return best
                try:
                    Ac = A - B @ K
                    P = solve_discrete_lyapunov(Ac.T, Q + K.T @ R @ K)
                except (ValueError, np.linalg.LinAlgError):
                    break
    return best


def _stabilises(Ac: np.ndarray) -> bool:
    """All eigenvalues of the closed loop Ac inside the unit disc (False if not finite)."""
    if not np.all(np.isfinite(Ac)):
        return False
    try:
        return bool(np.max(np.abs(np.linalg.eigvals(Ac))) < 1)
    except np.linalg.LinAlgError:
        return False


def dlqr(
    A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, state_names: list[str] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """One discrete LQR design: (K, P) with u = -K x; raises ``DesignError`` if unsolvable."""
    a, b, q, r = (np.asarray(x, float)[None] for x in (A, B, Q, R))
    sol = dlqr_batch(a, b, q, r, state_names)
    if sol.errors[0]:
        raise DesignError(sol.errors[0])
    return sol.K[0], sol.P[0]


def diagnose(A: np.ndarray, B: np.ndarray, Q: np.ndarray, state_names: list[str] | None = None) -> str | None:
    """Why LQR has no stabilising solution, by the PBH test on each mode with |z| >= 1.

    Returns None if the problem is stabilisable and detectable (then failure was numerical).
    """
    n = A.shape[0]
    names = state_names or [f"x{i}" for i in range(n)]
    scale = max(1.0, float(np.max(np.abs(A))))
    qmax = float(np.max(np.abs(Q)))
    lams, vecs = np.linalg.eig(A)
    for lam, v in zip(lams, vecs.T):  # the eigenvectors are the columns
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
        # Undetectable at λ if Q v = 0 for some v with A v = λ v. eig's own eigenvector
        # first: exact where it is a unit vector (an integrator's), so a weight of 1e-19 of
        # Q's largest is told from none. Then, for a repeated λ, every combination of its
        # eigenvectors: Q may weigh each one eig returns and not a combination of them
        # (a_left + a_right but not a_left - a_right).
        weight = float(np.linalg.norm(Q @ v) / np.linalg.norm(v))
        unweighted = weight <= 1e-300
        if weight > 1e-12 * qmax:
            space = _null_space(A - lam * np.eye(n), 1e-9 * scale)
            if space.shape[1] > 1:
                _, s, vh = np.linalg.svd(Q @ space)
                if s[-1] <= 1e-12 * qmax:
                    # The least weighted mode, rounded to 12 digits: a combination such as
                    # a_left - a_right is then exact, and its weight exactly zero if it has none
                    # (the SVD's own value of zero is only zero to its rounding).
                    v = space @ vh[-1].conj()
                    v = np.round(v / v[np.argmax(np.abs(v))], 12)
                    exact = float(np.linalg.norm(Q @ v) / np.linalg.norm(v))
                    weight, unweighted = min(float(s[-1]), exact), exact <= 1e-300
        if unweighted:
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


def _null_space(M: np.ndarray, tol: float) -> np.ndarray:
    """An orthonormal basis of the null space of M (singular values <= tol), as columns."""
    _, s, vh = np.linalg.svd(M)
    return vh[int(np.sum(s > tol)) :].conj().T


def _fmt(lam: complex) -> str:
    return f"{lam.real:.6g}" if abs(lam.imag) < 1e-12 else f"{lam:.6g}"


def _combo(v: np.ndarray, names: list[str]) -> str:
    v = np.real_if_close(v / v[np.argmax(np.abs(v))])
    v = v * np.sign(v[np.flatnonzero(np.abs(v) > 1e-9)[0]].real)  # first term positive
    terms = [f"{c:+.3g}·{nm}" for c, nm in zip(np.atleast_1d(v), names) if abs(c) > 1e-9]
    return " ".join(terms).lstrip("+")
