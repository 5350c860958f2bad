"""The compiled per-item Riccati solver that ``sim.lqr.dlqr_batch`` runs on a stack.

One call solves N problems in a loop compiled by numba, each item by the three steps of
``sim.lqr``'s docstring (shift, doubling, Newton steps), then its gain and relative
residual. Why compiled: the same algorithm as batched numpy calls is held back by per-call
cost (~150 short calls per doubling step, most of them a 4x4 cofactor inverse); compiled,
it pays none of that and stops each design as soon as it has converged (README, "The
gain designer").

Each item is padded to a square size n: zero columns of B and an identity block of R for
inputs, zero rows and columns of A, B and Q for states (stable modes at z = 0 that cost
nothing). So every product is n x n, each helper compiles once, and the padded rows of K
come out exactly zero. n is a compile-time constant of each kernel (``kernel(n)``), so LLVM
unrolls the small loops, which sizes read at run time would not. numba caches the kernels
on disk; the first use of a size after an install compiles it.

Inverses are Gauss-Jordan with partial pivoting. The loops release the GIL, so
``dlqr_batch`` runs slices of a large stack on several threads.
"""

from __future__ import annotations

import threading
import warnings
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np
from numba import njit, types

MAX_ITER = 64  # 2^64 Riccati steps: far beyond any stable pole we can represent
DOUBLING_TOL = 1e-6  # |A_k|_F^2 at which the doubling stops (the Newton step squares it)
# |F|_F^2 at which the Stein sum stops. ΔP is ~1e-6 of P (DOUBLING_TOL), so it needs few
# digits; the tests hold every gain to 1e-8 of the 40-digit reference.
SMITH_TOL = 1e-4
NEWTON_STEPS = 4  # at most; one is enough unless the weights span ~20 decades
# Scaled residual (see _scaled_small) below which no further Newton step is taken: above
# what one step leaves on the paper's family of designs, below what it leaves where the
# gains are still off the 40-digit reference (README, "Extreme weights").
NEWTON_TOL = 1e-12

Array = np.ndarray
# solve(A, B, Q, R, alpha, P, K, rel) of ``kernel``: inputs, then the outputs it fills.
Kernel = Callable[[Array, Array, Array, Array, Array, Array, Array, Array], None]
_F = TypeVar("_F", bound=Callable[..., Any])


def _jit(**options: Any) -> Callable[[_F], _F]:
    """numba's ``njit(**options)``, typed: the compiled function is called as the Python one."""
    return njit(**options)  # type: ignore[no-any-return]  # numba ships no type information


@_jit()
def _mul(X: Array, Y: Array, Z: Array, r: int) -> None:
    """Z = X Y (r x r)."""
    for i in range(r):
        for j in range(r):
            s = 0.0
            for p in range(r):
                s += X[i, p] * Y[p, j]
            Z[i, j] = s


@_jit()
def _mul_tn(X: Array, Y: Array, Z: Array, r: int) -> None:
    """Z = X' Y (r x r)."""
    for i in range(r):
        for j in range(r):
            s = 0.0
            for p in range(r):
                s += X[p, i] * Y[p, j]
            Z[i, j] = s


@_jit()
def _mul_nt(X: Array, Y: Array, Z: Array, r: int) -> None:
    """Z = X Y' (r x r)."""
    for i in range(r):
        for j in range(r):
            s = 0.0
            for p in range(r):
                s += X[i, p] * Y[j, p]
            Z[i, j] = s


@_jit()
def _inv(X: Array, Z: Array, W: Array, r: int) -> bool:
    """Z = X^-1 (r x r) by Gauss-Jordan with partial pivoting, W scratch (may be X itself);
    False if singular."""
    for i in range(r):
        for j in range(r):
            W[i, j] = X[i, j]
            Z[i, j] = 1.0 if i == j else 0.0
    for c in range(r):
        piv = c
        for i in range(c + 1, r):
            if abs(W[i, c]) > abs(W[piv, c]):
                piv = i
        if not abs(W[piv, c]) > 0.0:  # also catches NaN
            return False
        if piv != c:
            for j in range(r):
                t = W[c, j]
                W[c, j] = W[piv, j]
                W[piv, j] = t
                t = Z[c, j]
                Z[c, j] = Z[piv, j]
                Z[piv, j] = t
        d = 1.0 / W[c, c]
        for j in range(r):
            W[c, j] *= d
            Z[c, j] *= d
        for i in range(r):
            f = W[i, c]
            if i != c and f != 0.0:
                for j in range(r):
                    W[i, j] -= f * W[c, j]
                    Z[i, j] -= f * Z[c, j]
    return True


@_jit()
def _sym(X: Array, r: int) -> None:
    for i in range(r):
        for j in range(i + 1, r):
            v = 0.5 * (X[i, j] + X[j, i])
            X[i, j] = v
            X[j, i] = v


@_jit(inline="always")
def _gain(A: Array, B: Array, R: Array, P: Array, K: Array, M: Array, W1: Array, W2: Array, r: int) -> bool:
    """K = (R + B'PB)^-1 B'PA and M = B'PA; W1, W2 scratch. False if R + B'PB is singular."""
    _mul_tn(B, P, W1, r)
    _mul(W1, A, M, r)
    _mul(W1, B, W2, r)
    for i in range(r):
        for j in range(r):
            W2[i, j] += R[i, j]
    if not _inv(W2, W1, W2, r):
        return False
    _mul(W1, M, K, r)
    return True


@_jit(inline="always")
def _stein(
    Ac: Array, res: Array, a: float, X: Array, F: Array, W1: Array, W2: Array, Y: Array, W3: Array, r: int
) -> bool:
    """X solving X - Ac'X Ac = res, by Smith's doubling shifted like the pencil:
    U = I - a Ac, F = (Ac - a) U^-1, X = (1 - a²) U^-T res U^-1, then X += F'XF, F <- F²
    (the shift leaves the solution unchanged). False if it broke down."""
    for i in range(r):
        for j in range(r):
            e = 1.0 if i == j else 0.0
            W1[i, j] = e - a * Ac[i, j]
            W2[i, j] = Ac[i, j] - a * e
    if not _inv(W1, Y, W3, r):
        return False
    _mul(W2, Y, F, r)
    _mul(res, Y, W1, r)
    _mul_tn(Y, W1, X, r)
    c = 1.0 - a * a
    for i in range(r):
        for j in range(r):
            X[i, j] *= c
    for _ in range(MAX_ITER):
        _mul(X, F, W1, r)
        _mul_tn(F, W1, W2, r)
        _mul(F, F, W1, r)
        s = 0.0
        for i in range(r):
            for j in range(r):
                X[i, j] += W2[i, j]
                F[i, j] = W1[i, j]
                s += W1[i, j] * W1[i, j]
        if not np.isfinite(s):
            return False
        if s <= SMITH_TOL:
            _sym(X, r)
            return True
    return False


@_jit()
def _scaled_small(E: Array, P: Array, r: int, tol: float) -> bool:
    """|E_ij| <= tol sqrt(P_ii P_jj) over the first r states: E small on the scale of each
    state, however differently the weights scale them (P is positive definite). Squared,
    so it costs no square root or division."""
    for i in range(r):
        for j in range(r):
            if not E[i, j] * E[i, j] <= tol * tol * abs(P[i, i] * P[j, j]):  # NaN: not small
                return False
    return True


_RO3, _RO1 = (types.Array(types.float64, d, "C", readonly=True) for d in (3, 1))
_SIGNATURE = types.void(
    _RO3, _RO3, _RO3, _RO3, _RO1, types.float64[:, :, ::1], types.float64[:, :, ::1], types.float64[::1]
)
_kernels: dict[int, Kernel] = {}
_locks: dict[int, threading.Lock] = {}


def kernel(n: int) -> Kernel:
    """``solve(A, B, Q, R, alpha, P, K, rel)`` for stacks of s-state, m-input problems, n = max(s, m).

    Inputs A [N, s, s], B [N, s, m], Q [N, s, s], R [N, m, m], alpha [N], all C-contiguous
    float64; it fills P [N, s, s], K [N, m, s] and rel [N], the relative
    Riccati residual, which is inf (and K, P NaN) for an item whose iteration broke down or
    did not converge. Compiled on the first use of n (seconds), loaded from numba's disk
    cache after that. One lock per size: a size compiles once, and callers of sizes already
    built never wait for it (numba's own lock still runs two compiles one after the other).
    """
    if n not in _kernels:
        with _locks.setdefault(n, threading.Lock()):  # dict.setdefault is atomic
            if n not in _kernels:
                _kernels[n] = _compile(n)
    return _kernels[n]


def _compile(n: int) -> Kernel:
    def solve(
        A_in: Array,
        B_in: Array,
        Q_in: Array,
        R_in: Array,
        alpha: Array,
        P_out: Array,
        K_out: Array,
        rel_out: Array,
    ) -> None:
        ns, m = B_in.shape[1], B_in.shape[2]
        eye = np.eye(n)
        A, B, Q, R = np.empty((n, n)), np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
        G, H, Ak, P = np.empty((n, n)), np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
        T1, T2, T3, T4 = np.empty((n, n)), np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
        Wn, Wi, Y, Ac = np.empty((n, n)), np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
        W, M, K = np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
        for it in range(A_in.shape[0]):
            a = alpha[it]
            rel_out[it] = np.inf
            K_out[it] = np.nan
            P_out[it] = np.nan
            for i in range(n):  # this item, padded to n x n
                for j in range(n):
                    A[i, j] = A_in[it, i, j] if i < ns and j < ns else 0.0
                    Q[i, j] = Q_in[it, i, j] if i < ns and j < ns else 0.0
                    B[i, j] = B_in[it, i, j] if i < ns and j < m else 0.0
                    R[i, j] = R_in[it, i, j] if i < m and j < m else eye[i, j]
            # G = B R^-1 B'
            if not _inv(R, T1, Wn, n):
                continue
            _mul(B, T1, T2, n)
            _mul_nt(T2, B, G, n)
            _sym(G, n)
            # 1. The shift. The pencil L - zM, L = [[A, 0], [-Q, I]], M = [[I, G], [0, A']],
            # becomes (L - aM) - ẑ(M - aL); left-multiplying it by N^-1, N = [[I - aA, -aG],
            # [aQ, I - aA']], restores the standard form, with blocks N^-1 [[A - a, G],
            # [-Q, A' - a]]. N is inverted by n x n blocks (Schur complement):
            # N11 = I - aA, Y = N11^-1, Z1 = Y (A - a), Z2 = Y G,
            # S^-1 = (N11' + a² Q Z2)^-1, X1 = S^-1 (-Q - a Q Z1), X2 = S^-1 (A' - a - a Q Z2),
            # A0 = Z1 + a Z2 X1, G0 = Z2 + a Z2 X2, H0 = -X1.
            if a != 0.0:
                for i in range(n):
                    for j in range(n):
                        T1[i, j] = eye[i, j] - a * A[i, j]
                        T2[i, j] = A[i, j] - a * eye[i, j]
                if not _inv(T1, Y, Wn, n):
                    continue
                _mul(Y, T2, Ak, n)  # Z1
                _mul(Y, G, Ac, n)  # Z2
                _mul(Q, Ac, T3, n)  # Q Z2
                for i in range(n):
                    for j in range(n):
                        T4[i, j] = T1[j, i] + a * a * T3[i, j]
                if not _inv(T4, Wi, Wn, n):
                    continue
                _mul(Q, Ak, T4, n)  # Q Z1
                for i in range(n):
                    for j in range(n):
                        T1[i, j] = -Q[i, j] - a * T4[i, j]
                        T2[i, j] = A[j, i] - a * eye[i, j] - a * T3[i, j]
                _mul(Wi, T1, H, n)  # X1
                _mul(Wi, T2, T3, n)  # X2
                _mul(Ac, T3, T4, n)
                _mul(Ac, H, T3, n)
                for i in range(n):
                    for j in range(n):
                        G[i, j] = Ac[i, j] + a * T4[i, j]
                        Ak[i, j] += a * T3[i, j]
                        H[i, j] = -H[i, j]
                _sym(G, n)
                _sym(H, n)
            else:
                Ak[:] = A
                H[:] = Q
            # 2. doubling: W = I + GH; H += A' H W^-1 A, G += A W^-1 G A', A <- A W^-1 A
            ok = False
            for _ in range(MAX_ITER):
                _mul(G, H, T4, n)
                for i in range(n):
                    T4[i, i] += 1.0
                if not _inv(T4, Wi, Wn, n):
                    break
                _mul(Wi, Ak, T1, n)  # V = W^-1 A
                _mul(H, T1, T2, n)
                _mul_tn(Ak, T2, T3, n)  # A' H V
                _mul(Wi, G, T2, n)
                _mul(Ak, T2, T4, n)
                _mul_nt(T4, Ak, T2, n)  # A W^-1 G A'
                _mul(Ak, T1, T4, n)  # A V
                s = 0.0
                for i in range(n):
                    for j in range(n):
                        H[i, j] += T3[i, j]
                        G[i, j] += T2[i, j]
                        Ak[i, j] = T4[i, j]
                        s += T4[i, j] * T4[i, j]
                if not np.isfinite(s):
                    break
                if s <= DOUBLING_TOL:
                    ok = True
                    break
            if not ok:
                continue
            _sym(H, n)
            P[:] = H
            # 3. Newton-Kleinman steps on the original equation, the first always (the
            # doubling stopped at ~1e-6); more only while the Riccati residual, scaled by
            # P's diagonal, says P is still off: never on the paper's family of designs, on
            # some with weights ~20 decades apart, where the shifted pencil is ill-conditioned.
            steps, ok = 0, False
            while _gain(A, B, R, P, K, M, W, T1, n):
                if steps:  # the residual A'PA - P + Q - (B'PA)'K of this P
                    _mul(P, A, T1, n)
                    _mul_tn(A, T1, T2, n)
                    _mul_tn(M, K, T3, n)
                    for i in range(n):
                        for j in range(n):
                            T4[i, j] = T2[i, j] - P[i, j] + Q[i, j] - T3[i, j]
                    if steps == NEWTON_STEPS or _scaled_small(T4, P, ns, NEWTON_TOL):
                        ok = True
                        break
                # the step: ΔP - Ac'ΔP Ac = the residual in Lyapunov form, Ac = A - BK
                _mul(B, K, T1, n)
                for i in range(n):
                    for j in range(n):
                        Ac[i, j] = A[i, j] - T1[i, j]
                _mul(P, Ac, T1, n)
                _mul_tn(Ac, T1, T2, n)  # Ac'P Ac
                _mul(R, K, T1, n)
                _mul_tn(K, T1, T3, n)  # K'RK
                for i in range(n):
                    for j in range(n):
                        T4[i, j] = T2[i, j] - P[i, j] + Q[i, j] + T3[i, j]
                _sym(T4, n)
                if not _stein(Ac, T4, a, G, H, T1, T2, Y, Wn, n):
                    break
                for i in range(n):
                    for j in range(n):
                        P[i, j] += G[i, j]
                steps += 1
            if not ok:
                continue
            r, p, total = 0.0, 1.0, 0.0
            for i in range(n):
                for j in range(n):
                    r = max(r, abs(T4[i, j]))
                    p = max(p, abs(P[i, j]))
                    total += T4[i, j] + P[i, j] + K[i, j]
            if np.isfinite(total):  # max() would skip a NaN
                rel_out[it] = r / p
                K_out[it] = K[:m, :ns]
                P_out[it] = P[:ns, :ns]

    compiled: Kernel
    try:
        compiled = njit(_SIGNATURE, nogil=True, cache=True)(solve)
    except RuntimeError as e:  # nowhere writable to cache (read-only install and home)
        if "cannot cache" not in str(e):
            raise
        warnings.warn(
            f"{e}; the LQR kernel is compiled for this process only (set NUMBA_CACHE_DIR to a "
            "writable directory to keep it)",
            RuntimeWarning,
            stacklevel=2,
        )
        compiled = njit(_SIGNATURE, nogil=True)(solve)
    return compiled
