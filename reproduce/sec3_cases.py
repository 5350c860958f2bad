"""Section III of the paper: the four controller cases on the linear model (Fig. 2) and Eq. 9.

Claims: Eq. 9's gains (``eq9_gains``), cases 1-4 against their closed forms (``case1_sum``,
``case2_difference``, ``case3_independent``, ``case4_coupled``) and "no single integrator
removes the steady-state error" (``single_integrator``). ``linear_runs`` are the runs of
Fig. 2 that the cases' claims and the figure share.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla

from footlab.reproduce.claim import FOUR_CASES, RUN_SECONDS, Claim, number, table_one, verdict
from footlab.sim.design import K_PAPER, design
from footlab.sim.disturbances import DEFAULT_OFFSETS
from footlab.sim.linear_sim import simulate
from footlab.sim.lqr import dlqr_batch
from footlab.sim.metrics import Run
from footlab.sim.model import integrator_plant, plant
from footlab.sim.params import BalanceParams

# -- Eq. 9 ------------------------------------------------------------------------------------


def claim_eq9_gains(params: BalanceParams | None = None) -> Claim:
    p = table_one(params)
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
            number("K (footlab)", K, "N m/rad, N m s/rad, 1/s, 1/s"),
            number("K (scipy solve_discrete_are)", K_sp, "N m/rad, N m s/rad, 1/s, 1/s"),
            number("|K - K_paper|", err, "as K"),
            number("printed rounding (half a last digit)", half, "as K"),
            number("max |K_footlab - K_scipy|", float(np.abs(K - K_sp).max()), "as K"),
        ),
        verdict(ok),
        "every entry within half a unit of its last printed digit (±0.5 for P, D; ±0.0005 for I1, I2)",
        reading="Eq. 4 with row 2 = ts/I (claim eq4_input_row); u = -K x",
    )


# -- the four cases on the linear model -------------------------------------------------------


def linear_runs(params: BalanceParams | None = None, duration: float = RUN_SECONDS) -> dict[str, Run]:
    """Fig. 2: the four cases on the linear model, right ankle offset -0.5 N m."""
    p = table_one(params)
    return {c: simulate(design(c, p).K, p, duration=duration) for c in FOUR_CASES}


def _runs(runs, p):
    return runs if runs is not None else linear_runs(p)


def claim_case1(params: BalanceParams | None = None, runs: dict[str, Run] | None = None) -> Claim:
    p = table_one(params)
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
            number("final joint CoP", joint * 1e3, "mm"),
            number("final CoP_left - CoP_right", gap * 1e3, "mm"),
            number("closed form -(d_L - d_R) / (m g / 2)", want * 1e3, "mm"),
            number("final theta", float(r.theta[-1]), "rad"),
        ),
        verdict(ok),
        "CoP difference within 0.1% of the closed form after 10 s; |joint CoP| < 1 µm",
        reading="point-mass body: m = (ml)^2/I, each foot carries m g / 2; CoP = -τ / load",
    )


def claim_case2(params: BalanceParams | None = None, runs: dict[str, Run] | None = None) -> Claim:
    p = table_one(params)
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
            number("final tau_left - tau_right", dtau, "N m"),
            number("final theta", float(r.theta[-1]), "rad"),
            number("closed form theta = (d_L + d_R) / (2P - m g l)", th, "rad"),
            number("final joint CoP", joint * 1e3, "mm"),
            number("closed form joint CoP = l theta", joint_want * 1e3, "mm"),
            number("largest |pole| of the modes that are seen", d.structure.stability_margin, ""),
        ),
        verdict(ok),
        "final θ and joint CoP within 0.1% of the closed forms; |τL - τR| < 1e-6 N m; stable",
        notes="Its a1 + a2 integrator mode is at z = 1 but reaches no torque (README 'Hidden modes'). The "
        "claim that sum and difference are 'the only possible symmetric linear PID designs' with one "
        "integrator follows from symmetry: the integrated combination of (u1, u2) must map to ± itself "
        "under the swap of the feet.",
    )


def claim_case3(params: BalanceParams | None = None, runs: dict[str, Run] | None = None) -> Claim:
    p = table_one(params)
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
            number("growth per step of tau_L - tau_R, measured 1-2 s", z_meas, ""),
            number("closed form 1 - ts k (k = half-body integral gain)", z, "", f"k = {k:.5f} 1/s"),
            number("first foot-edge event", t_ev, "s"),
            number("closed form ts ln(F L / |d_L - d_R|) / ln z", t_edge, "s"),
            number("first two edge events", [f"{e['foot']} {e['kind']}" for e in ev[:2]], ""),
            number("max |joint CoP| before the edge", joint_max * 1e3, "mm"),
            number("max |theta| before the edge", th_max, "rad"),
        ),
        verdict(ok),
        "growth rate to 1e-9; edge time within 20 ms of the closed form; body within 1 mrad",
        reading="'half the mass': m·l and I both halved, so m g l / I is unchanged and 1/I doubles",
        notes="The left CoP goes behind the ankle (its toe lifts: it rocks back on the heel) and the right "
        "CoP in front (heel lifts: onto the toe), as on the robot (Sec. IV). The joint CoP stays within a "
        "fraction of a mm: the body sees only the summed torque.",
    )


def claim_case4(params: BalanceParams | None = None, runs: dict[str, Run] | None = None) -> Claim:
    p = table_one(params)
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
            number("final |CoP_left - CoP_right|", gap * 1e6, "µm"),
            number("case 1's final |CoP_left - CoP_right|, for scale", gap1 * 1e6, "µm"),
            number("envelope |d_L - d_R| / F (1 + ts(I2 - I1))^n", want * 1e6, "µm", "the slowest mode"),
            number("final theta", float(r.theta[-1]), "rad"),
            number("final joint CoP", float(r.cop_joint[-1]) * 1e6, "µm"),
            number("largest |pole|", d.structure.spectral_radius, ""),
        ),
        verdict(ok),
        "after 10 s the CoP gap is < 1% of case 1's, |θ| < 1e-5 rad, all poles inside the unit circle",
    )


def claim_single_integrator(params: BalanceParams | None = None, n: int = 90) -> Claim:
    """Sec. I / III: one integrator state cannot remove the steady-state error."""
    p = table_one(params)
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
        r = simulate(design(c, p).K, p, duration=RUN_SECONDS)
        err[c] = float(np.abs(r.tau[-1]).max())
    ok = bool(ok_design.any()) and float(worst.min()) > 1e-3 and min(err.values()) > 1e-3
    return Claim(
        "single_integrator",
        "Sec. I and Sec. III, case 2",
        "No controller with a single integrator state can eliminate the steady-state error.",
        (
            number(
                "single-integrator mixes designed (cos φ τ1 + sin φ τ2)",
                int(ok_design.sum()),
                "",
                f"of {n}, φ in [0, π)",
            ),
            number(
                "min over mixes of the uncancellable offset (worst of d = (0, -0.5), (-0.5, 0))",
                float(worst.min()),
                "N m",
            ),
            number("case 1: largest steady ankle torque after 10 s", err["sum"], "N m"),
            number("case 2: largest steady ankle torque after 10 s", err["difference"], "N m"),
        ),
        verdict(ok),
        "every single-integrator LQR design leaves > 1e-3 N m of some 0.5 N m miscalibration uncancelled",
        reading="'eliminating steady-state error' as both ankle torques (both CoPs) returning to zero for any "
        "miscalibration of either ankle",
        notes="At equilibrium τ = -K_θ θ - k a + d with one scalar a; zero torques and θ = 0 need d = k a, a "
        "line in the plane of offsets. One integrator can cancel one direction of miscalibration, never "
        "both; two integrators (case 4) cancel any.",
    )
