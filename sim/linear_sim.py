"""The linear simulator: Eqs. 1-4 in closed loop with offset torques and pushes.

Applied torque τ = -K x + d (d: per-ankle offset, the paper's miscalibration); each
integrator accumulates the torque its ankle actually applied (τ, not the command), as the
robot did with force sensing. A push is a horizontal force at the centre of mass (height
l = I / (m l)), i.e. an external torque on the body that no ankle integrator sees.

Between breakpoints (push on/off) the input is constant, so x_{s+j} = M^j x_s + S_j c with
M = A - B K and S_j = Σ_{k<j} M^k; the powers come from log2(T) batched products rather
than a Python loop over steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from footlab.sim.checks import FootlabError, check_matrix, check_positive, check_vector
from footlab.sim.design import Design
from footlab.sim.metrics import Run, cop_from_torque, edge_events, joint_cop
from footlab.sim.model import plant
from footlab.sim.params import BalanceParams

DEFAULT_OFFSETS = (0.0, -0.5)  # N m, left and right: the paper's right-ankle miscalibration
MAX_STEPS = 200_000  # the longest linear run (200 s at 1 kHz)
_CHUNK = 4096  # steps per block of precomputed powers


@dataclass(frozen=True)
class Push:
    """A horizontal force on the body at its centre of mass."""

    t: float  # start, s
    duration: float  # s
    force: float  # N, + pushes forward

    def __post_init__(self) -> None:
        for name in ("t", "duration", "force"):
            if not np.isfinite(getattr(self, name)):
                raise FootlabError(f"push {name} must be finite; got {getattr(self, name)}")
        if self.t < 0:
            raise FootlabError(f"push t must be >= 0 s; got {self.t}")
        check_positive("push duration", self.duration, "s")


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


def simulate(
    controller: Design | np.ndarray,
    params: BalanceParams | None = None,
    offsets=None,
    x0=None,
    duration: float = 10.0,
    pushes: tuple[Push, ...] | list[Push] = (),
) -> Run:
    """Simulate u = -K x on the linear plant for ``duration`` s.

    ``controller`` is a ``Design`` (its params are used unless ``params`` is given) or a
    gain K [feet, feet+2] on the common state. ``offsets`` are the per-ankle offset torques
    (default left 0, right -0.5 N m); ``x0`` is [θ0, θ̇0] or the full state.
    """
    if isinstance(controller, Design):
        params = params or controller.params
        K = controller.K
    else:
        params = params or BalanceParams()
        K = np.asarray(controller, float)
        if K.ndim != 2:
            raise FootlabError(f"K must be a matrix (feet x feet+2); got shape {K.shape}")
        K = check_matrix("K", K, (K.shape[0], K.shape[0] + 2), context="(one row per ankle)")
    feet = K.shape[0]
    A, B = plant(params, feet)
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

    M = A - B @ K
    push_row = np.zeros(n)
    push_row[1] = params.ts / params.inertia * params.length  # force at the CoM -> θ̇ step

    # Breakpoints where the constant input changes; a push acts on steps [on, off).
    def step_of(t: float) -> int:  # clamped to the run first, so no overflow
        return int(round(min(t, duration) / params.ts))

    spans = [(step_of(p.t), step_of(p.t + p.duration), p.force) for p in pushes]
    cuts = sorted({0, steps, *(s for sp in spans for s in sp[:2])})
    # Powers in blocks of at most _CHUNK steps keep memory at O(_CHUNK n^2) for any duration.
    P = _powers(M, min(steps, _CHUNK))
    S = np.concatenate([np.zeros((1, n, n)), np.cumsum(P[:-1], axis=0)])
    X = np.empty((steps + 1, n))
    X[0] = x
    with np.errstate(all="ignore"):
        for s0, s1 in zip(cuts[:-1], cuts[1:]):
            force = sum(f for on, off, f in spans if on <= s0 < off)
            c = B @ d + push_row * force
            for a in range(s0, s1, _CHUNK):
                j = np.arange(1, min(s1 - a, _CHUNK) + 1)
                X[a + 1 : a + j[-1] + 1] = P[j] @ X[a] + S[j] @ c
        tau = -X @ K.T + d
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
    return Run(**{**run.__dict__, "events": edge_events(run)})
