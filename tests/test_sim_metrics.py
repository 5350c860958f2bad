"""Run summaries: settling against a closed form, airborne feet, falls, decimation."""

import numpy as np
import pytest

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
