"""Run summaries: settling against a closed form, airborne feet, falls, decimation; the
joint CoP and the contact-state rule on inline data."""

import numpy as np
import pytest

from footlab.sim.contact import AIR, CONTACT_STATES, FLAT, HEEL, TOE, contact_code
from footlab.sim.metrics import Run, cop_from_torque, joint_cop, series, settling_time, summarise


def make_run(T=1001, dt=0.01, load=(100.0, 100.0), events=()):
    t = np.arange(T) * dt
    tau = np.stack([np.exp(-t), -np.exp(-t)], axis=1)
    load = np.broadcast_to(np.asarray(load, float), tau.shape).copy()
    cop = cop_from_torque(tau, load)
    return Run(
        t,
        0.01 * np.exp(-t),
        -0.01 * np.exp(-t),
        tau,
        cop,
        joint_cop(cop, load),
        load,
        np.zeros_like(tau),
        0.1,
        list(events),
    )


def test_settling_time_of_an_exponential_is_tau_ln50():
    t = np.arange(0, 20, 1e-3)
    tau = 1.5
    assert settling_time(t, np.exp(-t / tau), 1e-9) == pytest.approx(tau * np.log(50), abs=2e-3)
    assert settling_time(t, np.exp(t / tau), 1e-9) is None, "a growing signal never settles"


def test_cop_and_joint_cop():
    # a foot pressing its toes down (τ < 0 on the body) has its CoP in front of the ankle
    assert cop_from_torque(-2.0, 100.0) == pytest.approx(0.02)
    assert joint_cop(np.array([0.01, -0.03]), np.array([300.0, 100.0])) == pytest.approx(0.0)


def test_joint_cop_ignores_a_foot_in_the_air_and_is_nan_with_none_on_the_ground():
    cop = np.array([[0.01, -0.03], [0.02, np.nan], [np.nan, np.nan], [0.01, 0.05]])
    load = np.array([[300.0, 100.0], [250.0, 0.0], [0.0, 0.0], [100.0, 100.0]])
    got = joint_cop(cop, load)
    np.testing.assert_allclose(got[[0, 1, 3]], [0.0, 0.02, 0.03])  # Σ cop_i F_i / Σ F_i
    assert np.isnan(got[2]), "no load on either foot: no joint CoP"
    assert float(joint_cop([0.02, np.nan], [250.0, 0.0])) == pytest.approx(0.02), "plain lists, one step"


# Inline contact-sensor readings of a 10 cm foot (ankle at mid-foot, a quarter foot = 2.5 cm):
# (contact points, CoP forward of the ankle in m) -> state.
CONTACTS = [
    (4, 0.0, "flat"),  # standing on all four corners
    (4, 0.049, "flat"),  # CoP near the toe, but the whole sole still touches
    (3, -0.04, "flat"),
    (2, 0.04, "toe"),  # only the two toe corners: the heel has lifted
    (1, 0.03, "toe"),
    (2, -0.04, "heel"),  # only the heel corners: the toe has lifted
    (2, 0.01, "flat"),  # two points mid-foot: one side edge (rolled sideways), flat front to back
    (2, -0.0249, "flat"),  # just inside the quarter-foot band
    (2, -0.0251, "heel"),  # just outside
    (0, float("nan"), "air"),  # no contact: the CoP is undefined
]


def test_the_contact_rule_on_inline_sensor_readings():
    found = np.array([c[0] for c in CONTACTS], float)
    cop = np.array([c[1] for c in CONTACTS])
    want = [c[2] for c in CONTACTS]
    assert [CONTACT_STATES[int(k)] for k in contact_code(found, cop, 0.1)] == want, "arrays, one call"
    assert [CONTACT_STATES[contact_code(n, x, 0.1)] for n, x, _ in CONTACTS] == want, "Python numbers"
    assert (FLAT, HEEL, TOE, AIR) == tuple(CONTACT_STATES.index(s) for s in ("flat", "heel", "toe", "air"))
    assert contact_code(2, 0.04, 0.2) == FLAT, "the band scales with the foot: 4 cm is within 5 cm"


def test_airborne_foot_is_not_divergence_but_a_fall_event_is_a_fall():
    run = make_run()
    run.cop[500:, 1] = np.nan
    run.load[500:, 1] = 0.0
    s = summarise(run)
    assert s["finite"] and not s["fell"]
    assert s["peak"]["cop_right"] == pytest.approx(0.01)
    s = summarise(make_run(events=[{"t": 3.0, "kind": "fall", "foot": None}]))
    assert s["fell"] and s["events"][0]["kind"] == "fall"


def test_series_decimates_to_max_points_keeping_the_ends():
    run = make_run(T=10001)
    out = series(run, max_points=1000)
    assert len(out["t"]) <= 1000 and out["t"][0] == 0.0 and out["t"][-1] == pytest.approx(100.0)
    assert set(out) >= {"t", "theta", "tau_left", "tau_right", "cop_left", "cop_right", "cop_joint"}
    assert len(series(run, max_points=20000)["t"]) == 10001
