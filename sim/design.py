"""Gain design for every controller case of Section III, batched.

Each case is designed by LQR on its own (native) plant, then written as the equivalent
gain on the common state x = [θ, θ̇, a_left, a_right] so that every case runs in one
simulator and sits in one picture of the (I1, I2) plane. A native state z is a linear
map z = T x of the common state, so u = -K_n z = -(K_n T) x.

- ``sum`` (case 1): one actuator, one integrator of the summed torque (z = [θ, θ̇, a_L + a_R]);
  the total torque is split equally: K = (1/N)·1·K_n T.
- ``difference`` (case 2): two actuators, one integrator of the torque difference
  (z = [θ, θ̇, a_L - a_R]).
- ``independent`` (case 3): a single-actuator controller designed for half the body
  (m l / 2 and I / 2, so the same m g l / I and twice 1/I), one per ankle on its own
  integrator; no cross term.
- ``coupled`` (case 4): the full dual-integrator LQR of Eqs. 1-5 (N collinear feet, Sec. V).
- ``alternate`` (Eqs. 12-13): integrators of the sum and of the difference, dual actuator
  (z = [θ, θ̇, a_L + a_R, a_L - a_R]). Eq. 12 prints B_a without ts and 1/I; we use the
  same scaling as Eq. 4 (ts/I in row 2, ts on the integrators), the reading under which
  it is a change of coordinates of Eq. 4.
- ``robot``: the fixed gains of Eq. 10 used on the Sarcos Primus.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from footlab.sim.checks import DesignError, FootlabError, check_matrix, check_weight
from footlab.sim.lqr import dlqr_batch
from footlab.sim.lqr import prepare as prepare_solver
from footlab.sim.model import common_states, integrator_plant, plant
from footlab.sim.params import BalanceParams
from footlab.sim.structure import Structure, analyse, analyse_batch

K_ROBOT = np.array([[468.0, 1.0, 0.001, -0.998], [468.0, 1.0, -0.998, 0.001]])  # Eq. 10
K_PAPER = np.array([[468.0, 185.0, 0.001, -0.998], [468.0, 185.0, -0.998, 0.001]])  # Eq. 9

CASES: dict[str, str] = {
    "sum": "Case 1: one integrator of the summed ankle torque, single-actuator LQR, torque split equally",
    "difference": "Case 2: one integrator of the ankle-torque difference, dual-actuator LQR",
    "independent": "Case 3: two independent half-mass single-actuator controllers, one integrator each",
    "coupled": "Case 4: full dual-integrator LQR; cross-coupled integral gains (Eqs. 5, 9)",
    "alternate": "Eqs. 12-13: integrators of the summed and differenced torques, dual-actuator LQR",
    "robot": "Fixed gains used on the Sarcos Primus robot (Eq. 10); Q and R do not apply",
}
ANY_FEET = ("sum", "independent", "coupled")  # cases defined for N collinear feet
MAX_FEET = 8


@dataclass(frozen=True)
class Native:
    """A case's own design problem: z = T x, plant (A, B), weights shapes."""

    states: list[str]
    mix: np.ndarray  # what each native integrator accumulates, in actuator torques
    T: np.ndarray  # native state from the common state
    share: np.ndarray | None  # common rows from native rows: K = share @ K_n @ T (None: per-ankle)
    mass_scale: float = 1.0  # design on ml·s, I·s (case 3: 1/N)


# The closed-loop poles of these designs lie within ~0.01-100 rad/s (the benchmark's random
# designs); shifting the doubling by about their geometric middle maps them well inside the
# unit disc (sim/lqr.py) and more than halves its iterations (10 at most instead of 22).
SHIFT_RATE = 1.0  # rad/s


def native(case: str, feet: int = 2) -> Native:
    """The native design problem of ``case`` for ``feet`` ankles."""
    if case not in CASES:
        raise FootlabError(f"unknown case {case!r}; choose one of {sorted(CASES)} (or 'custom' with K)")
    if not isinstance(feet, (int, np.integer)) or isinstance(feet, bool) or not 1 <= feet <= MAX_FEET:
        raise FootlabError(f"feet must be an integer from 1 to {MAX_FEET}; got {feet!r}")
    if feet != 2 and case not in ANY_FEET:
        raise FootlabError(f"case {case!r} is defined for 2 feet only; got feet = {feet}")
    n = feet + 2
    eye2 = np.eye(2, n)
    if case == "sum":
        T = np.vstack([eye2, np.r_[0, 0, np.ones(feet)]])
        return Native(["theta", "theta_dot", "a_sum"], np.ones((1, 1)), T, np.full((feet, 1), 1 / feet))
    if case == "difference":
        T = np.vstack([eye2, [0, 0, 1, -1]])
        return Native(["theta", "theta_dot", "a_diff"], np.array([[1.0, -1.0]]), T, np.eye(2))
    if case == "independent":
        return Native(["theta", "theta_dot", "a_own"], np.ones((1, 1)), np.eye(3), None, 1 / feet)
    if case == "alternate":
        T = np.vstack([eye2, [0, 0, 1, 1], [0, 0, 1, -1]])
        return Native(["theta", "theta_dot", "a_sum", "a_diff"], np.array([[1.0, 1], [1, -1]]), T, np.eye(2))
    # coupled, robot
    return Native(common_states(feet), np.eye(feet), np.eye(n), np.eye(feet))


def weight_shapes(case: str, feet: int = 2) -> tuple[int, int]:
    """(n, m): Q is n x n and R is m x m for this case's native design."""
    nat = native(case, feet)
    return len(nat.states), nat.mix.shape[1]


@dataclass(frozen=True)
class Design:
    """A designed controller: the case's own gains and their equivalent on the common state."""

    case: str
    params: BalanceParams
    feet: int
    states: list[str]  # common state names
    K: np.ndarray  # feet x (feet + 2) gain on the common state, u = -K x (N m per state unit)
    native_states: list[str]
    native_K: np.ndarray  # the gain as the paper states the case
    Q: np.ndarray | None  # native weights (None for fixed gains)
    R: np.ndarray | None
    structure: Structure = field(repr=False)

    @property
    def plant(self) -> tuple[np.ndarray, np.ndarray]:
        return plant(self.params, self.feet)


def to_common(case: str, K_native: np.ndarray, feet: int = 2) -> np.ndarray:
    """The native gain(s) [..., m, n_native] written on the common state [..., feet, feet + 2]."""
    nat = native(case, feet)
    if nat.share is None:  # one copy per ankle, each on its own integrator
        K = np.zeros(K_native.shape[:-2] + (feet, feet + 2))
        K[..., :, :2] = K_native[..., 0:1, :2]
        for i in range(feet):
            K[..., i, 2 + i] = K_native[..., 0, 2]
        return K
    return nat.share @ K_native @ nat.T


def prepare(feet: Iterable[int] = (2,)) -> None:
    """Compile, or load from numba's disk cache, the solver kernels every case needs for
    each count of ``feet``: seconds per size on the first run after an install, ~0.1 s after
    that. ``footlab serve`` calls it at start, so no request waits for a compile."""
    for f in feet:
        for case in CASES:
            if case != "robot" and (f == 2 or case in ANY_FEET):
                prepare_solver(*weight_shapes(case, f))


def design_arrays(case: str, ml, inertia, g, ts, Q=None, R=None, feet: int = 2, threads: int | None = None):
    """Vectorised design of one case over N parameter sets and weights.

    Parameters are arrays [N] (or scalars, broadcast); Q [N, n, n] or [n, n]; R [N, m, m] or
    [m, m]; shapes as ``weight_shapes``. Inputs are assumed checked (``design_batch`` checks
    them). ``threads`` as in ``dlqr_batch``. Returns (K_common [N, feet, feet+2], K_native
    [N, m, n], errors [N]).
    """
    nat = native(case, feet)
    ml, inertia, g, ts = np.broadcast_arrays(
        *(np.atleast_1d(np.asarray(v, float)) for v in (ml, inertia, g, ts))
    )
    N = ml.shape[0]
    n, m = len(nat.states), nat.mix.shape[1]
    if case == "robot":
        Kn = np.broadcast_to(K_ROBOT, (N, 2, 4)).copy()
        return Kn.copy(), Kn, [None] * N
    A, B = integrator_plant(ml * nat.mass_scale, inertia * nat.mass_scale, g, ts, nat.mix)
    Q = np.broadcast_to(np.eye(n) if Q is None else np.asarray(Q, float), (N, n, n))
    R = np.broadcast_to(np.eye(m) if R is None else np.asarray(R, float), (N, m, m))
    sol = dlqr_batch(A, B, Q, R, nat.states, threads, shift=1.0 - SHIFT_RATE * ts)
    return to_common(case, sol.K, feet), sol.K, sol.errors


def design(
    case: str = "coupled",
    params: BalanceParams | None = None,
    Q=None,
    R=None,
    feet: int = 2,
) -> Design:
    """Design ``case`` on ``params`` with weights Q, R on its native state (default identity).

    Q, R may be full matrices or 1-D diagonals. Raises ``FootlabError`` on bad input and
    ``DesignError`` when LQR has no stabilising solution.
    """
    result = design_batch([dict(case=case, params=params, Q=Q, R=R, feet=feet)])[0]
    if isinstance(result, FootlabError):
        raise result
    return result


def from_gains(K, params: BalanceParams | None = None, feet: int = 2, case: str = "custom") -> Design:
    """A ``Design`` for a gain typed by the user, u = -K x on the common state."""
    params = params or BalanceParams()
    native("coupled", feet)  # checks feet
    K = check_matrix("K", K, (feet, feet + 2), context=f"(one row per ankle, states {common_states(feet)})")
    A, B = plant(params, feet)
    states = common_states(feet)
    return Design(case, params, feet, states, K, states, K, None, None, analyse(K, A, B))


def check_request(case: str = "coupled", params=None, Q=None, R=None, feet: int = 2):
    """Checked (case, params, feet, Q, R) of one design request; raises ``FootlabError``."""
    params = params if isinstance(params, BalanceParams) else BalanceParams(**(params or {}))
    nat = native(case, feet)
    if case == "robot":
        if Q is not None or R is not None:
            raise FootlabError("case 'robot' uses the fixed gains of Eq. 10; Q and R do not apply")
        return case, params, feet, None, None
    n, m = len(nat.states), nat.mix.shape[1]
    ctx = f"for case {case!r} (states {', '.join(nat.states)})"
    Qm = check_weight("Q", Q, n, context=ctx)
    Rm = check_weight("R", R, m, pd=True, context=f"for case {case!r} ({m} input{'s' * (m > 1)})")
    return case, params, feet, Qm, Rm


def design_batch(requests: list[dict]) -> list[Design | FootlabError]:
    """Design many requests (dicts of ``design``'s arguments) in as few vectorised solves as
    possible: requests are grouped by (case, feet) and each group is one ``dlqr_batch``.

    Returns, in order, a ``Design`` or the ``FootlabError`` that request raised; one bad
    request does not fail the others.
    """
    out: list[Design | FootlabError | None] = [None] * len(requests)
    groups: dict[tuple[str, int], list[tuple[int, tuple]]] = {}
    for i, req in enumerate(requests):
        try:
            checked = check_request(**req)
        except FootlabError as e:
            out[i] = e
            continue
        except TypeError as e:  # unknown parameter names
            out[i] = FootlabError(str(e).replace(".__init__()", ""))
            continue
        groups.setdefault((checked[0], checked[2]), []).append((i, checked))
    for (case, feet), items in groups.items():
        ps = [c[1] for _, c in items]
        cols = [np.array([getattr(p, f) for p in ps]) for f in ("ml", "inertia", "g", "ts")]
        Q = None if case == "robot" else np.stack([c[3] for _, c in items])
        R = None if case == "robot" else np.stack([c[4] for _, c in items])
        K, Kn, errors = design_arrays(case, *cols, Q=Q, R=R, feet=feet)
        nat = native(case, feet)
        states = common_states(feet)
        solved = [j for j, e in enumerate(errors) if not e]
        A, B = integrator_plant(*(c[solved] for c in cols), np.eye(feet))  # = plant(p, feet) each
        structures = dict(zip(solved, analyse_batch(K[solved], A, B)))
        for j, (i, (_, p, _, Qm, Rm)) in enumerate(items):
            if errors[j]:
                out[i] = DesignError(f"case {case!r}: {errors[j]}")
                continue
            out[i] = Design(case, p, feet, states, K[j], nat.states, Kn[j], Qm, Rm, structures[j])
    return out  # type: ignore[return-value]
