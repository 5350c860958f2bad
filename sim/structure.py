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
    K = np.asarray(K, float)
    feet = K.shape[0]
    integ = K[:, 2:]
    off = ~np.eye(feet, dtype=bool)
    I1 = float(np.mean(np.diag(integ)))
    I2 = float(np.mean(integ[off])) if feet > 1 else 0.0
    Acl = A - B @ K
    poles, vecs = np.linalg.eig(Acl)
    # PBH: a mode is hidden when its eigenvector produces no θ, θ̇ or torque.
    C = np.vstack([np.eye(2, A.shape[0]), -K])
    seen = np.linalg.norm(C @ vecs, axis=0)
    hidden = seen <= 1e-9 * np.linalg.norm(C) * np.linalg.norm(vecs, axis=0)
    mags = np.abs(poles)
    margin = float(np.max(mags[~hidden], initial=0.0))
    # Eq. 5's symmetry, to what double precision resolves of the whole gain (I1 can be
    # 1e6 times smaller than P): equal P, D and own-integrator gains, permuted cross terms.
    tol = 1e-9 * float(np.max(np.abs(K)))
    cross = np.sort(integ, axis=1)
    perm_ok = (
        np.all(np.abs(K[:, :2] - K[0, :2]) <= tol)
        and np.all(np.abs(np.diag(integ) - integ[0, 0]) <= tol)
        and np.all(np.abs(cross - cross[0]) <= tol)
    )
    return Structure(
        P=float(np.mean(K[:, 0])),
        D=float(np.mean(K[:, 1])),
        I1=I1,
        I2=I2,
        cross_coupling=abs(I2) / abs(I1) if I1 != 0 else None,
        symmetric=bool(perm_ok),
        poles=poles,
        hidden=hidden,
        stability_margin=margin,
        spectral_radius=float(np.max(mags)),
        stable=margin < 1.0,
    )
