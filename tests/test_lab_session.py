"""The lab's session logic without a browser: controls reach the MuJoCo sim, designs follow
Q and R, the registry keeps its cap and frees what it is given back, faults stay inside
one session."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest

from footlab.server.content import LESSONS, design_markdown, gain_map_svg
from footlab.server.scheduler import CapacityError, SessionRegistry
from footlab.server.session import SERIES, LabSession, parse_gain
from footlab.sim.checks import FootlabError
from footlab.sim.design import K_PAPER, design


@pytest.fixture
def session():
    return LabSession("t")


def wait_for(pred, timeout=5.0, step=0.02):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return pred()


# -- controls reach the sim ----------------------------------------------------------------


def test_offsets_reach_the_sim_as_applied_torque(session):
    """With K = 0 the ankle motors apply exactly the offsets (τ = -K x + d)."""
    session.set_custom_gain(np.zeros((2, 4)))
    session.set_offsets(1.5, -2.0)
    session.step(0.002)
    tau = session.sim.sensors().tau
    assert tau == pytest.approx((1.5, -2.0), abs=1e-9), f"applied torques {tau} are not the offsets"
    assert session.settings()["offsets"] == {"left": 1.5, "right": -2.0}


def test_default_offsets_are_the_papers_miscalibration(session):
    assert session.offsets == (0.0, -0.5)
    assert session.sim.offsets == (0.0, -0.5)


def test_bad_offsets_are_refused_with_the_limit_and_leave_the_sim_alone(session):
    with pytest.raises(FootlabError, match=r"right offset must be within ±20 N m; got inf"):
        session.set_offsets(0.0, float("inf"))
    with pytest.raises(FootlabError, match="left offset must be a number; got 'x'"):
        session.set_offsets("x", 0.0)
    assert session.sim.offsets == (0.0, -0.5)


def test_case_switch_is_live_and_gives_each_cases_structure(session):
    t0 = session.sim.t
    session.advance(100)
    d = session.set_case("sum")
    assert session.sim.case == "sum" and session.case == "sum"
    assert np.allclose(session.sim.K, design("sum").K)
    assert d.I1 == pytest.approx(d.I2), "case 1 splits one integrator equally: I1 = I2"
    d = session.set_case("coupled")
    assert np.allclose(d.K, K_PAPER, rtol=5e-3, atol=2e-3), f"Eq. 9 expected, got {d.K}"
    assert abs(d.I2) > 100 * abs(d.I1), "Eq. 5: each ankle listens mostly to the other's integrator"
    d = session.set_case("robot")
    assert d.D == pytest.approx(1.0) and d.P == pytest.approx(468.0), "Eq. 10"
    assert session.sim.t > t0, "the sim keeps its clock across switches (no restart)"


def test_unknown_case_is_refused_by_name(session):
    with pytest.raises(FootlabError, match="unknown case 'alternate'; choose one of sum, difference"):
        session.set_case("alternate")
    assert session.case == "coupled"


def test_editing_q_and_r_redesigns_k(session):
    base = session.design.K.copy()
    d = session.set_weights(Q=[1, 1, 100, 100], R=[1, 1])
    assert not np.allclose(d.K, base), "a new integrator weight must change K"
    assert np.allclose(session.sim.K, d.K), "the redesign must reach the running sim"
    # LQR is unchanged by scaling Q and R together: an independent check of the plumbing.
    scaled = session.set_weights(Q=[100, 100, 10_000, 10_000], R=[100, 100])
    assert np.allclose(scaled.K, d.K, rtol=1e-6), "K(cQ, cR) must equal K(Q, R)"


def test_weights_use_the_cases_own_state_size(session):
    session.set_case("sum")  # native state theta, theta_dot, a_sum; one input
    d = session.set_weights(Q=[1, 1, 4, 1e6], R=[2, 1e6])  # the 4th Q and 2nd R are unused
    want = design("sum", Q=[1, 1, 4], R=[2]).K
    assert np.allclose(d.K, want)


def test_out_of_range_weights_are_refused_and_k_is_kept(session):
    before = session.design.K.copy()
    with pytest.raises(FootlabError, match=r"Q\[0\] must be from 1e-06 to 1e\+06; got 0.0"):
        session.set_weights(Q=[0, 1, 1, 1])
    with pytest.raises(FootlabError, match="R diagonal must have 2 entries; got 1"):
        session.set_weights(R=[1])
    assert np.array_equal(session.design.K, before) and np.array_equal(session.sim.K, before)


def test_custom_gain_text_and_its_errors():
    K = parse_gain("468 185 0.001 -0.998; 468, 185, -0.998, 0.001")
    assert np.allclose(K, K_PAPER)
    with pytest.raises(
        FootlabError, match=r"K needs 8 numbers \(2 rows: theta, theta_dot, a_left, a_right\); got 3"
    ):
        parse_gain("1 2 3")
    with pytest.raises(FootlabError, match="K must be numbers"):
        parse_gain("1 2 3 4 5 6 7 x")


def test_unstable_custom_gain_is_flagged_then_falls_and_is_reset(session):
    d = session.set_custom_gain(np.zeros((2, 4)))
    assert not d.stable and "unstable" in d.warning
    assert "UNSTABLE" in design_markdown(d)
    session.advance(4000)  # the upright pendulum falls in ~1.5 s without feedback
    notices = session.frame().notices
    assert session.falls >= 1, "an uncontrolled biped must fall"
    assert any(n.startswith("The biped fell") for n in notices), notices
    session.advance(1000)  # auto-reset 0.5 s after the fall
    assert any(e["kind"] == "reset" for e in session.events)


def test_sum_case_leaves_the_feet_apart_and_coupled_brings_them_together():
    """Case 1 on the MuJoCo biped: the summed torque returns to zero, so the torques settle
    at ±Δd / 2 (Δd = d_left - d_right = 0.5 N m) and, each foot carrying -τ, the CoPs at
    ∓Δd / (2 load): left behind right by Δd / load (~3.6 mm). Case 4 brings both to the ankle."""
    s = LabSession("sum", case="sum")
    s.advance(8000)
    p = s.plots()
    diff = (p["cop_left"] - p["cop_right"])[-1]
    load = s.sim.sensors().feet["left"].load
    want = -(0.0 - (-0.5)) / load
    assert diff == pytest.approx(want, rel=0.1), f"CoP gap {diff * 1e3:.2f} mm, want {want * 1e3:.2f} mm"
    assert abs(p["cop_joint"][-1]) < 2e-4
    c = LabSession("coupled")
    c.advance(8000)
    q = c.plots()
    assert abs(q["cop_left"][-1] - q["cop_right"][-1]) < 3e-4, "case 4 aligns the feet's CoPs"


def test_plot_window_is_ten_seconds_of_sim_time(session):
    session.set_paused(False)
    for _ in range(600):  # 15 s in 25 ms ticks, as the worker does
        session.advance(25)
    p = session.plots()
    assert set(p) == set(SERIES)
    t = p["t"]
    assert t[-1] - t[0] <= 10.0 + 1e-9 and t[-1] - t[0] > 9.9
    assert np.all(np.diff(t) > 0)


def test_pause_and_single_step(session):
    session.set_paused(True)
    t = session.sim.t
    assert session.advance(100) == 0 and session.sim.t == t
    session.step()
    assert session.sim.t == pytest.approx(t + 0.01)


def test_time_scale_limits(session):
    session.set_time_scale(0.25)
    with pytest.raises(FootlabError, match="time scale must be from 0.05 to 2; got 5.0"):
        session.set_time_scale(5)
    assert session.time_scale == 0.25


def test_push_and_scenarios(session):
    session.push(60.0)
    session.advance(300)
    assert session.sim.sensors().theta > 1e-3, "a forward push leans the body forward"
    session.set_scenario("removed_support", "right")
    session.advance(50)
    assert session.sim.sensors().feet["right"].contact == "air"
    session.set_scenario("none")
    with pytest.raises(FootlabError, match="unknown scenario 'lava'"):
        session.set_scenario("lava")
    with pytest.raises(FootlabError, match=r"push force must be within ±500 N; got 1000.0"):
        session.push(1000)


def test_compare_runs_the_four_cases_on_the_linear_model(session):
    res = session.compare()
    assert set(res) == {"sum", "difference", "independent", "coupled"}
    load = session.params.linear_params().foot_load(2)
    gap = res["sum"]["cop_left"][-1] - res["sum"]["cop_right"][-1]
    assert gap == pytest.approx(-0.5 / load, rel=0.05), "case 1: CoPs Δd / load apart (left behind)"
    assert abs(res["coupled"]["cop_left"][-1] - res["coupled"]["cop_right"][-1]) < 1e-5
    assert abs(res["independent"]["cop_left"][-1]) > 0.05, "case 3's CoPs run off the feet"


def test_gain_map_places_each_case(session):
    g = session.gain_map()
    assert g["sum"][0] == pytest.approx(g["sum"][1])
    assert g["independent"][1] == 0.0
    assert g["coupled"][1] == pytest.approx(-0.998, abs=2e-3)
    svg = gain_map_svg(g)
    assert svg.startswith("<svg") and svg.count("<circle") == 6  # 5 cases and the ring


def test_export_csv_and_json(session):
    session.advance(500)
    name, body = session.export("csv")
    lines = body.decode().splitlines()
    assert name.endswith(".csv") and lines[0].startswith("# footlab lab export; settings: ")
    assert lines[1].split(",") == [*SERIES, "contact_left", "contact_right"]
    assert len(lines) - 2 == len(session.history.view())
    name, body = session.export("json")
    doc = json.loads(body)
    assert doc["settings"]["case"] == "coupled" and doc["settings"]["offsets"]["right"] == -0.5
    assert len(doc["series"]["t"]) == len(doc["series"]["cop_left"]) == len(doc["series"]["contact_left"])
    with pytest.raises(FootlabError, match="export format must be csv or json; got 'xml'"):
        session.export("xml")


def test_every_lesson_sets_up_valid_settings(session):
    for les in LESSONS:
        st = les["setup"]
        session.set_case(st["case"])
        session.set_offsets(*st["offsets"])
        session.set_scenario(st["scenario"])
        assert session.case == st["case"]


# -- registry: cap, cleanup, containment -----------------------------------------------------


def test_cap_is_enforced_with_a_message_and_freed_on_close():
    reg = SessionRegistry(cap=2)
    reg.open("a", start=False)
    reg.open("b", start=False)
    with pytest.raises(CapacityError, match="The lab is full: all 2 sessions are in use"):
        reg.open("c", start=False)
    assert reg.full and reg.close("a") and not reg.full
    reg.open("c", start=False)
    assert sorted(reg.sids()) == ["b", "c"]
    assert reg.close("zzz") is False


def test_closing_sessions_frees_them_and_leaks_no_threads():
    reg = SessionRegistry(cap=4, factory=lambda sid: LabSession(sid))
    base = threading.active_count()
    calls = []
    for i in range(8):
        sid = f"s{i}"
        reg.open(sid, render=lambda s, plots: calls.append(s.sid))
        assert wait_for(lambda sid=sid: sid in calls)
        reg.close(sid)
        n = len(calls)
        time.sleep(0.1)
        assert len(calls) == n, "a closed session must not be rendered again"
    assert len(reg) == 0
    assert threading.active_count() <= base + reg.workers, "one scheduler thread at most"
    reg.close_all()
    assert wait_for(lambda: threading.active_count() <= base), "the scheduler outlived close_all"


def test_sessions_run_in_real_time_and_report_rates():
    reg = SessionRegistry(cap=2)
    s = reg.open("rt")
    try:
        assert wait_for(lambda: reg.info()["sessions"][0]["real_time_factor"] is not None, timeout=4)
        info = reg.info()
        row = info["sessions"][0]
        assert info["count"] == 1 and info["cap"] == 2 and row["case"] == "coupled"
        assert row["real_time_factor"] == pytest.approx(1.0, abs=0.1)
        assert row["scene_rate"] >= 30, "the lab's target: scene updates at 30 Hz or more"
        # Rates appear after more than 1 s of ticks on a fixed 31.25 ms beat: 32 ticks, 1.000 s
        # of sim time (the stepping floors to whole 1 ms steps, so it may not be more).
        assert s.sim.t >= 1.0
    finally:
        reg.close_all()


def test_an_exception_in_one_session_is_contained():
    reg = SessionRegistry(cap=2)
    calls = {"n": 0}

    def broken(session, plots):
        calls["n"] += 1
        raise RuntimeError("boom")

    bad = reg.open("bad", render=broken)
    good = reg.open("good")
    try:
        assert wait_for(lambda: bad.errors >= 3)
        t = good.sim.t
        assert wait_for(lambda: good.sim.t > t + 0.3), "the healthy session must keep running"
        assert good.errors == 0
        assert bad.sim.t > 0, "the failing session still steps"
    finally:
        reg.close_all()
