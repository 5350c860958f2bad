"""The plant of Eqs. 1-4, and the reduced plants each controller case is designed on.

State x = [θ, θ̇, a_1 .. a_N]: body angle (rad, + = forward lean), angular velocity
(rad/s), and one integrator per ankle accumulating the torque that ankle actually applied
(N m s). Input u = ankle torques on the body (N m, + pushes the body forward), index 1 =
left, 2 = right. Forward-Euler discretisation with step ts, exactly as Eq. 3.

Eq. 4 as printed puts (1/l)·ts in row 2 of B. That is dimensionally off (a torque
divided by a length is a force, not an angular acceleration) and does not reproduce
Eq. 9. The reading that does is the Euler step of I θ̈ = m g l θ + Σ u_i, i.e. row 2 =
ts / I: with Q = R = I it gives K = [468.48 184.88 0.0013 -0.9982], Eq. 9 to its printed
digits. ts / l as printed, ts / (m l) or ts alone give P = 13.7, 306.6 or 9.0 instead
(tests/test_sim_model.py checks each reading against scipy's Riccati solver).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from footlab.sim.params import BalanceParams


def pendulum_rows(
    ml: ArrayLike, inertia: ArrayLike, g: ArrayLike, ts: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """Rows 1-2 of A and the input row 2 of B, vectorised over parameter arrays.

    Returns (A2 [..., 2, 2], b [...]) with b = ts / I.
    """
    m, i, gr, t = np.broadcast_arrays(*(np.asarray(v, float) for v in (ml, inertia, g, ts)))
    a2 = np.zeros(m.shape + (2, 2))
    a2[..., 0, 0] = 1.0
    a2[..., 0, 1] = t
    a2[..., 1, 0] = m * gr / i * t
    a2[..., 1, 1] = 1.0
    return a2, t / i


def integrator_plant(
    ml: ArrayLike, inertia: ArrayLike, g: ArrayLike, ts: ArrayLike, mix: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """Pendulum + k integrators of mixes of the m actuator torques.

    ``mix`` (k x m) says what each integrator accumulates: identity for one integrator
    per ankle, [[1, 1]] for the summed torque, [[1, -1]] for the difference. All m
    torques act on the body with the same lever (they share the ankle axis).
    Returns A [..., 2+k, 2+k], B [..., 2+k, m].
    """
    mixes = np.atleast_2d(np.asarray(mix, float))
    k, m = mixes.shape
    a2, b = pendulum_rows(ml, inertia, g, ts)
    step = np.broadcast_to(np.asarray(ts, float), b.shape)
    n = 2 + k
    A = np.zeros(b.shape + (n, n))
    A[..., :2, :2] = a2
    A[..., 2:, 2:] = np.eye(k)
    B = np.zeros(b.shape + (n, m))
    B[..., 1, :] = b[..., None]
    B[..., 2:, :] = step[..., None, None] * mixes
    return A, B


def plant(params: BalanceParams, feet: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """A and B of Eqs. 3-4 (with the ts/I reading) for ``feet`` collinear ankles."""
    return integrator_plant(params.ml, params.inertia, params.g, params.ts, np.eye(feet))


def common_states(feet: int = 2) -> list[str]:
    """Names of the common state [θ, θ̇, a_left, a_right] (a_1..a_N for N != 2)."""
    if feet == 2:
        return ["theta", "theta_dot", "a_left", "a_right"]
    return ["theta", "theta_dot"] + [f"a_{i + 1}" for i in range(feet)]
