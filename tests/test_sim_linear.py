"""The linear simulator: Section III's four behaviours, against closed-form steady states."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from footlab.sim import BalanceParams, FootlabError, design
from footlab.sim.disturbances import Push
from footlab.sim.linear_sim import simulate
from footlab.sim.metrics import summarise

P = BalanceParams()
F = P.foot_load(2)  # N per foot
MGL = P.ml * P.g
D_R = -0.5  # the paper's right-ankle miscalibration, N m


def run(case, **kw):
    r = simulate(design(case).K, **kw)
    return r, summarise(r)


def test_case1_sum_joint_cop_to_zero_with_steady_offset_between_feet():
    r, s = run("sum")
    f = s["final"]
    assert abs(f["cop_joint"]) < 1e-5 and abs(f["theta"]) < 1e-5
    # Σ τ integrated to 0 and τ_L - τ_R = d_L - d_R, so τ = ±0.25 N m
    assert f["tau_left"] == pytest.approx(-D_R / 2, abs=1e-3)
    assert f["tau_right"] == pytest.approx(D_R / 2, abs=1e-3)
    assert f["cop_diff"] == pytest.approx(D_R / F, rel=1e-3), "steady CoP offset between the feet"
    assert s["settling_time"]["cop_joint"] is not None


def test_case2_difference_torques_equal_with_joint_offset_and_lean():
    r, s = run("difference")
    f = s["final"]
    K = design("difference").K
    # τ_L = τ_R; m g l θ + Σ τ = 0 with Σ τ = -2 P θ + d_R  =>  θ = -d_R / (m g l - 2 P)
    theta = -D_R / (MGL - 2 * K[0, 0])
    assert f["tau_diff"] == pytest.approx(0, abs=1e-4)
    assert f["theta"] == pytest.approx(theta, rel=1e-3), f"lean {f['theta']:.5f} rad"
    assert f["cop_joint"] == pytest.approx(MGL * theta / (2 * F), rel=1e-3)
    assert abs(f["cop_joint"]) > 1e-3, "the calibration error shows as a joint CoP offset"


def test_case3_independent_torques_diverge_as_the_closed_form_body_upright():
    r, s = run("independent")
    I_h = design("independent").native_K[0, 2]
    lam = 1 - P.ts * I_h  # τ_L - τ_R = (d_L - d_R) λ^k
    k = np.arange(r.t.size)
    np.testing.assert_allclose(r.tau[:, 0] - r.tau[:, 1], -D_R * lam**k, rtol=1e-8)
    assert lam > 1
    f = s["final"]
    assert f["tau_left"] > 1000 and f["tau_right"] < -1000, "opposite directions"
    assert abs(f["theta"]) < 1e-5 and abs(f["cop_joint"]) < 1e-5, "body stays upright"
    kinds = {(e["kind"], e["foot"]) for e in s["events"]}
    assert kinds == {("toe_lift", "left"), ("heel_lift", "right")}, "left rocks onto heel, right onto toe"


def test_case4_coupled_brings_both_to_zero():
    r, s = run("coupled")
    f = s["final"]
    for k in ("theta", "cop_left", "cop_right", "cop_joint", "cop_diff"):
        assert abs(f[k]) < 1e-5, f"{k} = {f[k]:.2g} after 10 s"
    assert not s["events"] and not s["fell"]
    assert s["settling_time"]["cop_diff"] < 8


def test_eq6_difference_of_integrators_decays_geometrically():
    d = design("coupled")
    I1, I2 = d.K[0, 2], d.K[0, 3]
    r = simulate(d.K, offsets=[0, 0], x0=[0, 0, 1.0, -1.0], duration=1.0)
    k = np.arange(r.t.size)
    np.testing.assert_allclose(
        r.integrators[:, 0] - r.integrators[:, 1], 2 * (1 + P.ts * (I2 - I1)) ** k, rtol=1e-9
    )
    np.testing.assert_allclose(
        r.tau[:, 0] - r.tau[:, 1], 2 * (1 + P.ts * (I2 - I1)) ** k * (I2 - I1), rtol=1e-9
    )


def test_push_impulse_enters_as_a_force_at_the_centre_of_mass():
    f = 20.0
    r = simulate(design("coupled").K, offsets=[0, 0], duration=0.01, pushes=[Push(0.0, P.ts, f)])
    assert r.theta_dot[1] == pytest.approx(P.ts * f * P.length / P.inertia, rel=1e-12)
    assert r.integrators[1].tolist() == [0, 0], "a push is not an ankle torque"
    s = summarise(simulate(design("coupled").K, duration=10, pushes=[Push(1.0, 0.2, 40.0)]))
    assert s["peak"]["theta"] > 1e-3 and abs(s["final"]["theta"]) < 1e-4


@settings(max_examples=25, deadline=None)
@given(
    st.lists(st.floats(-1, 1), min_size=4, max_size=4),
    st.lists(st.floats(-1, 1), min_size=4, max_size=4),
    st.lists(st.floats(-2, 2), min_size=2, max_size=2),
    st.lists(st.floats(-2, 2), min_size=2, max_size=2),
)
def test_superposition(x_a, x_b, d_a, d_b):
    K = design("coupled").K
    ra = simulate(K, offsets=d_a, x0=np.array(x_a) * 0.01, duration=0.5)
    rb = simulate(K, offsets=d_b, x0=np.array(x_b) * 0.01, duration=0.5)
    rab = simulate(K, offsets=np.add(d_a, d_b), x0=np.add(x_a, x_b) * 0.01, duration=0.5)
    np.testing.assert_allclose(rab.tau, ra.tau + rb.tau, atol=1e-9)
    np.testing.assert_allclose(rab.theta, ra.theta + rb.theta, atol=1e-12)


def test_step_by_step_recursion_agrees():
    # the doubling shortcut against the plain loop x+ = A x + B (-K x + d)
    d = design("difference")
    A, B = d.plant
    r = simulate(d.K, x0=[0.01, -0.02], duration=0.3)
    x = np.array([0.01, -0.02, 0, 0])
    for k in range(r.t.size):
        np.testing.assert_allclose(r.theta[k], x[0], rtol=1e-9, atol=1e-14)
        x = A @ x + B @ (-d.K @ x + [0, D_R])


def test_unstable_gain_diverges_without_crashing():
    s = summarise(simulate(-design("coupled").K, duration=5))
    assert s["fell"]


def test_n_feet_and_bad_input():
    r = simulate(design("coupled", feet=3).K, offsets=[0, 0, -0.5])
    assert abs(r.cop[-1]).max() < 1e-5 and r.tau.shape[1] == 3
    with pytest.raises(
        FootlabError, match=r"offsets must have length 2 \(one offset torque per ankle, N m\)"
    ):
        simulate(design().K, offsets=[0.0])
    with pytest.raises(FootlabError, match="duration must be finite and > 0 s"):
        simulate(design().K, duration=float("nan"))
    with pytest.raises(FootlabError, match="exceeds the limit of 200000"):
        simulate(design().K, duration=1e4)
    with pytest.raises(FootlabError, match="push duration must be finite and > 0 s"):
        Push(1.0, 0.0, 5.0)
