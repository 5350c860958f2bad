"""The paper, claim by claim: what it says, what footlab computes, and whether they agree.

Pure numerics (no file I/O, no plotting): ``server/report.py`` turns these into figures,
``report.md``/``report.html`` and ``results.json``.

Each ``claim_*`` function returns a frozen ``Claim``: where in the paper, the claim in one
line, the numbers computed (with units), the verdict and the reading used. Verdicts are
computed from those numbers against the tolerance stated in the claim, never fixed:

- ``reproduced``: the numbers agree with the paper within the stated tolerance;
- ``differs``: they do not (the numbers say by how much);
- ``ill-posed as printed``: the text as printed cannot be computed (dimensionally wrong,
  no LQR solution, ...); ``reading`` says what was computed instead and
  ``reading_verdict`` how that reading fares.

References ("golden values") are the paper's printed numbers, closed forms derived in the
notes, and independent solvers (scipy's Riccati solvers), never footlab's own earlier output.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from footlab.sim.design import K_PAPER, K_ROBOT, design, design_arrays
from footlab.sim.linear_sim import DEFAULT_OFFSETS, Push, simulate
from footlab.sim.lqr import diagnose, dlqr
from footlab.sim.metrics import Run
from footlab.sim.model import integrator_plant, plant
from footlab.sim.params import BalanceParams
from footlab.sim.structure import analyse

REPRODUCED, DIFFERS, ILL_POSED = "reproduced", "differs", "ill-posed as printed"
VERDICTS = (REPRODUCED, DIFFERS, ILL_POSED)
CASE_NAMES = {"sum": "Case 1", "difference": "Case 2", "independent": "Case 3", "coupled": "Case 4"}
FOUR_CASES = tuple(CASE_NAMES)
MUCH_LESS = 10.0  # "|I1| << |I2|": at least a factor of 10
REASONABLE_TS = 0.01  # s; a "reasonable" control period: 100 Hz or faster
RUN_SECONDS = 10.0  # s, length of the Fig. 2 / Fig. 3 runs


@dataclass(frozen=True)
class Number:
    """One computed quantity."""

    name: str
    value: float | list
    unit: str = ""
    note: str = ""

    def to_dict(self) -> dict:
        return {"name": self.name, "value": _plain(self.value), "unit": self.unit, "note": self.note}


@dataclass(frozen=True)
class Claim:
    """One claim of the paper and what footlab found."""

    id: str
    where: str  # section / equation
    claim: str  # the claim in one line
    numbers: tuple[Number, ...]
    verdict: str  # one of VERDICTS
    tolerance: str  # what "agrees" meant
    reading: str = ""  # the reading of the paper used, where it is ambiguous or wrong
    reading_verdict: str | None = None  # verdict under the reading, if the printed text is ill-posed
    notes: str = ""

    def __post_init__(self) -> None:
        if self.verdict not in VERDICTS or self.reading_verdict not in (None, *VERDICTS):
            raise ValueError(f"claim {self.id}: verdict must be one of {VERDICTS}; got {self.verdict!r}")

    def number(self, name: str):
        for n in self.numbers:
            if n.name == name:
                return n.value
        raise KeyError(f"claim {self.id} has no number {name!r}; it has {[n.name for n in self.numbers]}")

    def to_dict(self) -> dict:
        return {
            "id": self.id,
            "where": self.where,
            "claim": self.claim,
            "verdict": self.verdict,
            "tolerance": self.tolerance,
            "reading": self.reading,
            "reading_verdict": self.reading_verdict,
            "notes": self.notes,
            "numbers": [n.to_dict() for n in self.numbers],
        }


def _plain(v):
    """JSON-ready: arrays to lists, numpy scalars to Python, non-finite floats to None."""
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, (np.floating, np.integer)):
        v = v.item()
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _v(ok: bool) -> str:
    return REPRODUCED if ok else DIFFERS


def _n(name, value, unit="", note="") -> Number:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, (np.floating, np.integer, np.bool_)):
        value = value.item()
    return Number(name, value, unit, note)


def _p(params: BalanceParams | None) -> BalanceParams:
    return params or BalanceParams()


def _omega(p: BalanceParams) -> float:
    """Rate of fall of the upright pendulum, sqrt(m g l / I), 1/s."""
    return math.sqrt(p.ml * p.g / p.inertia)


# -- Eq. 4 and Eq. 9 ----------------------------------------------------------------------


def _coupled_with_b(p: BalanceParams, b: float) -> np.ndarray:
    """Eq. 9's design (Q = R = I) with row 2 of B set to ``b`` (the readings of Eq. 4)."""
    A, B = plant(p)
    B = B.copy()
    B[1, :] = b
    return dlqr(A, B, np.eye(4), np.eye(2))[0]


def claim_eq4_input_row(params: BalanceParams | None = None) -> Claim:
    p = _p(params)
    l = p.length
    readings = {"ts/l (as printed)": p.ts / l, "ts/(ml)": p.ts / p.ml, "ts": p.ts, "ts/I": p.ts / p.inertia}
    P = {k: float(_coupled_with_b(p, b)[0, 0]) for k, b in readings.items()}
    printed_ok = abs(P["ts/l (as printed)"] - 468) <= 0.5
    reading_ok = abs(P["ts/I"] - 468) <= 0.5
    return Claim(
        "eq4_input_row",
        "Sec. II, Eq. 4",
        "Row 2 of B is (1/l)·ts for both ankle torques.",
        tuple(_n(f"P with B row 2 = {k}", v, "N m/rad") for k, v in P.items())
        + (_n("P of Eq. 9", 468, "N m/rad"),),
        ILL_POSED if not printed_ok else REPRODUCED,
        "P within ±0.5 N m/rad of Eq. 9's printed 468 (its rounding)",
        reading="row 2 = ts/I, the Euler step of I θ̈ = m g l θ + Σ τ_i",
        reading_verdict=_v(reading_ok),
        notes="(1/l)·ts is dimensionally a force per unit torque, not an angular acceleration, and with "
        "Q = R = I it gives P far from Eq. 9; ts/I reproduces Eq. 9 (claim eq9_gains). "
        f"l = I/(m l) = {l:.3f} m is the point-mass reading.",
    )


def claim_eq9_gains(params: BalanceParams | None = None) -> Claim:
    p = _p(params)
    d = design("coupled", p)
    K = d.K
    A, B = plant(p)
    X = sla.solve_discrete_are(A, B, np.eye(4), np.eye(2))
    K_sp = np.linalg.solve(np.eye(2) + B.T @ X @ B, B.T @ X @ A)
    half = np.array([0.5, 0.5, 0.0005, 0.0005])  # half a unit in the last printed digit
    err = np.abs(K - K_PAPER)
    ok = bool(np.all(err <= half))
    return Claim(
        "eq9_gains",
        "Sec. III case 4, Eq. 9",
        "With Table I, ts = 1 ms and Q = R = I, the LQR gains are [[468 185 0.001 -0.998], [468 185 -0.998 0.001]].",
        (
            _n("K (footlab)", K, "N m/rad, N m s/rad, 1/s, 1/s"),
            _n("K (scipy solve_discrete_are)", K_sp, "N m/rad, N m s/rad, 1/s, 1/s"),
            _n("|K - K_paper|", err, "as K"),
            _n("printed rounding (half a last digit)", half, "as K"),
            _n("max |K_footlab - K_scipy|", float(np.abs(K - K_sp).max()), "as K"),
        ),
        _v(ok),
        "every entry within half a unit of its last printed digit (±0.5 for P, D; ±0.0005 for I1, I2)",
        reading="Eq. 4 with row 2 = ts/I (claim eq4_input_row); u = -K x",
    )


# -- Eq. 5 and the size of I1 ---------------------------------------------------------------


def claim_eq5_structure(params: BalanceParams | None = None) -> Claim:
    p = _p(params)
    K = design("coupled", p).K
    scale = float(np.abs(K).max())
    asym = max(float(np.abs(K[0, :2] - K[1, :2]).max()), abs(K[0, 2] - K[1, 3]), abs(K[0, 3] - K[1, 2]))
    # Symmetric weights in general (not only identity): the rows stay permutations.
    rng = np.random.default_rng(5)
    worst = 0.0
    for _ in range(8):
        q = 10 ** rng.uniform(-1, 1, 3)
        r = 10 ** rng.uniform(-1, 1)
        Kr = design("coupled", p, Q=[q[0], q[1], q[2], q[2]], R=[r, r]).K
        a = max(
            float(np.abs(Kr[0, :2] - Kr[1, :2]).max()), abs(Kr[0, 2] - Kr[1, 3]), abs(Kr[0, 3] - Kr[1, 2])
        )
        worst = max(worst, a / float(np.abs(Kr).max()))
    I1, I2 = float(K[0, 2]), float(K[0, 3])
    ok = asym / scale <= 1e-9 and worst <= 1e-9
    return Claim(
        "eq5_structure",
        "Sec. II, Eq. 5",
        "The LQR gain has the form [[P D I1 I2], [P D I2 I1]]: the two rows are mirror images.",
        (
            _n("max mirror asymmetry / max|K| (Q = R = I)", asym / scale, ""),
            _n("max mirror asymmetry / max|K| (8 random symmetric Q, R)", worst, ""),
            _n("I1", I1, "1/s"),
            _n("I2", I2, "1/s"),
        ),
        _v(ok),
        "rows equal up to the swap of the integrator columns to 1e-9 relative",
        notes="The symmetry is a consequence of weights that treat both ankles alike; a Q that weights "
        "one integrator more breaks it. Sign pattern with u = -K x: I2 < 0 < I1.",
    )


def _ct_coupled(p: BalanceParams, q: float = 1.0, r: float = 1.0) -> np.ndarray:
    """Continuous-time LQR of the same model (the limit ts -> 0), by scipy."""
    A = np.zeros((4, 4))
    A[0, 1], A[1, 0] = 1.0, p.ml * p.g / p.inertia
    B = np.array([[0, 0], [1 / p.inertia, 1 / p.inertia], [1, 0], [0, 1]], float)
    Q, R = np.diag([1, 1, q, q]), r * np.eye(2)
    X = sla.solve_continuous_are(A, B, Q, R)
    return np.linalg.solve(R, B.T @ X)


@dataclass(frozen=True)
class Sweep:
    """|I2|/|I1| of the coupled design against ts and against the weights (Q = R = I otherwise)."""

    ts: np.ndarray  # s
    ratio_ts: np.ndarray  # |I2|/|I1|
    I1_ts: np.ndarray  # 1/s
    I2_ts: np.ndarray  # 1/s
    asymptote_ts: np.ndarray  # 2 / (omega ts)
    q_over_r: np.ndarray  # integrator weight / input weight (Q = diag(1, 1, q, q), R = r I)
    ratio_qr: np.ndarray
    rho: np.ndarray  # weight on the summed integrator / weight on the differenced one
    ratio_rho: np.ndarray
    omega: float  # 1/s

    def to_dict(self) -> dict:
        return {k: _plain(v) for k, v in self.__dict__.items()}


def _cols(p: BalanceParams, n: int) -> tuple[np.ndarray, ...]:
    return tuple(np.full(n, v) for v in (p.ml, p.inertia, p.g, p.ts))


def sweep(params: BalanceParams | None = None, n: int = 49) -> Sweep:
    """The cross-coupling ratio over ts (0.1 ms..100 ms) and the weights, vectorised."""
    p = _p(params)
    ts = np.logspace(-4, -1, n)
    K, _, err = design_arrays("coupled", p.ml, p.inertia, p.g, ts)
    if any(err):
        raise RuntimeError(f"ts sweep: {next(e for e in err if e)}")
    I1, I2 = K[:, 0, 2], K[:, 0, 3]
    # Integrator weight q against input weight r: only q/r can matter for the ratio if the
    # pendulum weights are scaled too; here they stay 1, so q and r are swept separately and
    # reported against q/r (each q/r from several (q, r) pairs).
    qs = np.logspace(-2, 2, 9)
    rs = np.logspace(-2, 2, 5)
    qq, rr = (a.ravel() for a in np.meshgrid(qs, rs))
    Q = np.zeros((qq.size, 4, 4))
    Q[:, 0, 0] = Q[:, 1, 1] = 1.0
    Q[:, 2, 2] = Q[:, 3, 3] = qq
    R = rr[:, None, None] * np.eye(2)
    Kq, _, err = design_arrays("coupled", *_cols(p, qq.size), Q=Q, R=R)
    ratio_qr = np.abs(Kq[:, 0, 3] / Kq[:, 0, 2])
    # Unequal weights on the summed and the differenced integrator: Q_int = q_s S + q_d D,
    # S and D the projectors onto (1, 1)/sqrt2 and (1, -1)/sqrt2 (rho = q_s / q_d, q_s q_d = 1).
    rho = np.logspace(-2, 2, n)
    S = np.full((2, 2), 0.5)
    Dm = np.array([[0.5, -0.5], [-0.5, 0.5]])
    Qr = np.zeros((n, 4, 4))
    Qr[:, 0, 0] = Qr[:, 1, 1] = 1.0
    Qr[:, 2:, 2:] = np.sqrt(rho)[:, None, None] * S + (1 / np.sqrt(rho))[:, None, None] * Dm
    Kr, _, err = design_arrays("coupled", *_cols(p, n), Q=Qr)
    om = _omega(p)
    return Sweep(
        ts=ts,
        ratio_ts=np.abs(I2 / I1),
        I1_ts=I1,
        I2_ts=I2,
        asymptote_ts=2 / (om * ts),
        q_over_r=qq / rr,
        ratio_qr=ratio_qr,
        rho=rho,
        ratio_rho=np.abs(Kr[:, 0, 3] / Kr[:, 0, 2]),
        omega=om,
    )


def claim_i1_much_less_than_i2(params: BalanceParams | None = None, sw: Sweep | None = None) -> Claim:
    p = _p(params)
    sw = sw or sweep(p)
    reasonable = sw.ts <= REASONABLE_TS * (1 + 1e-9)
    min_ratio = float(sw.ratio_ts[reasonable].min())
    below = sw.ts[sw.ratio_ts < MUCH_LESS]
    Kc = _ct_coupled(p)
    fit = np.abs(sw.ratio_ts / sw.asymptote_ts - 1)
    at_ts = float(np.abs(design("coupled", p).K[0, 3] / design("coupled", p).K[0, 2]))
    ok = min_ratio >= MUCH_LESS
    return Claim(
        "i1_much_less_than_i2",
        "Sec. II, after Eq. 5",
        "Given a reasonable time step, the LQR solution has |I1| << |I2|.",
        (
            _n("|I2|/|I1| at Table I's ts = 1 ms", at_ts, ""),
            _n(f"min |I2|/|I1| over 0.1 ms <= ts <= {REASONABLE_TS * 1e3:g} ms", min_ratio, ""),
            _n(
                f"smallest ts swept with |I2|/|I1| < {MUCH_LESS:g}",
                float(below.min()) if below.size else None,
                "s",
                "ts swept 0.1 ms .. 100 ms, log-spaced",
            ),
            _n("continuous-time LQR (scipy): I1", float(Kc[0, 2]), "1/s", "the limit ts -> 0"),
            _n("continuous-time LQR (scipy): I2", float(Kc[0, 3]), "1/s"),
            _n(
                "max |ratio / (2/(omega ts)) - 1| for ts <= 10 ms",
                float(fit[reasonable].max()),
                "",
                "omega = sqrt(m g l / I)",
            ),
            _n(
                "min / max |I2|/|I1| over Q = diag(1,1,q,q), R = r I (q, r in 0.01..100)",
                [float(sw.ratio_qr.min()), float(sw.ratio_qr.max())],
                "",
            ),
            _n(
                "|I2|/|I1| with sum/difference weight ratio rho = 0.01, 1, 100",
                [float(np.interp(np.log(x), np.log(sw.rho), sw.ratio_rho)) for x in (0.01, 1.0, 100.0)],
                "",
            ),
        ),
        _v(ok),
        f"'<<' read as a factor of at least {MUCH_LESS:g}; 'reasonable' read as ts <= {REASONABLE_TS * 1e3:g} ms",
        notes="In continuous time the LQR gives I1 = 0 exactly (scipy, to rounding): each ankle's integral "
        "action comes entirely from the other ankle's integrator. The discrete I1 is a sampling effect, "
        "|I2|/|I1| ≈ 2/(omega ts). The ratio does not depend on the size of the integrator or input "
        "weights, only on weighting the summed and the differenced integrator alike: with unequal weights "
        "(rho != 1) it collapses (sweep figure).",
    )


# -- Eqs. 6-8 ------------------------------------------------------------------------------


def claim_eq6_eq7(params: BalanceParams | None = None) -> Claim:
    p = _p(params)
    d = design("coupled", p)
    I1, I2 = float(d.K[0, 2]), float(d.K[0, 3])
    x0 = [0.01, -0.02, 0.3, -0.2]
    run = simulate(d, p, offsets=(0.0, 0.0), x0=x0, duration=2.0)
    diff = run.integrators[:, 0] - run.integrators[:, 1]
    scale = float(np.abs(diff).max())
    r6 = float(np.abs(diff[1:] - diff[:-1] * (1 + p.ts * (I2 - I1))).max()) / scale
    du = run.tau[:, 0] - run.tau[:, 1]
    r7 = float(np.abs(du - diff * (I2 - I1)).max()) / (scale * abs(I2 - I1))
    pole = 1 + p.ts * (I2 - I1)
    poles = design("coupled", p).structure.poles
    pole_err = float(np.min(np.abs(poles - pole)))
    # With the paper's miscalibration the same recursion picks up ts (d1 - d2) per step.
    run_d = simulate(d, p, x0=x0, duration=2.0)
    diff_d = run_d.integrators[:, 0] - run_d.integrators[:, 1]
    extra = diff_d[1:] - diff_d[:-1] * pole
    dd = DEFAULT_OFFSETS[0] - DEFAULT_OFFSETS[1]
    ok = r6 <= 1e-9 and r7 <= 1e-9 and pole_err <= 1e-12 and -2 < p.ts * (I2 - I1) < 0
    return Claim(
        "eq6_eq7",
        "Sec. II, Eqs. 6-7",
        "(a1-a2)' = (a1-a2)(1 + ts(I2-I1)) and u1-u2 = (a1-a2)(I2-I1); the difference decays iff -2 < ts(I2-I1) < 0.",
        (
            _n("max residual of Eq. 6 / max|a1-a2| (closed loop, no offsets)", r6, ""),
            _n("max residual of Eq. 7 / (max|a1-a2| |I2-I1|)", r7, ""),
            _n("ts (I2 - I1) of Eq. 9's design", p.ts * (I2 - I1), ""),
            _n("distance of 1 + ts(I2-I1) to the nearest closed-loop pole", pole_err, ""),
            _n(
                "Eq. 6 residual per step with offsets (0, -0.5) N m",
                float(np.median(extra)),
                "N m s",
                f"= ts (d1 - d2) = {p.ts * dd:g}",
            ),
        ),
        _v(ok),
        "residuals below 1e-9 relative; 1 + ts(I2 - I1) an eigenvalue of A - BK to 1e-12",
        reading="u = -K x with K of Eq. 5; applied torque = command (no offsets), as the equations assume",
        notes="With a miscalibration d the difference recursion is affine: (a1-a2)' = (a1-a2)(1+ts(I2-I1)) + "
        "ts(d1-d2), so a1-a2 settles at (d1-d2)/(I1-I2) rather than 0, while u1-u2 + d1-d2, the applied "
        "torque difference, goes to 0.",
    )


def _sum_mode_poles(K: np.ndarray, p: BalanceParams) -> np.ndarray:
    """Closed-loop poles of Eq. 5's K other than the difference mode 1 + ts(I2 - I1)."""
    A, B = plant(p)
    Acl = A - B @ K
    # (θ, θ̇, a1 + a2) is invariant for a mirror-symmetric K: restrict to it.
    T = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0.5, 0.5]])  # x from z on a1 = a2
    S = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1]], float)  # z from x
    return np.linalg.eigvals(S @ Acl @ T.T)


def _single_loop(p: BalanceParams, Ku, b_int: float) -> np.ndarray:
    """Poles of the single-actuator loop: pendulum + one integrator (step b_int per N m)."""
    A, B = integrator_plant(p.ml, p.inertia, p.g, p.ts, np.ones((1, 1)))
    B = B.copy()
    B[2, 0] = b_int
    return np.linalg.eigvals(A - B @ np.atleast_2d(Ku))


def _match(a: np.ndarray, b: np.ndarray) -> float:
    """Max distance between two pole sets (matched greedily)."""
    b = list(b)
    worst = 0.0
    for z in a:
        j = int(np.argmin([abs(z - w) for w in b]))
        worst = max(worst, abs(z - b.pop(j)))
    return worst


def claim_eq8_single_actuator(params: BalanceParams | None = None) -> Claim:
    p = _p(params)
    K = design("coupled", p).K
    P, D, I1, I2 = (float(v) for v in K[0])
    sum_poles = _sum_mode_poles(K, p)
    # Reading (a): state (θ, θ̇, a) with a = a1 = a2 per ankle, one actuator giving the total torque.
    err_a = _match(sum_poles, _single_loop(p, [2 * P, 2 * D, 2 * (I1 + I2)], p.ts / 2))
    # Reading (b): case 1's plant, whose integrator accumulates the total torque.
    err_b = _match(sum_poles, _single_loop(p, [2 * P, 2 * D, I1 + I2], p.ts))
    err_c = _match(sum_poles, _single_loop(p, [2 * P, 2 * D, 2 * (I1 + I2)], p.ts))
    # "K_u is unstable because I1 + I2 > 0": det(I - A_u + B_u K_u) = -(m g l / I) ts^2 b_int k_i
    # for any P, D (derived in the notes); negative => a real pole > 1.
    w2 = p.ml * p.g / p.inertia
    flips = {"I2 -> +|I2|": (I1, abs(I2)), "I1 <-> I2": (I2, I1)}
    flip_rad = {}
    for name, (j1, j2) in flips.items():
        Kf = np.array([[P, D, j1, j2], [P, D, j2, j1]])
        flip_rad[name] = analyse(Kf, *plant(p)).spectral_radius
    ku = 0.5  # a positive integral gain
    A, B = integrator_plant(p.ml, p.inertia, p.g, p.ts, np.ones((1, 1)))
    pk = float(np.linalg.det(np.eye(3) - A + B @ np.array([[2 * P, 2 * D, ku]])))
    pk_closed = -w2 * p.ts**3 * ku
    grow = max(abs(_single_loop(p, [2 * P, 2 * D, ku], p.ts)))
    ok_form = err_a <= 1e-9 or err_b <= 1e-9
    ok_unstable = (
        grow > 1 and abs(pk - pk_closed) <= 1e-6 * abs(pk_closed) and all(v > 1 for v in flip_rad.values())
    )
    return Claim(
        "eq8_single_actuator",
        "Sec. II, Eq. 8",
        "With a1 = a2 the system behaves as one actuator with K_u = 2(P D (I1+I2)), unstable if I1 + I2 > 0.",
        (
            _n("pole mismatch: K_u = 2(P, D, I1+I2) on per-ankle integrator a = a1 = a2", err_a, ""),
            _n("pole mismatch: K_u = (2P, 2D, I1+I2) on case 1's summed-torque integrator", err_b, ""),
            _n("pole mismatch: K_u = 2(P, D, I1+I2) on case 1's summed-torque integrator", err_c, ""),
            _n("det(I - A_u + B_u K_u) at k_i = +0.5, computed", pk, ""),
            _n("det(I - A_u + B_u K_u) closed form -(mgl/I) ts^3 k_i", pk_closed, ""),
            _n("largest |pole| of K_u with k_i = +0.5", float(grow), ""),
            _n("largest |pole| of Eq. 9 with I2 -> +|I2| (I1 + I2 > 0)", flip_rad["I2 -> +|I2|"], ""),
            _n("largest |pole| of Eq. 9 with I1 and I2 swapped (I2 - I1 > 0)", flip_rad["I1 <-> I2"], ""),
        ),
        _v(ok_form and ok_unstable),
        "pole sets equal to 1e-9; the closed form of det(I - A_u + B_u K_u) to 1e-6 relative",
        reading="Eq. 8 holds as printed if the single actuator's integrator is the per-ankle a = a1 = a2 (which "
        "accumulates half the total torque); on case 1's plant, whose integrator accumulates the total "
        "torque, the equivalent gain is (2P, 2D, I1 + I2)",
        notes="For the pendulum with one integrator, det(I - A_u + B_u K_u) = -(m g l / I) ts^2 b k_i "
        "whatever P and D (b the integrator's step per N m): the characteristic polynomial is negative at "
        "z = 1 and tends to +inf, so a positive integral gain always leaves a real pole above 1. "
        "The factor 2 on I1 + I2 does not change the sign, so the conclusion holds under either reading.",
    )


def _grid_stability(p: BalanceParams, P: float, D: float, lim: float = 3.0, n: int = 121):
    I1, I2 = np.meshgrid(np.linspace(-lim, lim, n), np.linspace(-lim, lim, n))
    I1, I2 = I1.ravel(), I2.ravel()
    K = np.zeros((I1.size, 2, 4))
    K[:, :, 0], K[:, :, 1] = P, D
    K[:, 0, 2], K[:, 0, 3], K[:, 1, 2], K[:, 1, 3] = I1, I2, I2, I1
    A, B = plant(p)
    rad = np.abs(np.linalg.eigvals(A[None] - B[None] @ K)).max(axis=1)
    return I1, I2, rad < 1 - 1e-9  # strictly: the lines I1 = I2, I1 = -I2 put a pole at z = 1


def claim_eq8_printed_step(params: BalanceParams | None = None) -> Claim:
    p = _p(params)
    K = design("coupled", p).K
    P, D = float(K[0, 0]), float(K[0, 1])
    # The printed step: "if I2 > I1 then the behaviour when a1 = a2 will be unstable".
    j1, j2 = -1.0, 0.5  # I2 > I1, I2 >= 0
    Kc = np.array([[P, D, j1, j2], [P, D, j2, j1]])
    sum_rad = float(np.abs(_sum_mode_poles(Kc, p)).max())
    I1, I2, st = _grid_stability(p, P, D)
    A, B = plant(p)
    sums = []
    for a, b in zip(I1[I2 > I1], I2[I2 > I1], strict=True):
        Kg = np.array([[P, D, a, b], [P, D, b, a]])
        sums.append(float(np.abs(_sum_mode_poles(Kg, p)).max()) < 1 - 1e-9)
    frac = float(np.mean(sums))
    ok = sum_rad > 1 and frac == 0.0
    return Claim(
        "eq8_printed_step",
        "Sec. II, text before Eq. 8",
        "'If I2 > I1 then the behavior of the system when a1 = a2 will be unstable.'",
        (
            _n("counterexample I1, I2", [j1, j2], "1/s", "I2 > I1 and I2 >= 0, P and D of Eq. 9"),
            _n("its largest |pole| on a1 = a2 (sum mode)", sum_rad, ""),
            _n(
                "fraction of grid points with I2 > I1 whose sum mode is stable",
                frac,
                "",
                "I1, I2 in [-3, 3] 1/s, 121 x 121",
            ),
        ),
        _v(ok),
        "the statement holds if every (I1, I2) with I2 > I1 has an unstable a1 = a2 mode",
        reading="the step the argument needs is 'if I1 > I2 (>= 0)': that is what Eq. 6 demands for "
        "|a1 - a2| to decrease, and then I1 + I2 > 0 makes K_u unstable (claim eq8_conclusion)",
        notes="As printed the step is false: the a1 = a2 behaviour depends on I1 + I2 only, and I2 > I1 "
        "with I1 + I2 < 0 is stable there (it is the a1 - a2 mode that then grows).",
    )


def claim_eq8_conclusion(params: BalanceParams | None = None) -> Claim:
    p = _p(params)
    K = design("coupled", p).K
    P, D = float(K[0, 0]), float(K[0, 1])
    I1, I2, st = _grid_stability(p, P, D)
    n_stable = int(st.sum())
    n_nonneg = int((st & (I2 >= 0)).sum())
    n_viol = int((st & ~(I2 < -np.abs(I1))).sum())
    ratio_min = float(np.min(np.abs(I2[st]) / np.maximum(np.abs(I1[st]), 1e-300)))
    ok = n_stable > 0 and n_nonneg == 0 and n_viol == 0
    return Claim(
        "eq8_conclusion",
        "Sec. II, after Eq. 8",
        "To be stable and equalise the torques, I2 must be negative and larger in magnitude than I1.",
        (
            _n(
                "stable (I1, I2) grid points",
                n_stable,
                "",
                "I1, I2 in [-3, 3] 1/s, 121 x 121, P and D of Eq. 9; stable: largest |pole| < 1 - 1e-9",
            ),
            _n("stable points with I2 >= 0", n_nonneg, ""),
            _n("stable points violating I2 < -|I1|", n_viol, ""),
            _n("min |I2|/|I1| over stable points", ratio_min, ""),
        ),
        _v(ok),
        "no stable grid point outside I2 < -|I1|",
        notes="Stability needs I1 > I2 (the a1 - a2 mode, Eq. 6) and I1 + I2 < 0 (the a1 = a2 mode, Eq. 8): "
        "together I2 < -|I1|. This gives |I2| > |I1|, not |I2| >> |I1|: the size of the ratio comes from "
        "LQR (claim i1_much_less_than_i2), not from this argument.",
    )


# -- Section III: the four cases on the linear model -------------------------------------------


def linear_runs(params: BalanceParams | None = None, duration: float = RUN_SECONDS) -> dict[str, Run]:
    """Fig. 2: the four cases on the linear model, right ankle offset -0.5 N m."""
    p = _p(params)
    return {c: simulate(design(c, p), p, duration=duration) for c in FOUR_CASES}


def _runs(runs, p):
    return runs if runs is not None else linear_runs(p)


def claim_case1(params: BalanceParams | None = None, runs: dict[str, Run] | None = None) -> Claim:
    p = _p(params)
    r = _runs(runs, p)["sum"]
    F = p.foot_load()
    dL, dR = DEFAULT_OFFSETS
    want = -(dL - dR) / F  # the summed integrator zeroes τL + τR; τL - τR = dL - dR
    gap = float(r.cop[-1, 0] - r.cop[-1, 1])
    joint = float(r.cop_joint[-1])
    ok = abs(gap - want) <= 1e-3 * abs(want) and abs(joint) <= 1e-6
    return Claim(
        "case1_sum",
        "Sec. III, case 1; Fig. 2 top left",
        "Integrating the summed torque: the joint CoP goes to zero but the feet keep a steady CoP offset.",
        (
            _n("final joint CoP", joint * 1e3, "mm"),
            _n("final CoP_left - CoP_right", gap * 1e3, "mm"),
            _n("closed form -(d_L - d_R) / (m g / 2)", want * 1e3, "mm"),
            _n("final theta", float(r.theta[-1]), "rad"),
        ),
        _v(ok),
        "CoP difference within 0.1% of the closed form after 10 s; |joint CoP| < 1 µm",
        reading="point-mass body: m = (ml)^2/I, each foot carries m g / 2; CoP = -τ / load",
    )


def claim_case2(params: BalanceParams | None = None, runs: dict[str, Run] | None = None) -> Claim:
    p = _p(params)
    r = _runs(runs, p)["difference"]
    d = design("difference", p)
    P = float(d.K[0, 0])
    mgl = p.ml * p.g
    dsum = sum(DEFAULT_OFFSETS)
    th = dsum / (2 * P - mgl)  # equilibrium: m g l θ + τL + τR = 0, τL + τR = -2Pθ + dL + dR
    joint_want = p.length * th
    joint = float(r.cop_joint[-1])
    dtau = float(r.tau[-1, 0] - r.tau[-1, 1])
    ok = (
        abs(float(r.theta[-1]) - th) <= 1e-3 * abs(th)
        and abs(joint - joint_want) <= 1e-3 * abs(joint_want)
        and abs(dtau) <= 1e-6
        and d.structure.stable
    )
    return Claim(
        "case2_difference",
        "Sec. III, case 2; Fig. 2 bottom left",
        "Integrating the torque difference: stable, torques equalised, but a steady offset of the joint CoP.",
        (
            _n("final tau_left - tau_right", dtau, "N m"),
            _n("final theta", float(r.theta[-1]), "rad"),
            _n("closed form theta = (d_L + d_R) / (2P - m g l)", th, "rad"),
            _n("final joint CoP", joint * 1e3, "mm"),
            _n("closed form joint CoP = l theta", joint_want * 1e3, "mm"),
            _n("largest |pole| of the modes that are seen", d.structure.stability_margin, ""),
        ),
        _v(ok),
        "final θ and joint CoP within 0.1% of the closed forms; |τL - τR| < 1e-6 N m; stable",
        notes="Its a1 + a2 integrator mode is at z = 1 but reaches no torque (README 'Hidden modes'). The "
        "claim that sum and difference are 'the only possible symmetric linear PID designs' with one "
        "integrator follows from symmetry: the integrated combination of (u1, u2) must map to ± itself "
        "under the swap of the feet.",
    )


def claim_case3(params: BalanceParams | None = None, runs: dict[str, Run] | None = None) -> Claim:
    p = _p(params)
    r = _runs(runs, p)["independent"]
    d = design("independent", p)
    k = float(d.native_K[0, 2])
    z = 1 - p.ts * k  # the difference mode of two independent integrators
    diff = r.tau[:, 0] - r.tau[:, 1]
    i1, i2 = int(round(1.0 / p.ts)), int(round(2.0 / p.ts))
    z_meas = float((diff[i2] / diff[i1]) ** (1 / (i2 - i1)))
    F = p.foot_load()
    ddiff = DEFAULT_OFFSETS[0] - DEFAULT_OFFSETS[1]
    t_edge = math.log(F * p.foot_length / abs(ddiff)) / math.log(z) * p.ts
    ev = [e for e in r.events if e["kind"] in ("toe_lift", "heel_lift")]
    t_ev = ev[0]["t"] if ev else None
    k_edge = int(round((t_ev or 0) / p.ts))
    joint_max = float(np.abs(r.cop_joint[: k_edge + 1]).max())
    th_max = float(np.abs(r.theta[: k_edge + 1]).max())
    kinds = {(e["kind"], e["foot"]) for e in ev[:2]}
    opposite = kinds == {("toe_lift", "left"), ("heel_lift", "right")}
    ok = (
        abs(z_meas - z) <= 1e-9
        and t_ev is not None
        and abs(t_ev - t_edge) <= 0.02
        and opposite
        and th_max < 1e-3
        and z > 1
    )
    return Claim(
        "case3_independent",
        "Sec. III, case 3; Fig. 2 top right",
        "Two independent half-mass controllers: joint CoP to zero, body stable, individual CoPs diverge in opposite directions.",
        (
            _n("growth per step of tau_L - tau_R, measured 1-2 s", z_meas, ""),
            _n("closed form 1 - ts k (k = half-body integral gain)", z, "", f"k = {k:.5f} 1/s"),
            _n("first foot-edge event", t_ev, "s"),
            _n("closed form ts ln(F L / |d_L - d_R|) / ln z", t_edge, "s"),
            _n("first two edge events", [f"{e['foot']} {e['kind']}" for e in ev[:2]], ""),
            _n("max |joint CoP| before the edge", joint_max * 1e3, "mm"),
            _n("max |theta| before the edge", th_max, "rad"),
        ),
        _v(ok),
        "growth rate to 1e-9; edge time within 20 ms of the closed form; body within 1 mrad",
        reading="'half the mass': m·l and I both halved, so m g l / I is unchanged and 1/I doubles",
        notes="The left CoP goes behind the ankle (its toe lifts: it rocks back on the heel) and the right "
        "CoP in front (heel lifts: onto the toe), as on the robot (Sec. IV). The joint CoP stays within a "
        "fraction of a mm: the body sees only the summed torque.",
    )


def claim_case4(params: BalanceParams | None = None, runs: dict[str, Run] | None = None) -> Claim:
    p = _p(params)
    rr = _runs(runs, p)
    r = rr["coupled"]
    d = design("coupled", p)
    gap = float(abs(r.cop[-1, 0] - r.cop[-1, 1]))
    gap1 = float(abs(rr["sum"].cop[-1, 0] - rr["sum"].cop[-1, 1]))
    zd = 1 + p.ts * (d.K[0, 3] - d.K[0, 2])
    want = abs(DEFAULT_OFFSETS[0] - DEFAULT_OFFSETS[1]) / p.foot_load() * zd ** (len(r.t) - 1)
    ok = (
        gap <= 0.01 * gap1
        and abs(float(r.theta[-1])) <= 1e-5
        and d.structure.stable
        and abs(float(r.cop_joint[-1])) < 1e-5
    )
    return Claim(
        "case4_coupled",
        "Sec. III, case 4; Fig. 2 bottom right",
        "The cross-coupled dual-integrator design stabilises the body and brings the two CoPs into alignment.",
        (
            _n("final |CoP_left - CoP_right|", gap * 1e6, "µm"),
            _n("case 1's final |CoP_left - CoP_right|, for scale", gap1 * 1e6, "µm"),
            _n("envelope |d_L - d_R| / F (1 + ts(I2 - I1))^n", want * 1e6, "µm", "the slowest mode"),
            _n("final theta", float(r.theta[-1]), "rad"),
            _n("final joint CoP", float(r.cop_joint[-1]) * 1e6, "µm"),
            _n("largest |pole|", d.structure.spectral_radius, ""),
        ),
        _v(ok),
        "after 10 s the CoP gap is < 1% of case 1's, |θ| < 1e-5 rad, all poles inside the unit circle",
    )


def claim_single_integrator(params: BalanceParams | None = None, n: int = 90) -> Claim:
    """Sec. I / III: one integrator state cannot remove the steady-state error."""
    from footlab.sim.lqr import dlqr_batch

    p = _p(params)
    phi = np.linspace(0, np.pi, n, endpoint=False)
    mixes = np.stack([np.cos(phi), np.sin(phi)], 1)[:, None, :]  # integrate cos φ τ1 + sin φ τ2
    A = np.zeros((n, 3, 3))
    B = np.zeros((n, 3, 2))
    for i in range(n):
        A[i], B[i] = integrator_plant(p.ml, p.inertia, p.g, p.ts, mixes[i])
    sol = dlqr_batch(A, B, np.broadcast_to(np.eye(3), (n, 3, 3)), np.broadcast_to(np.eye(2), (n, 2, 2)))
    ok_design = np.array([e is None for e in sol.errors])
    k = sol.K[:, :, 2]  # each ankle's gain on the one integrator
    # Zero error means τ1 = τ2 = 0 and θ = 0 at equilibrium: τ = -k a + d = 0, so d must lie on
    # the line spanned by k. The part of d off that line is what no value of a can cancel.
    offsets = np.array([[0.0, -0.5], [-0.5, 0.0]])
    unit = k / np.linalg.norm(k, axis=1, keepdims=True)
    off_line = np.abs(offsets @ np.stack([-unit[:, 1], unit[:, 0]], 1).T)  # [2 offsets, n mixes]
    worst = off_line.max(axis=0)[ok_design]
    # The two symmetric designs, by simulation: the steady error of cases 1 and 2.
    err = {}
    for c in ("sum", "difference"):
        r = simulate(design(c, p), p, duration=RUN_SECONDS)
        err[c] = float(np.abs(r.tau[-1]).max())
    ok = bool(ok_design.any()) and float(worst.min()) > 1e-3 and min(err.values()) > 1e-3
    return Claim(
        "single_integrator",
        "Sec. I and Sec. III, case 2",
        "No controller with a single integrator state can eliminate the steady-state error.",
        (
            _n(
                "single-integrator mixes designed (cos φ τ1 + sin φ τ2)",
                int(ok_design.sum()),
                "",
                f"of {n}, φ in [0, π)",
            ),
            _n(
                "min over mixes of the uncancellable offset (worst of d = (0, -0.5), (-0.5, 0))",
                float(worst.min()),
                "N m",
            ),
            _n("case 1: largest steady ankle torque after 10 s", err["sum"], "N m"),
            _n("case 2: largest steady ankle torque after 10 s", err["difference"], "N m"),
        ),
        _v(ok),
        "every single-integrator LQR design leaves > 1e-3 N m of some 0.5 N m miscalibration uncancelled",
        reading="'eliminating steady-state error' as both ankle torques (both CoPs) returning to zero for any "
        "miscalibration of either ankle",
        notes="At equilibrium τ = -K_θ θ - k a + d with one scalar a; zero torques and θ = 0 need d = k a, a "
        "line in the plane of offsets. One integrator can cancel one direction of miscalibration, never "
        "both; two integrators (case 4) cancel any.",
    )


# -- Section IV: Eq. 10 -----------------------------------------------------------------------


def claim_eq10_nominal(params: BalanceParams | None = None, mujoco_fall: float | None = None) -> Claim:
    p = _p(params)
    A, B = plant(p)
    s = analyse(K_ROBOT, A, B)
    lo, hi = float(K_ROBOT[0, 1]), 185.0
    for _ in range(40):  # smallest D that stabilises Eq. 10 on the nominal model
        m = (lo + hi) / 2
        K = K_ROBOT.copy()
        K[:, 1] = m
        if analyse(K, A, B).stable:
            hi = m
        else:
            lo = m
    nums = [
        _n("largest |pole| of Eq. 10 on the nominal linear model", s.spectral_radius, ""),
        _n("e-folding time of the growing oscillation", p.ts / math.log(s.spectral_radius), "s"),
        _n("smallest D stabilising Eq. 10's P, I1, I2 on the nominal model", hi, "N m s/rad"),
    ]
    if mujoco_fall is not None:
        nums.append(_n("Eq. 10 on the MuJoCo biped: time of fall", mujoco_fall, "s", "inf: no fall"))
    return Claim(
        "eq10_nominal",
        "Sec. IV, Eq. 10",
        "The robot's case-4 gains (D = 1 instead of 185) balance the robot.",
        tuple(nums),
        _v(s.stable),
        "stable means every closed-loop pole strictly inside the unit circle",
        notes="The paper itself says the gains were scaled 'possibly because of discrepancies between the "
        "linear model and the real robot'. On the nominal model D = 1 is far below the damping needed; the "
        "robot's own joint damping or velocity units must have made up the difference. Our MuJoCo biped "
        "has no ankle damping and falls too.",
    )


# -- Section V ------------------------------------------------------------------------------------


def claim_eq11_minimum_phase(params: BalanceParams | None = None) -> Claim:
    A = np.eye(3)
    B = np.array([[1.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    names = ["theta_dot", "a1", "a2"]
    why = diagnose(A, B, np.eye(3), names)
    try:
        sla.solve_discrete_are(A, B, np.eye(3), np.eye(2))
        scipy_fails = False
    except (np.linalg.LinAlgError, ValueError):
        scipy_fails = True
    # Reading 1: the uncontrollable mode removed (LQR on the controllable subspace, range B).
    U = np.linalg.svd(B)[0]
    V = U[:, :2]
    Kc = dlqr(V.T @ A @ V, V.T @ B, V.T @ V, np.eye(2))[0] @ V.T
    # Reading 2: A = (1 - eps) I, eps -> 0 (any leak makes it stabilisable), by scipy.
    eps = 1e-6
    Ae = (1 - eps) * A
    X = sla.solve_discrete_are(Ae, B, np.eye(3), np.eye(2))
    Ke = np.linalg.solve(np.eye(2) + B.T @ X @ B, B.T @ X @ Ae)
    agree = float(np.abs(Kc - Ke).max())
    own, cross = float(Kc[0, 1]), float(Kc[0, 2])
    ratio = abs(cross) / abs(own)
    return Claim(
        "eq11_minimum_phase",
        "Sec. V, Eq. 11",
        "With A = I and B = [[1 1], [1 0], [0 1]], LQR still gives a cross-coupled gain.",
        (
            _n("stabilisable as printed", why is None, "", why or ""),
            _n("scipy solve_discrete_are fails as printed", scipy_fails, ""),
            _n("K on the controllable subspace", Kc, "per state unit"),
            _n("K with A = (1 - 1e-6) I (scipy)", Ke, "per state unit"),
            _n("max difference of the two readings", agree, ""),
            _n("|cross gain| / |own gain| = |K[0, a2]| / |K[0, a1]|", ratio, "", "Eq. 9: 790"),
        ),
        ILL_POSED if why is not None else _v(ratio > 1),
        "cross-coupled read as |cross integrator gain| > |own integrator gain|, as Sec. II defines it",
        reading="(1) LQR on the controllable part (drop the conserved mode θ̇ - a1 - a2); (2) A = (1 - ε) I, "
        "ε = 1e-6. They agree, and neither is cross-coupled",
        reading_verdict=_v(ratio > 1),
        notes="As printed, x1 - x2 - x3 (θ̇ - a1 - a2) is conserved whatever the input, and Q = I weights it: "
        f"no stabilising LQR exists (our PBH diagnosis: '{why}'). Under both well-posed readings the own gain "
        "is larger than the cross gain (they keep Eq. 5's sign pattern, cross < 0 < own). Aside: the "
        "pendulum is open-loop unstable, not non-minimum phase (1/(I s^2 - m g l) has no zeros).",
    )


def claim_eq12_13_form(params: BalanceParams | None = None) -> Claim:
    p = _p(params)
    d = design("alternate", p)
    Kn = d.native_K
    I1, I2 = float(Kn[0, 2]), float(Kn[0, 3])
    form = float(max(abs(Kn[0, 2] - Kn[1, 2]), abs(Kn[0, 3] + Kn[1, 3]), np.abs(Kn[0, :2] - Kn[1, :2]).max()))
    # Eq. 12 literally (no ts, no 1/I in B_a) with Eq. 3's A.
    A, _ = plant(p)
    Ba = np.array([[0, 0], [1, 1], [1, 1], [1, -1]], float)
    Kl = dlqr(A, Ba, np.eye(4), np.eye(2))[0]
    ok = form <= 1e-9 * float(np.abs(Kn).max()) and I1 > 0 and I2 > 0
    return Claim(
        "eq12_13_form",
        "Sec. V, Eqs. 12-13",
        "With integrators of the sum and the difference, K_a = [[P D I1 I2], [P D I1 -I2]] with I1 > 0 and I2 > 0.",
        (
            _n("deviation from Eq. 13's form", form, "1/s"),
            _n("I1 (on the summed integrator)", I1, "1/s"),
            _n("I2 (on the differenced integrator)", I2, "1/s"),
            _n("K_a with B_a exactly as printed (no ts, no 1/I)", Kl, "per state unit"),
        ),
        _v(ok),
        "Eq. 13's form to 1e-9 relative and both signs as printed",
        reading="B_a scaled like Eq. 4 (ts/I in row 2, ts on the integrators); u = -K_a x as in Eq. 2",
        notes="The form holds, but I1 < 0 under both scalings: with u = -K x a positive gain on the summed "
        "integrator is unstable whatever P and D (claim eq8_single_actuator, the same closed form). No "
        "single sign convention gives I1 > 0 and I2 > 0 together: flipping u = -K x to u = +K x flips "
        "both signs. I1 > 0 would need the paper's 'integrator gains have negative sign' reversed for "
        "this equation only.",
    )


def claim_eq12_13_equalities(params: BalanceParams | None = None) -> Claim:
    p = _p(params)
    Kn = design("alternate", p).native_K
    I1, I2 = float(Kn[0, 2]), float(Kn[0, 3])
    k2 = float(design("difference", p).native_K[0, 2])
    k1 = float(design("sum", p).native_K[0, 2])  # R = 1 on the total torque
    k1_half_r = float(design("sum", p, R=[[0.5]]).native_K[0, 2])
    e2 = abs(I2 - k2) / abs(k2)
    e1_lit = abs(I1 - k1) / abs(k1)
    e1_split = abs(I1 - k1 / 2) / abs(k1 / 2)
    e1_read = abs(I1 - k1_half_r / 2) / abs(k1_half_r / 2)
    ok_lit = e2 <= 1e-9 and min(e1_lit, e1_split) <= 1e-9
    ok_read = e2 <= 1e-9 and e1_read <= 1e-9
    return Claim(
        "eq12_13_equalities",
        "Sec. V, after Eq. 13",
        "Given identical Q and R, I1 equals the sum-only design's integral gain and I2 the difference-only design's.",
        (
            _n("I2 (alternate) vs case 2's integral gain: relative difference", e2, ""),
            _n("I1 (alternate)", I1, "1/s"),
            _n("case 1's integral gain (R = 1 on the total torque)", k1, "1/s"),
            _n("I1 vs case 1's gain: relative difference", e1_lit, ""),
            _n("I1 vs half case 1's gain (shared by two ankles): relative difference", e1_split, ""),
            _n("I1 vs half case 1's gain designed with R = 1/2: relative difference", e1_read, ""),
        ),
        _v(ok_lit),
        "equal to 1e-9 relative",
        reading="'identical R' as the same cost on the two actuator torques: R = I on (u1, u2) is R = 1/2 on "
        "their sum when they are equal; and I1 as the per-ankle share (half) of case 1's gain on the total",
        reading_verdict=_v(ok_read),
        notes="The I2 equality holds literally. The I1 equality fails with literally identical R (R = 1 on "
        "case 1's one actuator) and holds to rounding under the reading. Both follow because Q = I and "
        "R = I decouple the alternate problem into a sum part and a difference part.",
    )


def _ct_feet(p: BalanceParams, feet: int) -> np.ndarray:
    """Continuous-time LQR (Q = R = I) of the N-feet model, by scipy."""
    n = feet + 2
    A = np.zeros((n, n))
    A[0, 1], A[1, 0] = 1.0, p.ml * p.g / p.inertia
    B = np.zeros((n, feet))
    B[1, :] = 1 / p.inertia
    B[2:, :] = np.eye(feet)
    return B.T @ sla.solve_continuous_are(A, B, np.eye(n), np.eye(feet))


def claim_three_feet(params: BalanceParams | None = None) -> Claim:
    p = _p(params)
    d = design("coupled", p, feet=3)
    G = d.K[:, 2:]
    mask = ~np.eye(3, dtype=bool)
    off = G[mask]
    dia = np.diag(G)
    ratio = float(np.abs(off).min() / np.abs(dia).max())
    share = float(np.abs(off).sum() / np.abs(G).sum())
    # Difference modes: scalar LQR x' = x + ts u with q = r = 1 on orthonormal difference
    # coordinates, so I1 - I2 = ts X / (1 + ts^2 X), X = (1 + sqrt(1 + 4/ts^2)) / 2.
    X = (1 + math.sqrt(1 + 4 / p.ts**2)) / 2
    kd = p.ts * X / (1 + p.ts**2 * X)
    kd_err = float(np.abs((dia[:, None] - G)[mask] - kd).max()) / kd
    Gc = _ct_feet(p, 3)[:, 2:]
    ct_err = float(np.abs(Gc - (np.full((3, 3), -2 / 3) + np.eye(3))).max())
    r = simulate(d, p, offsets=(0.0, 0.0, -0.5), duration=RUN_SECONDS)
    spread = float(np.ptp(r.cop[-1]))
    ok = (
        d.structure.symmetric and d.structure.stable and ratio > 1 and bool(np.all(off < 0)) and spread < 1e-5
    )
    return Claim(
        "three_feet",
        "Sec. V, last paragraphs",
        "Three collinear feet: three integrators, with strong coupling between all three actuators.",
        (
            _n("integral block of K (3 feet)", G, "1/s"),
            _n("min |cross gain| / max |own gain|", ratio, ""),
            _n("share of each foot's integral gain on the other feet's integrators", share, ""),
            _n(
                "I1 - I2 vs scalar-LQR closed form: relative difference",
                kd_err,
                "",
                f"closed form {kd:.6f} 1/s",
            ),
            _n("continuous-time LQR (scipy) vs I1 = (N-2)/N, I2 = -2/N: max difference", ct_err, "1/s"),
            _n("spread of the three CoPs after 10 s, offset -0.5 N m on foot 3", spread * 1e6, "µm"),
        ),
        _v(ok),
        "symmetric, stable, every cross gain negative and larger than every own gain (Sec. II's 'cross-coupled'); "
        "CoPs within 10 µm",
        reading="all three ankles on one axis (collinear), each with its own integrator; Q = R = I; 'strong "
        "coupling' read as cross-coupled in Sec. II's sense",
        notes="The coupling is strong but not '<<' as with two feet: the own gain is about half a cross gain. "
        "In continuous time the N-feet gains are I1 = (N-2)/N and I2 = -2/N (scipy, to rounding), so only "
        "N = 2 has I1 = 0. The difference-mode closed form holds for any N.",
    )


# -- MuJoCo ------------------------------------------------------------------------------------------


def mujoco_runs(duration: float = RUN_SECONDS) -> dict[str, Run]:
    """Fig. 3: the four cases on the MuJoCo biped (paper offsets, no auto reset)."""
    from footlab.sim.biped import BipedParams
    from footlab.sim.mujoco_sim import run

    bp = BipedParams()
    return {c: run(design(c, bp.balance), bp, duration=duration, auto_reset=False) for c in FOUR_CASES}


def _fall_time(r: Run) -> float:
    f = [e["t"] for e in r.events if e["kind"] == "fall"]
    return f[0] if f else math.inf


def robot_gains_fall_time(duration: float = RUN_SECONDS) -> float:
    """When Eq. 10's gains fall on the MuJoCo biped (inf if they do not within ``duration``)."""
    from footlab.sim.mujoco_sim import run

    return _fall_time(run(K_ROBOT, None, duration=duration, auto_reset=False))


def claim_mediolateral() -> Claim:
    """Sec. V: sideways the stance is passively stable; tested on the MuJoCo biped."""
    from footlab.sim.biped import BipedParams
    from footlab.sim.mujoco_sim import BipedSim, run

    bp = BipedParams()
    sim = BipedSim(bp, "coupled", offsets=(0.0, 0.0), auto_reset=False)
    sim.step(500)
    s0 = sim.sensors()
    M = 10.0  # N m about the world x axis (a roll moment on the body)
    b = sim._body
    sim.data.xfrc_applied[b, 3] = M
    sim.step(1000)
    s1 = sim.sensors()
    R = sim.data.xmat[b].reshape(3, 3)
    roll = math.atan2(R[2, 1], R[2, 2])
    dF = (s1.feet["right"].load - s0.feet["right"].load) - (s1.feet["left"].load - s0.feet["left"].load)
    frac = dF * bp.stance_width / 2 / M
    stiff = M / abs(roll)
    mgl = bp.balance.ml * bp.balance.g
    tau_change = max(abs(a - c) for a, c in zip(s1.tau, s0.tau, strict=True))
    sim.data.xfrc_applied[b, 3] = 0.0
    # A sideways shove with no frontal-plane actuation at all.
    sim2 = BipedSim(bp, "coupled", offsets=(0.0, 0.0), auto_reset=False)
    sim2.step(100)
    sim2.push(0.0, 0.1, lateral=60.0)
    sim2.step(3000)
    R2 = sim2.data.xmat[sim2._body].reshape(3, 3)
    lifted = any(e["kind"] == "airborne" for e in sim2.events)
    fell2 = any(e["kind"] == "fall" for e in sim2.events)
    roll2 = abs(math.atan2(R2[2, 1], R2[2, 2]))
    # About the ankle axis, by contrast, no torque means a fall.
    r0 = run(np.zeros((2, 4)), bp, offsets=(0.0, 0.0), x0=[0.001, 0.0], duration=4.0, auto_reset=False)
    t_fall = _fall_time(r0)
    ok = (
        stiff > 10 * mgl
        and lifted
        and not fell2
        and roll2 < 1e-3
        and math.isfinite(t_fall)
        and tau_change < 1e-6
    )
    return Claim(
        "mediolateral",
        "Sec. V, Fig. 5",
        "Sideways (about the axis perpendicular to the ankle-to-ankle vector) the stance is passively stable and the ankle torques do not couple.",
        (
            _n("roll under a 10 N m roll moment", roll * 1e3, "mrad", "no frontal-plane actuator at all"),
            _n(
                "roll stiffness of the stance", stiff, "N m/rad", f"vs the toppling m g l = {mgl:.0f} N m/rad"
            ),
            _n("share of the roll moment carried by vertical load transfer between the feet", frac, ""),
            _n("change of the sagittal ankle torques", tau_change, "N m"),
            _n("60 N x 0.1 s sideways push: a foot lifts", lifted, ""),
            _n("... and it falls", fell2, ""),
            _n("... final |roll|", roll2, "rad"),
            _n("no ankle torque, 1 mrad forward lean: falls at", t_fall, "s"),
        ),
        _v(ok),
        "roll stiffness > 10 m g l; a shove that lifts a foot is recovered to < 1 mrad without falling; "
        "the same body with no ankle torque falls about the ankle axis",
        reading="tested on the MuJoCo biped, whose ankles act only about the shared sagittal axis: a roll "
        "moment on the body stands in for a mediolateral ankle torque",
        notes="A roll moment is carried by the floor, not by the ankles: mostly as a vertical load shift "
        "from one foot to the other (the paper's 'only vertical force on the other foot'); the rest as a "
        "sideways CoP shift within each 8 cm wide foot, which the paper's point feet do not have.",
    )


# -- robustness on the MuJoCo biped (beyond the paper) ---------------------------------------------

PUSH_AT = 0.5  # s, when the robustness pushes and scenarios start
_CONTACT_EVENTS = ("toe_lift", "heel_lift", "airborne")
ROBUST_CASES = ("sum", "difference", "independent", "coupled", "robot")


@dataclass(frozen=True)
class Robustness:
    """Per case: largest right-ankle miscalibration and forward push survived, scenario survival."""

    cases: tuple[str, ...]
    max_offset: dict  # case -> N m (largest |d_R| with no fall within offset_horizon)
    max_push: dict  # case -> N s (force x push_duration), with the paper's offsets
    scenarios: dict  # case -> {scenario: survived (no fall)}
    flat_throughout: dict  # case -> {scenario: survived with no foot ever rocking or lifting}
    offset_horizon: float  # s
    push_horizon: float  # s
    push_duration: float  # s
    scenario_horizon: float  # s
    offset_range: tuple[float, float]  # N m searched
    push_range: tuple[float, float]  # N s searched
    iterations: int
    field_notes: str = field(default="")

    def to_dict(self) -> dict:
        return {
            k: _plain(v) if not isinstance(v, dict) else {kk: _plain(vv) for kk, vv in v.items()}
            for k, v in self.__dict__.items()
        }


def _bisect(survives, lo: float, hi: float, iterations: int) -> float:
    """Largest x in [lo, hi] with survives(x), assuming survival is monotone in x."""
    if survives(hi):
        return hi
    if not survives(lo):
        return lo
    for _ in range(iterations):
        m = (lo + hi) / 2
        lo, hi = (m, hi) if survives(m) else (lo, m)
    return lo


def robustness(
    iterations: int = 7,
    offset_horizon: float = 6.0,
    push_horizon: float = 3.0,
    scenario_horizon: float = 5.0,
    offset_range: tuple[float, float] = (0.0, 40.0),
    push_range: tuple[float, float] = (0.0, 8.0),
    push_duration: float = 0.1,
) -> Robustness:
    """Bisection over short MuJoCo runs (no auto reset; survival = no fall event)."""
    from footlab.sim.biped import BipedParams
    from footlab.sim.mujoco_sim import SCENARIOS, Scenario, run

    bp = BipedParams()
    gains = {c: (K_ROBOT if c == "robot" else design(c, bp.balance).K) for c in ROBUST_CASES}

    def ok(K, duration, **kw) -> bool:
        return not math.isfinite(_fall_time(run(K, bp, duration=duration, auto_reset=False, **kw)))

    max_offset, max_push, scen, flat_end = {}, {}, {}, {}
    for c, K in gains.items():
        max_offset[c] = _bisect(
            lambda x, K=K: ok(K, offset_horizon, offsets=(0.0, -x)), *offset_range, iterations
        )
        max_push[c] = _bisect(
            lambda J, K=K: ok(K, push_horizon, pushes=[Push(PUSH_AT, push_duration, J / push_duration)]),
            *push_range,
            iterations,
        )
        res, flat = {}, {}
        for kind in ("none", *SCENARIOS):
            sc = [] if kind == "none" else [Scenario(kind, foot="right", t=PUSH_AT)]
            r = run(K, bp, duration=scenario_horizon, auto_reset=False, scenarios=sc)
            res[kind] = not math.isfinite(_fall_time(r))
            flat[kind] = res[kind] and not any(e["kind"] in _CONTACT_EVENTS for e in r.events)
        scen[c] = res
        flat_end[c] = flat
    return Robustness(
        cases=ROBUST_CASES,
        max_offset=max_offset,
        max_push=max_push,
        scenarios=scen,
        flat_throughout=flat_end,
        offset_horizon=offset_horizon,
        push_horizon=push_horizon,
        push_duration=push_duration,
        scenario_horizon=scenario_horizon,
        offset_range=offset_range,
        push_range=push_range,
        iterations=iterations,
        field_notes="offset: right ankle d_R = -x, left 0; push: forward at the CoM height l = I/(m l) at "
        "t = 0.5 s with the paper's offsets (0, -0.5) N m; scenarios on the right foot at t = 0.5 s with the "
        "paper's offsets; 'none' is the same run with no scenario. Survival: no fall event (tilt past "
        "0.35 rad, CoM below half height) within the horizon; 'flat': survived with no foot ever rocking "
        "or lifting. Resolution: range / 2^iterations.",
    )


# -- all claims ---------------------------------------------------------------------------------------


def all_claims(
    params: BalanceParams | None = None,
    runs: dict[str, Run] | None = None,
    sw: Sweep | None = None,
    mujoco: bool = True,
) -> list[Claim]:
    """Every claim, in the paper's order. ``runs`` (the linear Fig. 2 runs) and ``sw`` (the
    sweep) are computed if not given; ``mujoco=False`` skips the MuJoCo claims' MuJoCo parts."""
    p = _p(params)
    runs = runs if runs is not None else linear_runs(p)
    out = [
        claim_eq4_input_row(p),
        claim_eq5_structure(p),
        claim_i1_much_less_than_i2(p, sw),
        claim_eq6_eq7(p),
        claim_eq8_single_actuator(p),
        claim_eq8_printed_step(p),
        claim_eq8_conclusion(p),
        claim_case1(p, runs),
        claim_case2(p, runs),
        claim_case3(p, runs),
        claim_case4(p, runs),
        claim_single_integrator(p),
        claim_eq9_gains(p),
        claim_eq10_nominal(p, robot_gains_fall_time() if mujoco else None),
        claim_eq11_minimum_phase(p),
        claim_eq12_13_form(p),
        claim_eq12_13_equalities(p),
    ]
    if mujoco:
        out.append(claim_mediolateral())
    out.append(claim_three_feet(p))
    return out
