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

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from footlab.sim.checks import (
    DesignError,
    FootlabError,
    check_matrix,
    check_positive_stack,
    check_weight_stack,
    check_weights,
)
from footlab.sim.lqr import dlqr_batch, solver_kernel
from footlab.sim.model import common_states, integrator_plant, plant
from footlab.sim.params import TS_MAX, BalanceParams
from footlab.sim.structure import Structure, analyse, analyse_columns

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
# unit disc (sim/lqr.py), which cuts its iterations (README, "The gain designer").
SHIFT_RATE = 1.0  # rad/s


def native(case: str, feet: int = 2) -> Native:
    """The native design problem of ``case`` for ``feet`` ankles (one shared, read-only
    instance per (case, feet): it is asked for on every design)."""
    if not isinstance(case, str) or case not in CASES:
        raise FootlabError(f"unknown case {case!r}; choose one of {sorted(CASES)} (or 'custom' with K)")
    if not isinstance(feet, (int, np.integer)) or isinstance(feet, bool) or not 1 <= feet <= MAX_FEET:
        raise FootlabError(f"feet must be an integer from 1 to {MAX_FEET}; got {feet!r}")
    if feet != 2 and case not in ANY_FEET:
        raise FootlabError(f"case {case!r} is defined for 2 feet only; got feet = {feet}")
    return _native(case, int(feet))


@cache
def _native(case: str, feet: int) -> Native:
    nat = _build_native(case, feet)
    for a in (nat.mix, nat.T, nat.share):
        if a is not None:
            a.setflags(write=False)
    return nat


def _build_native(case: str, feet: int) -> Native:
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
    common: np.ndarray = nat.share @ K_native @ nat.T
    return common


def prepare(feet: Iterable[int] = (2,)) -> None:
    """Compile, or load from numba's disk cache, the solver kernels every case needs for
    each count of ``feet``: a compile per size on the first run after an install, a load from
    the cache after that. ``footlab serve`` calls it at start, so no request waits for a
    compile."""
    for f in feet:
        for case in CASES:
            if case != "robot" and (f == 2 or case in ANY_FEET):
                solver_kernel(*weight_shapes(case, f))


def design_arrays(
    case: str,
    ml: ArrayLike,
    inertia: ArrayLike,
    g: ArrayLike,
    ts: ArrayLike,
    Q: ArrayLike | None = None,
    R: ArrayLike | None = None,
    feet: int = 2,
    threads: int | None = None,
) -> tuple[np.ndarray, np.ndarray, list[str | None]]:
    """Vectorised design of one case over N parameter sets and weights.

    Parameters are arrays [N] (or scalars, broadcast); Q [N, n, n] or [n, n]; R [N, m, m] or
    [m, m]; shapes as ``weight_shapes``. Inputs are assumed checked (``design_batch`` checks
    them). ``threads`` as in ``dlqr_batch``. Returns (K_common [N, feet, feet+2], K_native
    [N, m, n], errors [N]).
    """
    nat = native(case, feet)
    mls, inertias, gs, tss = np.broadcast_arrays(
        *(np.atleast_1d(np.asarray(v, float)) for v in (ml, inertia, g, ts))
    )
    N = mls.shape[0]
    n, m = len(nat.states), nat.mix.shape[1]
    if case == "robot":
        Kn = np.broadcast_to(K_ROBOT, (N, 2, 4)).copy()
        return Kn.copy(), Kn, [None] * N
    with np.errstate(all="ignore"):  # extreme parameters overflow: dlqr_batch refuses those items
        A, B = integrator_plant(mls * nat.mass_scale, inertias * nat.mass_scale, gs, tss, nat.mix)
    Qs = np.broadcast_to(np.eye(n) if Q is None else np.asarray(Q, float), (N, n, n))
    Rs = np.broadcast_to(np.eye(m) if R is None else np.asarray(R, float), (N, m, m))
    sol = dlqr_batch(A, B, Qs, Rs, nat.states, threads, shift=1.0 - SHIFT_RATE * tss)
    return to_common(case, sol.K, feet), sol.K, sol.errors


def design(
    case: str = "coupled",
    params: BalanceParams | None = None,
    Q: ArrayLike | None = None,
    R: ArrayLike | None = None,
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


def from_gains(
    K: ArrayLike, params: BalanceParams | None = None, feet: int = 2, case: str = "custom"
) -> Design:
    """A ``Design`` for a gain typed by the user, u = -K x on the common state."""
    params = params or BalanceParams()
    native("coupled", feet)  # checks feet
    gain = check_matrix(
        "K", K, (feet, feet + 2), context=f"(one row per ankle, states {common_states(feet)})"
    )
    with np.errstate(all="ignore"):  # extreme parameters overflow the plant: NaN poles, not stable
        A, B = plant(params, feet)
    states = common_states(feet)
    return Design(case, params, feet, states, gain, states, gain, None, None, analyse(gain, A, B))


# One request's (case, params, feet, Q, R), the weights as given (checked as stacks later).
_Parts = tuple[str, BalanceParams, int, object, object]


def _request_parts(
    case: str = "coupled",
    params: BalanceParams | dict[str, Any] | None = None,
    Q: object = None,
    R: object = None,
    feet: int = 2,
) -> _Parts:
    """(case, params, feet, Q, R) of one request, everything but the weights checked (params
    first, then case and feet); raises ``FootlabError``."""
    p = params if isinstance(params, BalanceParams) else BalanceParams(**(params or {}))
    native(case, feet)
    if case == "robot" and (Q is not None or R is not None):
        raise FootlabError("case 'robot' uses the fixed gains of Eq. 10; Q and R do not apply")
    return case, p, feet, Q, R


def _q_context(case: str, feet: int) -> str:
    return f"for case {case!r} (states {', '.join(native(case, feet).states)})"


def _r_context(case: str, feet: int) -> str:
    m = weight_shapes(case, feet)[1]
    return f"for case {case!r} ({m} input{'s' * (m > 1)})"


@dataclass(frozen=True)
class BatchGroup:
    """The requests of one (case, feet) that passed their checks, solved as one table."""

    rows: list[int]  # index of each table row in the requests
    params: list[BalanceParams]
    Q: np.ndarray | None  # checked native weights [rows, n, n] (None for fixed gains)
    R: np.ndarray | None
    table: DesignTable

    def design(self, j: int) -> Design | DesignError:
        """Row j as a ``Design`` (or the ``DesignError`` of a row LQR could not solve)."""
        t = self.table
        if t.errors[j]:
            return DesignError(t.errors[j])
        c = t.structure
        if c is None or t.poles is None or t.hidden is None or t.stable is None:
            raise ValueError("BatchGroup.design needs an analysed table (design_groups(..., analyse=True))")
        cc = float(c["cross_coupling"][j])
        s = Structure(
            P=float(c["P"][j]),
            D=float(c["D"][j]),
            I1=float(c["I1"][j]),
            I2=float(c["I2"][j]),
            cross_coupling=None if cc != cc else cc,
            symmetric=bool(c["symmetric"][j]),
            poles=t.poles[j],
            hidden=t.hidden[j],
            stability_margin=float(c["stability_margin"][j]),
            spectral_radius=float(c["spectral_radius"][j]),
            stable=bool(t.stable[j]),
        )
        Q = None if self.Q is None else self.Q[j]
        R = None if self.R is None else self.R[j]
        return Design(
            t.case, self.params[j], t.feet, t.states, t.K[j], t.native_states, t.native_K[j], Q, R, s
        )


def design_groups(
    requests: list[dict[str, Any]], analyse: bool = True
) -> tuple[list[FootlabError | None], list[BatchGroup]]:
    """``design_batch``'s work, as columns: per request the ``FootlabError`` its checks raised
    (or None), and per (case, feet) one ``BatchGroup`` of the others, checked as stacks
    (``sim.checks.check_weights``) and solved as one table (analysed unless ``analyse`` is
    False: then ``BatchGroup.design`` is not available, only the gains)."""
    failed: list[FootlabError | None] = [None] * len(requests)
    grouped: dict[tuple[str, int], list[tuple[int, _Parts]]] = {}
    for i, req in enumerate(requests):
        try:
            parts = _request_parts(**req)
        except FootlabError as e:
            failed[i] = e
            continue
        except TypeError as e:  # unknown parameter names
            failed[i] = FootlabError(
                str(e).replace(".__init__()", "").replace("_request_parts()", "design()")
            )
            continue
        grouped.setdefault((parts[0], parts[2]), []).append((i, parts))
    groups = []
    for (case, feet), items in grouped.items():
        Qs = Rs = None
        if case != "robot":
            n, m = weight_shapes(case, feet)
            Qs, q_err = check_weights("Q", [c[3] for _, c in items], n, context=_q_context(case, feet))
            Rs, r_err = check_weights(
                "R", [c[4] for _, c in items], m, pd=True, context=_r_context(case, feet)
            )
            keep = []
            for j, (i, _) in enumerate(items):
                if q_err[j] or r_err[j]:
                    failed[i] = FootlabError(q_err[j] or r_err[j])
                else:
                    keep.append(j)
            if len(keep) < len(items):
                items, Qs, Rs = [items[j] for j in keep], Qs[keep], Rs[keep]
        if not items:
            continue
        ps = [c[1] for _, c in items]
        cols = [np.array([getattr(p, f) for p in ps]) for f in ("ml", "inertia", "g", "ts")]
        table = _solve_rows(case, feet, len(items), cols, Qs, Rs, analyse=analyse)
        groups.append(BatchGroup([i for i, _ in items], ps, Qs, Rs, table))
    return failed, groups


def design_batch(requests: list[dict[str, Any]]) -> list[Design | FootlabError]:
    """Design many requests (dicts of ``design``'s arguments) in as few vectorised solves as
    possible: requests are grouped by (case, feet), the weights of a group are checked as
    stacks and each group is one table (``design_groups``).

    Returns, in order, a ``Design`` or the ``FootlabError`` that request raised (the one
    ``design`` would raise for it alone); one bad request does not fail the others.
    """
    failed, groups = design_groups(requests)
    out: dict[int, Design | FootlabError] = {i: e for i, e in enumerate(failed) if e is not None}
    for g in groups:
        for j, i in enumerate(g.rows):
            out[i] = g.design(j)
    return [out[i] for i in range(len(requests))]  # each request failed or is a group's row


# --- many designs of one case, as columns ------------------------------------------------

TABLE_CHUNK = 16_384  # rows solved and analysed at a time: bounds the memory of a large table
STRUCTURE_FIELDS = (
    "P",
    "D",
    "I1",
    "I2",
    "cross_coupling",
    "symmetric",
    "stability_margin",
    "spectral_radius",
)


@dataclass(frozen=True)
class DesignTable:
    """Designs of one case as columns: row i of every array is design i.

    A row that cannot be solved has NaN gains, no poles (NaN) and its reason in ``errors``.
    Without analysis (``design_table(..., analyse=False)``) ``poles``, ``hidden``,
    ``stable`` and ``structure`` are None.
    """

    case: str
    feet: int
    states: list[str]  # common state names
    native_states: list[str]
    K: np.ndarray  # [N, feet, feet + 2] on the common state, u = -K x (N m per state unit)
    native_K: np.ndarray  # [N, m, n] as the paper states the case
    errors: list[str | None]  # why row i has no design, or None
    poles: np.ndarray | None = None  # [N, feet + 2] complex, all closed-loop eigenvalues
    hidden: np.ndarray | None = None  # [N, feet + 2] bool, as Structure.hidden
    stable: np.ndarray | None = None  # [N] bool
    structure: dict[str, np.ndarray] | None = None  # STRUCTURE_FIELDS -> [N] (cross_coupling NaN if I1 = 0)

    def __len__(self) -> int:
        return len(self.errors)


def _rows(name: str, value: object, item_ndim: int) -> np.ndarray:
    """``value`` as a float array with one leading axis of rows (one item: one row)."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise FootlabError(
            f"{name} must be numbers in a rectangular array (nested lists of equal lengths)"
        ) from None
    if a.ndim == item_ndim:
        return a[None]
    if a.ndim != item_ndim + 1:
        what = ("a number", "a vector", "a matrix")[item_ndim]
        raise FootlabError(f"{name} must be {what} or a list of them, one per design; got shape {a.shape}")
    return a


def _is_vector(value: ArrayLike) -> bool:
    try:
        return np.ndim(value) == 1
    except ValueError:  # ragged nesting: _rows refuses it with its message
        return False


def _refuse(name: str, errors: list[str | None], rows: int) -> None:
    """Raise ``FootlabError`` for the first bad row of a column, naming how many are bad."""
    bad = [(k, e) for k, e in enumerate(errors) if e]
    if not bad:
        return
    k, e = bad[0]
    first = e if rows == 1 else f"{name} row {k}: {e}"
    more = f" ({len(bad) - 1} more row{'s' * (len(bad) > 2)} of {name} invalid too)" if len(bad) > 1 else ""
    raise FootlabError(first + more)


def design_table(
    case: str = "coupled",
    *,
    ml: ArrayLike | None = None,
    inertia: ArrayLike | None = None,
    g: ArrayLike | None = None,
    ts: ArrayLike | None = None,
    Q: ArrayLike | None = None,
    R: ArrayLike | None = None,
    Q_diag: ArrayLike | None = None,
    R_diag: ArrayLike | None = None,
    feet: int = 2,
    analyse: bool = True,
    threads: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> DesignTable:
    """Design one case over N rows of parameters and weights, as columns.

    Each column is one value for every row or one per row: ``ml``, ``inertia``, ``g``,
    ``ts`` scalars or [N]; ``Q_diag`` [n] or [N, n]; ``Q`` [n, n] or [N, n, n] (a 1-D ``Q``
    is a diagonal, as in ``design``); ``R``/``R_diag`` likewise with m. N is the longest
    column; a column of any other length than 1 or N is refused, naming the columns. Bad
    input in any row (out of range, non-finite, non-symmetric or indefinite weights) raises
    ``FootlabError`` naming the row; a row LQR cannot solve gets its reason in ``errors``
    and NaN gains, and the others are answered. Each row's answer is the one ``design``
    gives it alone, to the last bit. ``progress(done, N)`` is called after each chunk of
    ``TABLE_CHUNK`` rows (a progress bar).
    """
    nat = native(case, feet)
    n, m = len(nat.states), nat.mix.shape[1]
    defaults = BalanceParams()
    params = {
        k: _rows(k, getattr(defaults, k) if v is None else v, 0)
        for k, v in (("ml", ml), ("inertia", inertia), ("g", g), ("ts", ts))
    }
    weights = {"Q": Q, "R": R, "Q_diag": Q_diag, "R_diag": R_diag}
    for w in ("Q", "R"):
        if weights[w] is not None and weights[f"{w}_diag"] is not None:
            raise FootlabError(f"give {w} or {w}_diag, not both")
        value = weights[w]
        if value is not None and _is_vector(value):  # a diagonal, as design() takes it
            weights[f"{w}_diag"], weights[w] = value, None
    given = {k: v for k, v in weights.items() if v is not None}
    if case == "robot" and given:
        raise FootlabError("case 'robot' uses the fixed gains of Eq. 10; Q and R do not apply")
    cols = {**params, **{k: _rows(k, v, 1 if k.endswith("_diag") else 2) for k, v in given.items()}}
    explicit = {"ml": ml, "inertia": inertia, "g": g, "ts": ts, **given}
    lengths = {k: len(a) for k, a in cols.items() if explicit[k] is not None}
    N = max(lengths.values(), default=1)
    off = {k: v for k, v in lengths.items() if v not in (1, N)}
    if off:
        longest = next(k for k, v in lengths.items() if v == N)
        raise FootlabError(
            "columns of different lengths: "
            + ", ".join(f"{k} has {v} row{'s' * (v != 1)}" for k, v in off.items())
            + f", but {longest} has {N}; each column has one row (for every design) or N = {N}"
        )
    for k, unit in (("ml", "kg m"), ("inertia", "kg m^2"), ("g", "m/s^2"), ("ts", "s")):
        _refuse(k, check_positive_stack(k, cols[k], unit), len(cols[k]))
    too_long: list[str | None] = [None] * len(cols["ts"])
    for row in np.flatnonzero(cols["ts"] > TS_MAX):
        too_long[row] = (
            f"ts must be <= {TS_MAX:g} s for the Euler model of Eq. 3; got {float(cols['ts'][row])}"
        )
    _refuse("ts", too_long, len(cols["ts"]))
    Qs = Rs = None
    if case != "robot":
        checked = {}
        for w, size, pd, ctx in (
            ("Q", n, False, _q_context(case, feet)),
            ("R", m, True, _r_context(case, feet)),
        ):
            form = f"{w}_diag" if f"{w}_diag" in cols else w if w in cols else None
            if form is None:
                checked[w] = np.eye(size)[None]
                continue
            stack, errs = check_weight_stack(w, cols[form], size, diagonal=form != w, pd=pd, context=ctx)
            _refuse(form, errs, len(stack))
            checked[w] = stack
        Qs, Rs = checked["Q"], checked["R"]
    p = [cols[k] for k in ("ml", "inertia", "g", "ts")]
    return _solve_rows(case, feet, N, p, Qs, Rs, analyse=analyse, threads=threads, progress=progress)


def _solve_rows(
    case: str,
    feet: int,
    N: int,
    p: list[np.ndarray],
    Qs: np.ndarray | None,
    Rs: np.ndarray | None,
    *,
    analyse: bool = True,
    threads: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> DesignTable:
    """The ``DesignTable`` of N checked rows: p = [ml, inertia, g, ts] arrays and weight
    stacks Qs, Rs (None for fixed gains), each of 1 row (for all) or N, in chunks."""
    nat = native(case, feet)
    n, m = len(nat.states), nat.mix.shape[1]
    K = np.full((N, feet, feet + 2), np.nan)
    Kn = np.full((N, m, n), np.nan)
    errors: list[str | None] = [None] * N
    out: dict[str, np.ndarray] = {}
    if analyse:
        out = {"poles": np.full((N, feet + 2), np.nan, complex), "hidden": np.zeros((N, feet + 2), bool)}
        out |= {f: np.full(N, np.nan) for f in STRUCTURE_FIELDS}
        out["symmetric"] = np.zeros(N, bool)
        out["stable"] = np.zeros(N, bool)
    for start in range(0, N, TABLE_CHUNK):
        rows = slice(start, min(N, start + TABLE_CHUNK))
        c = rows.stop - start

        def take(a: np.ndarray, c: int = c, rows: slice = rows) -> np.ndarray:  # this chunk of a column
            return np.broadcast_to(a, (c, *a.shape[1:])) if len(a) == 1 else a[rows]

        ml, inertia, g, ts = (take(x) for x in p)
        Kc, Knc, errs = design_arrays(
            case,
            ml,
            inertia,
            g,
            ts,
            Q=None if Qs is None else take(Qs),
            R=None if Rs is None else take(Rs),
            feet=feet,
            threads=threads,
        )
        K[rows], Kn[rows] = Kc, Knc
        if any(errs):
            errors[rows] = [f"case {case!r}: {e}" if e else None for e in errs]
        if analyse:
            solved = np.flatnonzero([not e for e in errs]) if any(errs) else np.arange(c)
            if solved.size:
                with np.errstate(all="ignore"):
                    A, B = integrator_plant(ml[solved], inertia[solved], g[solved], ts[solved], np.eye(feet))
                for f, col in analyse_columns(Kc[solved], A, B).items():
                    out[f][start + solved] = col
        if progress is not None:
            progress(rows.stop, N)
    if not analyse:
        return DesignTable(case, feet, common_states(feet), nat.states, K, Kn, errors)
    return DesignTable(
        case,
        feet,
        common_states(feet),
        nat.states,
        K,
        Kn,
        errors,
        poles=out["poles"],
        hidden=out["hidden"],
        stable=out["stable"],
        structure={f: out[f] for f in STRUCTURE_FIELDS},
    )
