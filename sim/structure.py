"""What a gain matrix on the common state looks like: Eq. 5's P, D, I1, I2 and its poles."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Structure:
    """Gain structure and closed-loop poles of u = -K x on x = [θ, θ̇, a_1..a_N].

    ``poles`` are all eigenvalues of A - B K. Some may be hidden: an integrator mode that
    no torque and neither θ nor θ̇ ever sees (case 1's a_left - a_right, case 2's
    a_left + a_right sit at z = 1 and just drift with the offsets). ``stability_margin``
    is max |pole| over the modes that are seen; the loop is ``stable`` if it is < 1.
    """

    P: float  # N m / rad, mean over ankles
    D: float  # N m s / rad
    I1: float  # 1/s, gain of an ankle on its own integrator (mean of the diagonal)
    I2: float  # 1/s, gain on another ankle's integrator (mean off the diagonal)
    cross_coupling: float | None  # |I2| / |I1|; None if I1 == 0
    symmetric: bool  # rows are permutations of each other, as Eq. 5
    poles: np.ndarray  # complex, all closed-loop eigenvalues
    hidden: np.ndarray  # bool per pole: invisible in θ, θ̇ and the torques
    stability_margin: float  # max |pole| over visible modes
    spectral_radius: float  # max |pole| over all modes
    stable: bool


def analyse(K: np.ndarray, A: np.ndarray, B: np.ndarray) -> Structure:
    """Structure of K (feet x feet+2) for the plant (A, B) of ``sim.model.plant``."""
    return analyse_batch(np.asarray(K, float)[None], np.asarray(A)[None], np.asarray(B)[None])[0]


def analyse_batch(K: np.ndarray, A: np.ndarray, B: np.ndarray) -> list[Structure]:
    """``analyse`` of a stack: K [N, feet, feet+2], A [N, n, n], B [N, n, feet]. One
    eigen-decomposition call for the stack; item i's answer does not depend on the others."""
    c = analyse_columns(K, A, B)
    return [
        Structure(
            P=float(c["P"][i]),
            D=float(c["D"][i]),
            I1=float(c["I1"][i]),
            I2=float(c["I2"][i]),
            cross_coupling=None if np.isnan(c["cross_coupling"][i]) else float(c["cross_coupling"][i]),
            symmetric=bool(c["symmetric"][i]),
            poles=c["poles"][i],
            hidden=c["hidden"][i],
            stability_margin=float(c["stability_margin"][i]),
            spectral_radius=float(c["spectral_radius"][i]),
            stable=bool(c["stable"][i]),
        )
        for i in range(K.shape[0])
    ]


def analyse_columns(K: np.ndarray, A: np.ndarray, B: np.ndarray) -> dict[str, np.ndarray]:
    """``analyse_batch`` as columns: arrays [N] named as ``Structure``'s fields (``poles``
    [N, n] complex, ``hidden`` [N, n]; ``cross_coupling`` NaN where I1 == 0). An item whose
    closed loop is not finite (an overflowing plant) gets NaN poles and is not stable; it
    does not stop the others' eigen-decomposition. Overflows on extreme gains give inf
    or NaN entries (null in JSON), not warnings."""
    with np.errstate(all="ignore"):
        return _columns(np.asarray(K, float), A, B)


def _columns(K: np.ndarray, A: np.ndarray, B: np.ndarray) -> dict[str, np.ndarray]:
    N, feet, n = K.shape
    integ = K[:, :, 2:]
    diag = np.einsum("kii->ki", integ)
    off = ~np.eye(feet, dtype=bool)
    I1 = diag.mean(axis=1)
    I2 = integ[:, off].mean(axis=1) if feet > 1 else np.zeros(N)
    Acl = A - B @ K
    good = np.isfinite(Acl).all(axis=(1, 2))
    poles = np.full((N, n), np.nan, complex)
    hidden = np.zeros((N, n), bool)
    if good.any():
        Kg = K[good] if not good.all() else K
        p, vecs = _eig(Acl[good] if not good.all() else Acl)
        # PBH: a mode is hidden when its eigenvector produces no θ, θ̇ or torque.
        C = np.concatenate([np.broadcast_to(np.eye(2, n), (len(p), 2, n)), -Kg], axis=1)
        seen = np.linalg.norm(C @ vecs, axis=1)
        h = seen <= 1e-9 * np.linalg.norm(C, axis=(1, 2))[:, None] * np.linalg.norm(vecs, axis=1)
        poles[good], hidden[good] = p, h
    mags = np.abs(poles)
    margin = np.where(hidden, 0.0, mags).max(axis=1)
    # Eq. 5's symmetry, to what double precision resolves of the whole gain (I1 can be
    # 1e6 times smaller than P): equal P, D and own-integrator gains, permuted cross terms.
    tol = 1e-9 * np.abs(K).max(axis=(1, 2))[:, None]
    cross = np.sort(integ, axis=2)
    perm_ok = (
        (np.abs(K[:, :, :2] - K[:, :1, :2]).max(axis=2) <= tol).all(axis=1)
        & (np.abs(diag - diag[:, :1]) <= tol).all(axis=1)
        & (np.abs(cross - cross[:, :1]).max(axis=2) <= tol).all(axis=1)
    )
    cc = np.where(I1 != 0, np.abs(I2) / np.abs(I1), np.nan)
    return {
        "P": K[:, :, 0].mean(axis=1),
        "D": K[:, :, 1].mean(axis=1),
        "I1": I1,
        "I2": I2,
        "cross_coupling": cc,
        "symmetric": perm_ok,
        "poles": poles,
        "hidden": hidden,
        "stability_margin": margin,
        "spectral_radius": mags.max(axis=1),
        "stable": margin < 1.0,
    }


def _eig(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues and vectors of a stack; an item LAPACK cannot decompose gets NaN, and
    does not take the others with it."""
    try:
        return np.linalg.eig(M)
    except np.linalg.LinAlgError:
        N, n, _ = M.shape
        p, v = np.full((N, n), np.nan, complex), np.full((N, n, n), np.nan, complex)
        for i in range(N):
            try:
                p[i], v[i] = np.linalg.eig(M[i])
            except np.linalg.LinAlgError:
                pass
        return p, v
