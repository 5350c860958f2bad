"""The lab's session logic without a browser: controls reach the MuJoCo sim, designs follow
Q and R, the registry keeps its cap and frees what it is given back, faults stay inside
one session."""

from __future__ import annotations

import json
import math
import threading
import time

import numpy as np
import pytest
from lab_client import wait_for

from footlab.server.content import LESSONS, design_markdown, foot_load, lesson_text
from footlab.server.scheduler import CapacityError, SessionRegistry
from footlab.server.session import SERIES, UNITS, LabSession, parse_gain
from footlab.sim.checks import FootlabError, check_range
from footlab.sim.design import K_PAPER, design


@pytest.fixture
def session():
    return LabSession("t")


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
    with pytest.raises(FootlabError, match=r"right offset must be finite and from -20 to 20 N m; got inf"):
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
    with pytest.raises(FootlabError, match="unknown case 'alternate'; choose one of 'sum', 'difference'"):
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
    with pytest.raises(FootlabError, match=r"Q\[0\] must be finite and from 1e-06 to 1e\+06; got 0.0$"):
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
    with pytest.raises(FootlabError, match="K must be numbers; 'x' is not one"):
        parse_gain("1 2 3 4 5 6 7 x")
    with pytest.raises(FootlabError, match="K must be 8 numbers; got 1000001 characters of text"):
        parse_gain("1" * 1_000_001)


def test_an_unstable_custom_gain_falls_once_and_the_session_stops_until_reset(session):
    d = session.set_custom_gain(np.zeros((2, 4)))
    assert not d.stable and "unstable" in d.warning
    assert "UNSTABLE" in design_markdown(d)
    for _ in range(200):  # 5 s in ticks: the upright pendulum falls in ~1.5 s without feedback
        session.advance(25)
    notices = session.frame().notices
    assert session.falls == 1, f"{session.falls} falls: it must stop at the first, not loop"
    assert session.paused and "the controller is unstable" in session.stopped
    assert any("Stopped: the controller is unstable" in n and "Press Reset" in n for n in notices), notices
    assert not any(e["kind"] == "reset" for e in session.events), "no automatic reset"
    assert session.frame().stopped == session.stopped
    session.set_paused(False)  # Run after a stop resets first
    assert session.stopped is None and not session.paused and session.events[-1]["kind"] == "reset"


def test_a_removed_support_stops_after_the_first_fall_and_a_stable_design_resets_itself():
    s = LabSession("rm")
    s.set_scenario("removed_support", "right")
    for _ in range(200):
        s.advance(25)
    assert s.falls == 1 and "cannot stand" in s.stopped, (s.falls, s.stopped)
    s.reset()
    assert s.stopped is None and not s.paused
    s.set_scenario("none")
    s.push(150.0)  # a stable design knocked over resets itself and carries on
    for _ in range(200):
        s.advance(25)
    assert s.falls >= 1 and s.stopped is None and any(e["kind"] == "reset" for e in s.events)
    s.set_pause_on_fall(True)
    s.push(150.0)
    for _ in range(200):
        s.advance(25)
    assert s.stopped == "pause on fall is on" and s.paused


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
    with pytest.raises(FootlabError, match="time scale must be finite and from 0.05 to 2; got 5.0$"):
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
    with pytest.raises(FootlabError, match=r"push force must be finite and from -200 to 200 N; got 1000.0$"):
        session.push(1000)


def test_compare_runs_the_four_cases_on_the_linear_model(session):
    res = session.compare()
    assert set(res) == {"sum", "difference", "independent", "coupled"}
    load = session.params.linear_params().foot_load(2)
    gap = res["sum"]["cop_left"][-1] - res["sum"]["cop_right"][-1]
    assert gap == pytest.approx(-0.5 / load, rel=0.05), "case 1: CoPs Δd / load apart (left behind)"
    assert abs(res["coupled"]["cop_left"][-1] - res["coupled"]["cop_right"][-1]) < 1e-5
    for case in ("sum", "difference", "coupled"):
        assert res[case]["leaves_foot"] is None


def test_compare_cuts_case_3_where_a_cop_leaves_the_foot_at_the_time_of_eq_6(session):
    """The torque difference of case 3 grows as Δd (1 + t_s (I2 - I1))^k (Eq. 6); each CoP
    is half of it over the foot's load, so a CoP reaches an edge (L / 2) when it is load x L."""
    p = session.params.linear_params()
    st = design("independent", p).structure
    k = math.log(p.foot_load(2) * p.foot_length / 0.5) / math.log(1 + p.ts * (st.I2 - st.I1))
    r = session.compare()["independent"]
    # within 20 ms: the sum's offset adds a common shift of ~2 mm to both CoPs
    assert r["leaves_foot"] == pytest.approx(k * p.ts, abs=0.02), (r["leaves_foot"], k * p.ts)
    assert r["foot"] in ("left", "right")
    shown = np.concatenate([r["cop_left"], r["cop_right"]])
    assert np.nanmax(np.abs(shown)) <= p.foot_length / 2, "no CoP beyond the foot is ever shown"
    assert np.isnan(r["cop_left"][r["t"] > r["leaves_foot"]]).all()


def test_settings_changes_are_events_once_each(session):
    session.set_case("sum")
    session.set_case("sum")  # no change: no event
    session.set_offsets(0.0, -1.0)
    for v in np.linspace(-1.0, -2.0, 20):  # a slider drag is one event
        session.set_offsets(0.0, v)
    session.push(15.0)
    session.set_scenario("short_foot", "left")
    session.set_weights(Q=[1, 1, 2, 1])
    kinds = [e["kind"] for e in session.events]
    assert kinds.count("case") == 1 and kinds.count("offsets") == 1 and kinds.count("push") == 1
    assert kinds.count("scenario") == 1 and kinds.count("weights") == 1
    ev = {e["kind"]: e for e in session.events}
    assert ev["case"]["value"] == "sum" and ev["offsets"]["value"] == [0.0, -2.0]
    assert ev["push"]["value"] == 15.0 and (ev["scenario"]["value"], ev["scenario"]["foot"]) == (
        "short_foot",
        "left",
    )
    assert session.support["left"] == pytest.approx((-0.02, 0.05)) and session.support["right"] == (
        -0.05,
        0.05,
    )


def test_a_scheduled_push_acts_at_its_time_and_shows_while_it_acts(session):
    session.schedule_push(0.5, -30.0)
    session.advance(499)
    assert session.frame().push == 0.0
    session.advance(2)
    assert session.frame().push == -30.0 and session.sim.sensors().theta < 0.01
    session.advance(300)
    assert session.frame().push == -30.0, "a 0.1 s push stays in view for 0.5 s"
    session.advance(300)
    assert session.frame().push == 0.0 and session.sim.sensors().theta < 0, "pushed backward"


def test_gui_numbers_are_checked_with_short_messages():
    """The one checker (sim.checks.check_range) on what a browser may send."""
    assert check_range("x", 3, 0, 5) == 3.0
    for bad, msg in (
        ("x" * 10_000_000, r"x must be a number; got 'x{36}\.\.\.$"),
        (10**400, r"x must be a number; got 10{36}\.\.\.$"),
        (float("nan"), "x must be finite and from 0 to 5; got nan"),
        (1e308, r"x must be finite and from 0 to 5; got 1e\+308"),
        ([1], r"x must be a number; got \[1\]"),
    ):
        with pytest.raises(FootlabError, match=msg):
            check_range("x", bad, 0, 5)


def test_export_carries_every_samples_settings_the_events_and_units(session):
    for _ in range(20):  # 0.5 s in the scheduler's ticks
        session.advance(25)
    session.set_case("sum")
    session.set_offsets(0.0, -1.0)
    session.push(20.0)
    for _ in range(20):
        session.advance(25)
    name, body = session.export("csv")
    lines = body.decode().splitlines()
    assert name.startswith("footlab-") and name.endswith("-coupled+sum-t0-1s.csv"), name
    assert lines[0].startswith("# footlab lab export: run started ") and "cases coupled, sum" in lines[0]
    assert lines[1].startswith("# settings now: ")
    assert lines[2] == "# units: " + "; ".join(f"{k} [{v}]" for k, v in UNITS.items())
    events = [ln for ln in lines if ln.startswith("# event")]
    assert any('case (value="sum")' in e for e in events) and any("push" in e for e in events), events
    header = next(ln for ln in lines if not ln.startswith("#"))
    assert header.split(",") == [
        *SERIES,
        "contact_left",
        "contact_right",
        "case",
        "offset_left",
        "offset_right",
        "push",
        "scenario",
    ]
    rows = [ln.split(",") for ln in lines[lines.index(header) + 1 :]]
    assert len(rows) == len(session.history.view())
    cases = [r[9] for r in rows]
    t = [float(r[0]) for r in rows]
    switch = next(i for i, c in enumerate(cases) if c == "sum")
    assert set(cases[:switch]) == {"coupled"} and set(cases[switch:]) == {"sum"}, "the case of each sample"
    assert t[switch - 1] <= 0.5 < t[switch] <= 0.55, "the first sample after the switch"
    assert any(float(r[12]) == 20.0 for r in rows) and rows[-1][11] == "-1"
    name, body = session.export("json")
    doc = json.loads(body)
    assert doc["run"]["cases"] == ["coupled", "sum"] and doc["units"] == UNITS
    assert doc["settings"]["case"] == "sum" and doc["settings"]["offsets"]["right"] == -1.0
    assert len(doc["series"]["t"]) == len(doc["series"]["case"]) == len(doc["series"]["contact_left"])
    assert [e["kind"] for e in doc["events"]].count("case") == 1
    with pytest.raises(FootlabError, match="unknown export format 'xml'; choose one of 'csv', 'json'"):
        session.export("xml")


def run_lesson(i: int, seconds: float) -> LabSession:
    """Lesson ``i``'s setup as the Tour's button calls it, then ``seconds`` of sim time in ticks."""
    s = LabSession(f"lesson{i}")
    st = LESSONS[i]["setup"]
    s.setup(st["case"], st["offsets"], st.get("scenario"), st.get("foot", "right"), st.get("push"))
    for _ in range(int(seconds / 0.025)):
        s.advance(25)
    return s


def test_lesson_1_leaves_the_feet_apart_by_the_offset_over_the_load():
    """Case 1: the summed torque returns to zero, so the torques settle at ±Δd / 2 and each
    CoP at ∓Δd / (2 load); the lesson's text promises the same numbers."""
    s = run_lesson(0, 8.0)
    load = foot_load(s.params)
    want = (0.0 - (-2.0)) / (2 * load)
    f = s.frame()
    assert f.cop["left"] == pytest.approx(-want, rel=0.05) and f.cop["right"] == pytest.approx(want, rel=0.05)
    assert abs(f.cop_joint) < 2e-4
    assert f"{-want * 1e3:.1f}".replace("-", "−") in lesson_text(0, s.params)


def test_lesson_2_leans_the_body_and_moves_both_cops_together():
    """Case 2 equalises the torques; their sum keeps the offset: θ = Σd / (2P - m g l)."""
    s = run_lesson(1, 8.0)
    b, P = s.params.balance, s.design.P
    theta = (0.0 - 2.0) / (2 * P - b.ml * b.g)
    f = s.frame()
    assert f.theta == pytest.approx(theta, rel=0.05)
    assert abs(f.cop["left"] - f.cop["right"]) < 3e-4
    assert f.cop_joint == pytest.approx(b.ml * b.g * theta / (2 * foot_load(s.params)), rel=0.05)
    assert f"{theta * 1e3:.1f}".replace("-", "−") in lesson_text(1, s.params)


def test_lesson_3_rocks_the_left_foot_onto_its_heel_and_the_right_onto_its_toe_in_5_s():
    s = run_lesson(2, 5.0)
    ev = {(e["kind"], e["foot"]): e["t"] for e in s.events if e["kind"] in ("toe_lift", "heel_lift")}
    assert ("toe_lift", "left") in ev and ("heel_lift", "right") in ev, list(s.events)
    z = max(abs(p) for p in design("independent", s.params.balance).structure.poles)
    t_edge = s.params.balance.ts * math.log(2 * foot_load(s.params) * 0.05 / 0.5) / math.log(z)
    assert ev[("toe_lift", "left")] == pytest.approx(t_edge, abs=0.5), "Eq. 6's growth to the edge"


def test_lesson_4_brings_both_cops_to_the_ankle_despite_the_miscalibration():
    s = run_lesson(3, 8.0)
    f = s.frame()
    assert abs(f.cop["left"]) < 3e-4 and abs(f.cop["right"]) < 3e-4 and abs(f.cop_joint) < 3e-4


def test_lesson_5_puts_the_cut_foots_cop_on_its_shortened_heel():
    s = run_lesson(4, 5.0)
    edge = [e for e in s.events if e["kind"] == "edge"]
    heel = -s.params.foot_length / 2 + 0.03
    assert edge and edge[0]["foot"] == "left" and edge[0]["edge"] == "heel", list(s.events)
    assert edge[0]["cop"] == pytest.approx(heel, abs=1e-3)
    assert 3.0 <= edge[0]["t"] <= 4.0, "within a second of the lesson's push at 3 s"
    assert s.falls == 0


def test_lesson_6_falls_once_and_stops_with_its_reason():
    s = run_lesson(5, 4.0)
    assert s.falls == 1 and s.stopped is not None and "cannot stand" in s.stopped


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
        assert wait_for(lambda sid=sid: sid in calls, 5.0)
        reg.close(sid)
        n = len(calls)
        time.sleep(0.1)
        assert len(calls) == n, "a closed session must not be rendered again"
    assert len(reg) == 0
    assert threading.active_count() <= base + 1, "one scheduler thread at most"
    reg.close_all()
    assert wait_for(lambda: threading.active_count() <= base, 5.0), "the scheduler outlived close_all"


def test_sessions_report_their_rates():
    """The registry reports each session's real-time factor and scene rate once it has a
    second of history (how fast they are is for benchmarks/sessions.py, not this suite)."""
    reg = SessionRegistry(cap=2)
    reg.open("rt")
    try:
        assert wait_for(lambda: reg.info()["sessions"][0]["real_time_factor"] is not None, timeout=10)
        info = reg.info()
        row = info["sessions"][0]
        assert info["count"] == 1 and info["cap"] == 2 and row["case"] == "coupled"
        assert row["real_time_factor"] > 0 and row["scene_rate"] > 0
        assert row["frames_merged"] == 0, "no browser: no frame merged into one waiting for it"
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
        assert wait_for(lambda: bad.errors >= 3, 5.0)
        t = good.sim.t
        assert wait_for(lambda: good.sim.t > t + 0.3, 5.0), "the healthy session must keep running"
        assert good.errors == 0
        assert bad.sim.t > 0, "the failing session still steps"
    finally:
        reg.close_all()
