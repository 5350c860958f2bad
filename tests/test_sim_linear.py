"""The linear simulator: Section III's four behaviours, against closed-form steady states;
pushes against a plain step-by-step loop."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from footlab.sim import BalanceParams, FootlabError, design
from footlab.sim.disturbances import MAX_PUSHES, Push
from footlab.sim.linear_sim import _CHUNK, simulate
from footlab.sim.metrics import summarise
from footlab.sim.model import plant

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


# -- pushes: a piecewise-constant input, against a plain step-by-step loop ---------------------


def plain_loop(K, params, d, x0, steps, pushes):
    """x_{k+1} = (A - B K) x_k + B d + e_θ̇ (ts l / I) F_k, one step at a time, with F_k the
    sum of the forces of the pushes acting on step k (round(t/ts) <= k < round((t+T)/ts),
    at least one step), added push by push."""
    A, B = plant(params, K.shape[0])
    force = np.zeros(steps)
    for p in pushes:
        on = round(p.t / params.ts)
        off = max(round((p.t + p.duration) / params.ts), on + 1)
        force[on:off] += p.force
    row = np.zeros(K.shape[1])
    row[1] = params.ts * params.length / params.inertia
    M, c = A - B @ K, B @ d
    X = np.empty((steps + 1, K.shape[1]))
    X[0] = x0
    for k in range(steps):
        X[k + 1] = M @ X[k] + c + row * force[k]
    return X


def test_pushes_that_overlap_and_cross_the_block_match_a_plain_loop():
    assert _CHUNK == 4096
    K = design("coupled").K
    pushes = [
        Push(0.0, 0.05, 15.0),  # at the very start
        Push(0.02, 0.3, -8.0),  # overlaps the first
        Push(0.1, 0.05, 4.0),  # inside the second: three at once
        Push(4.08, 0.04, 25.0),  # across the first block boundary (step 4096)
        Push(4.096, 0.0005, -30.0),  # shorter than a step, starting on the boundary: one step
        Push(8.19, 0.01, 12.0),  # across the second (step 8192)
        Push(8.5, 5.0, 3.0),  # runs past the end
        Push(50.0, 1.0, 100.0),  # after the end: nothing
    ]
    x0 = [0.004, -0.01, 0.2, -0.1]
    r = simulate(K, P, x0=x0, duration=8.7, pushes=pushes)
    X = plain_loop(K, P, np.array([0.0, D_R]), x0, len(r.t) - 1, pushes)
    scale = np.abs(X).max(axis=0)
    np.testing.assert_allclose(r.theta, X[:, 0], rtol=0, atol=1e-11 * scale[0])
    np.testing.assert_allclose(r.theta_dot, X[:, 1], rtol=0, atol=1e-11 * scale[1])
    np.testing.assert_allclose(r.integrators, X[:, 2:], rtol=0, atol=1e-11 * scale[2:].max())
    assert np.abs(X[4096:4140, 1] - X[4095, 1]).max() > 1e-4, "the push across the boundary must be felt"


def test_the_issues_25000_pushes_match_a_plain_loop():
    # Issue 14's request: 200 s with a 1 N push every 2 ms for 1 ms (its cost was quadratic).
    K = design("coupled").K
    pushes = [Push(i * 0.002, 0.001, 1.0) for i in range(25_000)]
    r = simulate(K, P, duration=200.0, pushes=pushes)
    X = plain_loop(K, P, np.array([0.0, D_R]), np.zeros(4), len(r.t) - 1, pushes)
    np.testing.assert_allclose(r.theta, X[:, 0], rtol=0, atol=1e-11 * np.abs(X[:, 0]).max())
    np.testing.assert_allclose(r.integrators, X[:, 2:], rtol=0, atol=1e-11 * np.abs(X[:, 2:]).max())


def test_the_number_of_pushes_is_capped_with_a_message_naming_the_cap():
    pushes = [Push(0.0, 0.001, 1.0)] * (MAX_PUSHES + 1)
    with pytest.raises(
        FootlabError, match=rf"{MAX_PUSHES + 1} pushes exceed the limit of MAX_PUSHES = {MAX_PUSHES}"
    ):
        simulate(design().K, duration=1.0, pushes=pushes)
    with pytest.raises(FootlabError, match="each push must be a footlab.sim.disturbances.Push; got dict"):
        simulate(design().K, duration=1.0, pushes=[{"t": 0, "duration": 1, "force": 1}])


def test_too_many_pushes_over_rest_is_a_422_naming_the_cap():
    import warnings

    from footlab.server.app import create_app
    from footlab.server.labcluster import LabConfig

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "Using `httpx` with `starlette.testclient`")
        from fastapi.testclient import TestClient

    body = {
        "case": "coupled",
        "duration": 1,
        "pushes": [{"t": 0, "duration": 0.001, "force": 1}] * (MAX_PUSHES + 1),
    }
    with TestClient(create_app(lab=LabConfig(enabled=False))) as client:
        raw = json.dumps(body, separators=(",", ":"))  # ~0.9 MB: within the 1 MiB body limit
        r = client.post("/api/simulate", content=raw, headers={"content-type": "application/json"})
    assert r.status_code == 422 and f"MAX_PUSHES = {MAX_PUSHES}" in r.json()["detail"], r.text[:300]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"t": -1.0, "duration": 1.0, "force": 1.0}, "push t must be finite and >= 0 s; got -1.0"),
        ({"t": 0.0, "duration": 0.0, "force": 1.0}, "push duration must be finite and > 0 s; got 0.0"),
        ({"t": 0.0, "duration": 1.0, "force": float("nan")}, "push force must be finite; got nan"),
        ({"t": "soon", "duration": 1.0, "force": 1.0}, "push t must be a number; got 'soon'"),
    ],
)
def test_bad_pushes_name_the_problem(kwargs, message):
    with pytest.raises(FootlabError) as err:
        Push(**kwargs)
    assert str(err.value) == message
