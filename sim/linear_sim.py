"""The linear simulator: Eqs. 1-4 in closed loop with offset torques and pushes.

Applied torque τ = -K x + d (d: per-ankle offset, the paper's miscalibration); each
integrator accumulates the torque its ankle actually applied (τ, not the command), as the
robot did with force sensing. A push is a horizontal force at the centre of mass (height
l = I / (m l)), i.e. an external torque on the body that no ankle integrator sees.

The run is x_{k+1} = M x_k + b_k with M = A - B K and b_k = B d + r F_k, F_k the summed
push force on step k (``sim.disturbances.push_forces``, piecewise constant). In blocks of
``_CHUNK`` steps from x_a: x_{a+j} = M^j x_a + y_j, where the forced part y_j =
Σ_{i<j} M^{j-1-i} b_{a+i} is a prefix scan with log2(_CHUNK) batched products (y_j +=
M^s y_{j-s} for s = 1, 2, 4, ...). So the cost is linear in the steps plus the pushes,
with no Python loop over either.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import ArrayLike

from footlab.sim.checks import FootlabError, check_matrix, check_positive, check_vector
from footlab.sim.disturbances import DEFAULT_OFFSETS, Push, check_pushes, push_forces
from footlab.sim.metrics import Run, cop_from_torque, edge_events, joint_cop
from footlab.sim.model import plant
from footlab.sim.params import BalanceParams

MAX_STEPS = 200_000  # the longest linear run (200 s at 1 kHz)
_CHUNK = 4096  # steps per block: powers of M up to M^_CHUNK only, O(_CHUNK n^2) memory


def _powers(M: np.ndarray, T: int) -> np.ndarray:
    """M^0 .. M^T, [T+1, n, n], by doubling."""
    n = M.shape[0]
    P = np.empty((T + 1, n, n))
    P[0] = np.eye(n)
    k, Mk = 1, M
    while k <= T:
        m = min(k, T + 1 - k)
        P[k : k + m] = P[:m] @ Mk
        Mk = Mk @ Mk
        k *= 2
    return P


def _scan(b: np.ndarray, P: np.ndarray) -> np.ndarray:
    """y[j] = Σ_{i<=j} M^{j-i} b[i] for the rows of b [L, n], given P[s] = M^s (s < L)."""
    y = b.copy()
    s = 1
    while s < len(y):
        y[s:] += y[:-s] @ P[s].T  # the product is formed before the sum: the old y on the right
        s *= 2
    return y


def simulate(
    K: ArrayLike,
    params: BalanceParams | None = None,
    offsets: ArrayLike | None = None,
    x0: ArrayLike | None = None,
    duration: float = 10.0,
    pushes: Sequence[Push] = (),
) -> Run:
    """Simulate u = -K x on the linear plant of ``params`` (default Table I) for ``duration`` s.

    ``K`` is the gain [feet, feet + 2] on the common state [θ, θ̇, a_1 .. a_feet] (a
    ``Design``'s ``K``). ``offsets`` are the per-ankle offset torques, N m (default left 0,
    right -0.5 for two feet, else 0); ``x0`` is [θ0 rad, θ̇0 rad/s] or the full state;
    ``pushes`` at most ``sim.disturbances.MAX_PUSHES`` of them.
    """
    params = params or BalanceParams()
    try:
        K = np.asarray(K, float)
    except (TypeError, ValueError):
        raise FootlabError("K must be a matrix of numbers (feet x feet+2)") from None
    if K.ndim != 2:
        raise FootlabError(f"K must be a matrix (feet x feet+2); got shape {K.shape}")
    feet = K.shape[0]
    K = check_matrix("K", K, (feet, feet + 2), context="(one row per ankle)")
    n = feet + 2
    d = (
        np.array(DEFAULT_OFFSETS if feet == 2 else np.zeros(feet))
        if offsets is None
        else check_vector("offsets", offsets, feet, context="(one offset torque per ankle, N m)")
    )
    x = np.zeros(n)
    if x0 is not None:
        x0 = np.asarray(x0, float)
        x0 = check_vector("x0", x0, x0.size if x0.size in (2, n) else 2, context=f"([θ0, θ̇0] or {n} states)")
        x[: x0.size] = x0
    duration = check_positive("duration", duration, "s")
    if duration / params.ts > MAX_STEPS + 0.5:
        raise FootlabError(
            f"duration / ts = {duration / params.ts:.6g} steps exceeds the limit of {MAX_STEPS}"
        )
    steps = int(round(duration / params.ts))
    if steps < 1:
        raise FootlabError(f"duration {duration} s is shorter than one time step ({params.ts} s)")
    force = push_forces(check_pushes(pushes), params.ts, steps)

    A, B = plant(params, feet)
    M = A - B @ K
    push_row = np.zeros(n)
    push_row[1] = params.ts / params.inertia * params.length  # force at the CoM -> θ̇ step
    c = B @ d
    P = _powers(M, min(steps, _CHUNK))
    X = np.empty((steps + 1, n))
    X[0] = x
    with np.errstate(all="ignore"):  # a diverging gain overflows to inf: reported, not raised
        for a in range(0, steps, _CHUNK):
            L = min(steps - a, _CHUNK)
            y = _scan(c + force[a : a + L, None] * push_row, P)
            free = (P[1 : L + 1].reshape(-1, n) @ X[a]).reshape(L, n)  # M^j x_a, j = 1..L
            X[a + 1 : a + L + 1] = free + y
        # einsum, not @: OpenBLAS threads a [T, n] x [n, feet] product, and on a busy machine
        # its threads are far slower than one plain loop (README, "Benchmarks").
        tau = d - np.einsum("ti,fi->tf", X, K)
    load = np.full(feet, params.foot_load(feet))
    cop = cop_from_torque(tau, load)
    run = Run(
        t=np.arange(steps + 1) * params.ts,
        theta=X[:, 0],
        theta_dot=X[:, 1],
        tau=tau,
        cop=cop,
        cop_joint=joint_cop(cop, load),
        load=np.broadcast_to(load, tau.shape),
        integrators=X[:, 2:],
        foot_length=params.foot_length,
    )
    return replace(run, events=edge_events(run))
