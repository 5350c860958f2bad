"""Section V of the paper: the discussion's claims on the linear model.

Claims: Eq. 11's minimum-phase experiment (``eq11_minimum_phase``), the alternate
formulation of Eqs. 12-13 (``eq12_13_form``, ``eq12_13_equalities``) and three collinear
feet (``three_feet``). The mediolateral claim of Fig. 5 needs the MuJoCo biped
(``mujoco_claims.claim_mediolateral``).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla

from footlab.reproduce.claim import ILL_POSED, RUN_SECONDS, Claim, number, table_one, verdict
from footlab.sim.design import design
from footlab.sim.linear_sim import simulate
from footlab.sim.lqr import diagnose, dlqr
from footlab.sim.model import plant
from footlab.sim.params import BalanceParams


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
            number("stabilisable as printed", why is None, "", why or ""),
            number("scipy solve_discrete_are fails as printed", scipy_fails, ""),
            number("K on the controllable subspace", Kc, "per state unit"),
            number("K with A = (1 - 1e-6) I (scipy)", Ke, "per state unit"),
            number("max difference of the two readings", agree, ""),
            number("|cross gain| / |own gain| = |K[0, a2]| / |K[0, a1]|", ratio, "", "Eq. 9: 790"),
        ),
        ILL_POSED if why is not None else verdict(ratio > 1),
        "cross-coupled read as |cross integrator gain| > |own integrator gain|, as Sec. II defines it",
        reading="(1) LQR on the controllable part (drop the conserved mode θ̇ - a1 - a2); (2) A = (1 - ε) I, "
        "ε = 1e-6. They agree, and neither is cross-coupled",
        reading_verdict=verdict(ratio > 1),
        notes="As printed, x1 - x2 - x3 (θ̇ - a1 - a2) is conserved whatever the input, and Q = I weights it: "
        f"no stabilising LQR exists (our PBH diagnosis: '{why}'). Under both well-posed readings the own gain "
        "is larger than the cross gain (they keep Eq. 5's sign pattern, cross < 0 < own). Aside: the "
        "pendulum is open-loop unstable, not non-minimum phase (1/(I s^2 - m g l) has no zeros).",
    )


def claim_eq12_13_form(params: BalanceParams | None = None) -> Claim:
    p = table_one(params)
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
            number("deviation from Eq. 13's form", form, "1/s"),
            number("I1 (on the summed integrator)", I1, "1/s"),
            number("I2 (on the differenced integrator)", I2, "1/s"),
            number("K_a with B_a exactly as printed (no ts, no 1/I)", Kl, "per state unit"),
        ),
        verdict(ok),
        "Eq. 13's form to 1e-9 relative and both signs as printed",
        reading="B_a scaled like Eq. 4 (ts/I in row 2, ts on the integrators); u = -K_a x as in Eq. 2",
        notes="The form holds, but I1 < 0 under both scalings: with u = -K x a positive gain on the summed "
        "integrator is unstable whatever P and D (claim eq8_single_actuator, the same closed form). No "
        "single sign convention gives I1 > 0 and I2 > 0 together: flipping u = -K x to u = +K x flips "
        "both signs. I1 > 0 would need the paper's 'integrator gains have negative sign' reversed for "
        "this equation only.",
    )


def claim_eq12_13_equalities(params: BalanceParams | None = None) -> Claim:
    p = table_one(params)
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
            number("I2 (alternate) vs case 2's integral gain: relative difference", e2, ""),
            number("I1 (alternate)", I1, "1/s"),
            number("case 1's integral gain (R = 1 on the total torque)", k1, "1/s"),
            number("I1 vs case 1's gain: relative difference", e1_lit, ""),
            number("I1 vs half case 1's gain (shared by two ankles): relative difference", e1_split, ""),
            number("I1 vs half case 1's gain designed with R = 1/2: relative difference", e1_read, ""),
        ),
        verdict(ok_lit),
        "equal to 1e-9 relative",
        reading="'identical R' as the same cost on the two actuator torques: R = I on (u1, u2) is R = 1/2 on "
        "their sum when they are equal; and I1 as the per-ankle share (half) of case 1's gain on the total",
        reading_verdict=verdict(ok_read),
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
    p = table_one(params)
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
    r = simulate(d.K, p, offsets=(0.0, 0.0, -0.5), duration=RUN_SECONDS)
    spread = float(np.ptp(r.cop[-1]))
    ok = (
        d.structure.symmetric and d.structure.stable and ratio > 1 and bool(np.all(off < 0)) and spread < 1e-5
    )
    return Claim(
        "three_feet",
        "Sec. V, last paragraphs",
        "Three collinear feet: three integrators, with strong coupling between all three actuators.",
        (
            number("integral block of K (3 feet)", G, "1/s"),
            number("min |cross gain| / max |own gain|", ratio, ""),
            number("share of each foot's integral gain on the other feet's integrators", share, ""),
            number(
                "I1 - I2 vs scalar-LQR closed form: relative difference",
                kd_err,
                "",
                f"closed form {kd:.6f} 1/s",
            ),
            number("continuous-time LQR (scipy) vs I1 = (N-2)/N, I2 = -2/N: max difference", ct_err, "1/s"),
            number("spread of the three CoPs after 10 s, offset -0.5 N m on foot 3", spread * 1e6, "µm"),
        ),
        verdict(ok),
        "symmetric, stable, every cross gain negative and larger than every own gain (Sec. II's 'cross-coupled'); "
        "CoPs within 10 µm",
        reading="all three ankles on one axis (collinear), each with its own integrator; Q = R = I; 'strong "
        "coupling' read as cross-coupled in Sec. II's sense",
        notes="The coupling is strong but not '<<' as with two feet: the own gain is about half a cross gain. "
        "In continuous time the N-feet gains are I1 = (N-2)/N and I2 = -2/N (scipy, to rounding), so only "
        "N = 2 has I1 = 0. The difference-mode closed form holds for any N.",
    )
