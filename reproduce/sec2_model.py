"""Section II of the paper: the model (Eqs. 3-4) and the structure of its LQR gain (Eqs. 5-8).

Claims: Eq. 4's input row (``eq4_input_row``), Eq. 5's mirror symmetry (``eq5_structure``),
|I1| << |I2| with its sweep over the time step and the weights (``i1_much_less_than_i2``,
``sweep``), Eqs. 6-7 (``eq6_eq7``) and the argument around Eq. 8 (``eq8_single_actuator``,
``eq8_printed_step``, ``eq8_conclusion``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from scipy.optimize import linear_sum_assignment

from footlab.reproduce.claim import (
    ILL_POSED,
    REPRODUCED,
    Claim,
    number,
    plain,
    table_one,
    verdict,
)
from footlab.sim.design import design, design_arrays
from footlab.sim.disturbances import DEFAULT_OFFSETS
from footlab.sim.linear_sim import simulate
from footlab.sim.lqr import dlqr
from footlab.sim.model import integrator_plant, plant
from footlab.sim.params import BalanceParams
from footlab.sim.structure import analyse

MUCH_LESS = 10.0  # "|I1| << |I2|": at least a factor of 10
REASONABLE_TS = 0.01  # s; a "reasonable" control period: 100 Hz or faster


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
    p = table_one(params)
    l = p.length
    readings = {"ts/l (as printed)": p.ts / l, "ts/(ml)": p.ts / p.ml, "ts": p.ts, "ts/I": p.ts / p.inertia}
    P = {k: float(_coupled_with_b(p, b)[0, 0]) for k, b in readings.items()}
    printed_ok = abs(P["ts/l (as printed)"] - 468) <= 0.5
    reading_ok = abs(P["ts/I"] - 468) <= 0.5
    return Claim(
        "eq4_input_row",
        "Sec. II, Eq. 4",
        "Row 2 of B is (1/l)·ts for both ankle torques.",
        tuple(number(f"P with B row 2 = {k}", v, "N m/rad") for k, v in P.items())
        + (number("P of Eq. 9", 468, "N m/rad"),),
        ILL_POSED if not printed_ok else REPRODUCED,
        "P within ±0.5 N m/rad of Eq. 9's printed 468 (its rounding)",
        reading="row 2 = ts/I, the Euler step of I θ̈ = m g l θ + Σ τ_i",
        reading_verdict=verdict(reading_ok),
        notes="(1/l)·ts is dimensionally a force per unit torque, not an angular acceleration, and with "
        "Q = R = I it gives P far from Eq. 9; ts/I reproduces Eq. 9 (claim eq9_gains). "
        f"l = I/(m l) = {l:.3f} m is the point-mass reading.",
    )


# -- Eq. 5 and the size of I1 ---------------------------------------------------------------


def claim_eq5_structure(params: BalanceParams | None = None) -> Claim:
    p = table_one(params)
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
            number("max mirror asymmetry / max|K| (Q = R = I)", asym / scale, ""),
            number("max mirror asymmetry / max|K| (8 random symmetric Q, R)", worst, ""),
            number("I1", I1, "1/s"),
            number("I2", I2, "1/s"),
        ),
        verdict(ok),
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
        return {k: plain(v) for k, v in self.__dict__.items()}


def _cols(p: BalanceParams, n: int) -> tuple[np.ndarray, ...]:
    return tuple(np.full(n, v) for v in (p.ml, p.inertia, p.g, p.ts))


def sweep(params: BalanceParams | None = None, n: int = 49) -> Sweep:
    """The cross-coupling ratio over ts (0.1 ms..100 ms) and the weights, vectorised."""
    p = table_one(params)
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
    p = table_one(params)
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
            number("|I2|/|I1| at Table I's ts = 1 ms", at_ts, ""),
            number(f"min |I2|/|I1| over 0.1 ms <= ts <= {REASONABLE_TS * 1e3:g} ms", min_ratio, ""),
            number(
                f"smallest ts swept with |I2|/|I1| < {MUCH_LESS:g}",
                float(below.min()) if below.size else None,
                "s",
                "ts swept 0.1 ms .. 100 ms, log-spaced",
            ),
            number("continuous-time LQR (scipy): I1", float(Kc[0, 2]), "1/s", "the limit ts -> 0"),
            number("continuous-time LQR (scipy): I2", float(Kc[0, 3]), "1/s"),
            number(
                "max |ratio / (2/(omega ts)) - 1| for ts <= 10 ms",
                float(fit[reasonable].max()),
                "",
                "omega = sqrt(m g l / I)",
            ),
            number(
                "min / max |I2|/|I1| over Q = diag(1,1,q,q), R = r I (q, r in 0.01..100)",
                [float(sw.ratio_qr.min()), float(sw.ratio_qr.max())],
                "",
            ),
            number(
                "|I2|/|I1| with sum/difference weight ratio rho = 0.01, 1, 100",
                [float(np.interp(np.log(x), np.log(sw.rho), sw.ratio_rho)) for x in (0.01, 1.0, 100.0)],
                "",
            ),
        ),
        verdict(ok),
        f"'<<' read as a factor of at least {MUCH_LESS:g}; 'reasonable' read as ts <= {REASONABLE_TS * 1e3:g} ms",
        notes="In continuous time the LQR gives I1 = 0 exactly (scipy, to rounding): each ankle's integral "
        "action comes entirely from the other ankle's integrator. The discrete I1 is a sampling effect, "
        "|I2|/|I1| ≈ 2/(omega ts). The ratio does not depend on the size of the integrator or input "
        "weights, only on weighting the summed and the differenced integrator alike: with unequal weights "
        "(rho != 1) it collapses (sweep figure).",
    )


# -- Eqs. 6-8 ------------------------------------------------------------------------------


def claim_eq6_eq7(params: BalanceParams | None = None) -> Claim:
    p = table_one(params)
    d = design("coupled", p)
    I1, I2 = float(d.K[0, 2]), float(d.K[0, 3])
    x0 = [0.01, -0.02, 0.3, -0.2]
    run = simulate(d.K, p, offsets=(0.0, 0.0), x0=x0, duration=2.0)
    diff = run.integrators[:, 0] - run.integrators[:, 1]
    scale = float(np.abs(diff).max())
    r6 = float(np.abs(diff[1:] - diff[:-1] * (1 + p.ts * (I2 - I1))).max()) / scale
    du = run.tau[:, 0] - run.tau[:, 1]
    r7 = float(np.abs(du - diff * (I2 - I1)).max()) / (scale * abs(I2 - I1))
    pole = 1 + p.ts * (I2 - I1)
    poles = design("coupled", p).structure.poles
    pole_err = float(np.min(np.abs(poles - pole)))
    # With the paper's miscalibration the same recursion picks up ts (d1 - d2) per step.
    run_d = simulate(d.K, p, x0=x0, duration=2.0)
    diff_d = run_d.integrators[:, 0] - run_d.integrators[:, 1]
    extra = diff_d[1:] - diff_d[:-1] * pole
    dd = DEFAULT_OFFSETS[0] - DEFAULT_OFFSETS[1]
    ok = r6 <= 1e-9 and r7 <= 1e-9 and pole_err <= 1e-12 and -2 < p.ts * (I2 - I1) < 0
    return Claim(
        "eq6_eq7",
        "Sec. II, Eqs. 6-7",
        "(a1-a2)' = (a1-a2)(1 + ts(I2-I1)) and u1-u2 = (a1-a2)(I2-I1); the difference decays iff -2 < ts(I2-I1) < 0.",
        (
            number("max residual of Eq. 6 / max|a1-a2| (closed loop, no offsets)", r6, ""),
            number("max residual of Eq. 7 / (max|a1-a2| |I2-I1|)", r7, ""),
            number("ts (I2 - I1) of Eq. 9's design", p.ts * (I2 - I1), ""),
            number("distance of 1 + ts(I2-I1) to the nearest closed-loop pole", pole_err, ""),
            number(
                "Eq. 6 residual per step with offsets (0, -0.5) N m",
                float(np.median(extra)),
                "N m s",
                f"= ts (d1 - d2) = {p.ts * dd:g}",
            ),
        ),
        verdict(ok),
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
    """Largest distance between paired poles of two sets, under the pairing that minimises
    the total distance (an optimal assignment, not a greedy one)."""
    cost = np.abs(np.asarray(a)[:, None] - np.asarray(b)[None, :])
    rows, cols = linear_sum_assignment(cost)
    return float(cost[rows, cols].max())


def claim_eq8_single_actuator(params: BalanceParams | None = None) -> Claim:
    p = table_one(params)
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
            number("pole mismatch: K_u = 2(P, D, I1+I2) on per-ankle integrator a = a1 = a2", err_a, ""),
            number("pole mismatch: K_u = (2P, 2D, I1+I2) on case 1's summed-torque integrator", err_b, ""),
            number("pole mismatch: K_u = 2(P, D, I1+I2) on case 1's summed-torque integrator", err_c, ""),
            number("det(I - A_u + B_u K_u) at k_i = +0.5, computed", pk, ""),
            number("det(I - A_u + B_u K_u) closed form -(mgl/I) ts^3 k_i", pk_closed, ""),
            number("largest |pole| of K_u with k_i = +0.5", float(grow), ""),
            number("largest |pole| of Eq. 9 with I2 -> +|I2| (I1 + I2 > 0)", flip_rad["I2 -> +|I2|"], ""),
            number("largest |pole| of Eq. 9 with I1 and I2 swapped (I2 - I1 > 0)", flip_rad["I1 <-> I2"], ""),
        ),
        verdict(ok_form and ok_unstable),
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
    p = table_one(params)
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
            number("counterexample I1, I2", [j1, j2], "1/s", "I2 > I1 and I2 >= 0, P and D of Eq. 9"),
            number("its largest |pole| on a1 = a2 (sum mode)", sum_rad, ""),
            number(
                "fraction of grid points with I2 > I1 whose sum mode is stable",
                frac,
                "",
                "I1, I2 in [-3, 3] 1/s, 121 x 121",
            ),
        ),
        verdict(ok),
        "the statement holds if every (I1, I2) with I2 > I1 has an unstable a1 = a2 mode",
        reading="the step the argument needs is 'if I1 > I2 (>= 0)': that is what Eq. 6 demands for "
        "|a1 - a2| to decrease, and then I1 + I2 > 0 makes K_u unstable (claim eq8_conclusion)",
        notes="As printed the step is false: the a1 = a2 behaviour depends on I1 + I2 only, and I2 > I1 "
        "with I1 + I2 < 0 is stable there (it is the a1 - a2 mode that then grows).",
    )


def claim_eq8_conclusion(params: BalanceParams | None = None) -> Claim:
    p = table_one(params)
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
            number(
                "stable (I1, I2) grid points",
                n_stable,
                "",
                "I1, I2 in [-3, 3] 1/s, 121 x 121, P and D of Eq. 9; stable: largest |pole| < 1 - 1e-9",
            ),
            number("stable points with I2 >= 0", n_nonneg, ""),
            number("stable points violating I2 < -|I1|", n_viol, ""),
            number("min |I2|/|I1| over stable points", ratio_min, ""),
        ),
        verdict(ok),
        "no stable grid point outside I2 < -|I1|",
        notes="Stability needs I1 > I2 (the a1 - a2 mode, Eq. 6) and I1 + I2 < 0 (the a1 = a2 mode, Eq. 8): "
        "together I2 < -|I1|. This gives |I2| > |I1|, not |I2| >> |I1|: the size of the ratio comes from "
        "LQR (claim i1_much_less_than_i2), not from this argument.",
    )
