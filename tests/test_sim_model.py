"""Parameters and the plant of Eqs. 1-4: closed forms, and the reading of Eq. 4 that gives Eq. 9."""

import numpy as np
import pytest
import scipy.linalg as sla

from footlab.sim import BalanceParams, FootlabError
from footlab.sim.lqr import dlqr
from footlab.sim.model import integrator_plant, plant


def test_table_one_defaults():
    p = BalanceParams()
    assert (p.ml, p.inertia, p.g, p.ts) == (34.29, 52.39, 9.81, 0.001)
    # point-mass reading: I = m l^2
    assert p.body_mass * p.length**2 == pytest.approx(p.inertia)
    assert p.body_mass * p.length == pytest.approx(p.ml)
    assert p.foot_load(2) == pytest.approx(p.body_mass * 9.81 / 2)
    assert BalanceParams(mass=80.0).foot_load(2) == pytest.approx(40 * 9.81)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"ml": 0.0}, "ml must be finite and > 0 kg m; got 0.0"),
        ({"inertia": -1.0}, "inertia must be finite and > 0 kg m^2; got -1.0"),
        ({"g": float("nan")}, "g must be finite and > 0 m/s^2; got nan"),
        ({"ts": float("inf")}, "ts must be finite and > 0 s; got inf"),
        ({"ts": 0.5}, "ts must be <= 0.1 s"),
        ({"mass": 0}, "mass must be finite and > 0 kg; got 0.0"),
        ({"ml": "heavy"}, "ml must be a number; got 'heavy'"),
    ],
)
def test_invalid_parameters_name_the_problem(kwargs, message):
    with pytest.raises(FootlabError, match=message.replace("^", r"\^").replace(".", r"\.")):
        BalanceParams(**kwargs)
    assert issubclass(FootlabError, ValueError)


def test_open_loop_poles_are_the_euler_images_of_the_pendulum():
    # Euler step of θ̈ = (mgl/I) θ: eigenvalues 1 ± ts·sqrt(mgl/I); integrators sit at 1.
    p = BalanceParams()
    A, B = plant(p)
    w = np.sqrt(p.ml * p.g / p.inertia)
    assert np.sort(np.linalg.eigvals(A).real) == pytest.approx([1 - p.ts * w, 1, 1, 1 + p.ts * w], abs=1e-15)


def test_input_matrix_is_ts_over_inertia_and_integrates_applied_torque():
    p = BalanceParams()
    A, B = plant(p)
    expected = np.array([[0, 0], [p.ts / p.inertia] * 2, [p.ts, 0], [0, p.ts]])
    np.testing.assert_array_equal(B, expected)
    # one step with 1 N m on the left ankle only: θ̇ gains ts/I, only a_left integrates it
    x1 = A @ np.zeros(4) + B @ np.array([1.0, 0.0])
    np.testing.assert_allclose(x1, [0, p.ts / p.inertia, p.ts, 0])


@pytest.mark.parametrize(
    "row2, P_readme",
    [(lambda p: p.ts / p.length, 13.7), (lambda p: p.ts / p.ml, 306.6), (lambda p: p.ts, 9.0)],
    ids=["printed ts/l, l = I/(ml)", "ts/(ml)", "ts (l = 1 m)"],
)
def test_other_readings_of_eq4_do_not_give_eq9(row2, P_readme):
    # Eq. 4 as printed has (1/l)·ts; no reading of it but ts/I reproduces P = 468. Each
    # reading's gain by footlab's solver and by scipy's (QZ), which share no code, and the P
    # the README (and sim/model.py) quote for it.
    p = BalanceParams()
    A, B = plant(p)
    B[1] = row2(p)
    K, _ = dlqr(A, B, np.eye(4), np.eye(2))
    X = sla.solve_discrete_are(A, B, np.eye(4), np.eye(2))
    K_scipy = np.linalg.solve(np.eye(2) + B.T @ X @ B, B.T @ X @ A)
    np.testing.assert_allclose(K[:, :2], K_scipy[:, :2], rtol=1e-6)
    assert round(K_scipy[0, 0]) != 468, f"P = {K_scipy[0, 0]:.2f} under this reading"
    assert round(K_scipy[0, 0], 1) == P_readme, f"P = {K_scipy[0, 0]:.2f}; the README says {P_readme}"


def test_ts_over_inertia_gives_eq9_by_scipy_too():
    p = BalanceParams()
    A, B = plant(p)
    X = sla.solve_discrete_are(A, B, np.eye(4), np.eye(2))
    K = np.linalg.solve(np.eye(2) + B.T @ X @ B, B.T @ X @ A)
    assert np.all(np.abs(K[:, :2] - [[468, 185], [468, 185]]) <= 0.5), "Eq. 9's P and D to their digits"


def test_integrator_plant_mixes():
    A, B = integrator_plant(34.29, 52.39, 9.81, 0.001, [[1.0, -1.0]])
    np.testing.assert_array_equal(B[2], [0.001, -0.001])
    assert A.shape == (3, 3) and B.shape == (3, 2)
