"""The lab's GUI over its real WebSocket: a headless client (``lab_client``) sends what a
browser's widgets send, with any value (as a student, or an attacker speaking viser's
protocol, can), to the real viser server, the real Panels and the real MuJoCo session.

Bad values never reach a traceback and are never echoed whole; a diverging K stops after
one fall; the Tour's, Compare's, custom K's and Export's buttons do what they say."""

from __future__ import annotations

import csv
import logging
import math
import re
import time

import numpy as np
import pytest
from lab_client import LabClient, wait_for
from live_server import free_port

from footlab.server.lab import Lab
from footlab.server.session import LabSession
from footlab.sim.design import design

BIG = 10 * 1024 * 1024  # a 10 MiB string
MAX_MESSAGE = 400  # characters a notification may carry: enough for any message, never the input


@pytest.fixture(scope="module")
def lab():
    lab = Lab(max_sessions=4, port=free_port())
    yield lab
    lab.stop()


@pytest.fixture
def tab(lab):
    """(client, session) of one fresh headless tab."""
    c = LabClient(lab.port, lab.registry.reserve())
    c.widget("Controller case")
    end = time.monotonic() + 20
    while time.monotonic() < end and not lab.views:
        time.sleep(0.05)
    view = max(lab.views.values(), key=lambda v: v.client.client_id)
    yield c, view.session
    c.close()
    end = time.monotonic() + 5
    while time.monotonic() < end and view.session.sid in lab.registry.sids():
        time.sleep(0.05)


def no_traceback(caplog, capfd) -> None:
    out, err = capfd.readouterr()
    logged = "\n".join(r.getMessage() + (r.exc_text or "") for r in caplog.records)
    for text in (out, err, logged):
        assert "Traceback" not in text and "Task exception" not in text, text[:2000]
        assert len(text) < 20_000, f"{len(text)} characters logged: the input was echoed"


@pytest.mark.parametrize("value", [1e308, 9223372036854775807, float("nan"), "0.5", None, [1, 2]])
def test_a_weight_beyond_its_slider_is_refused_with_a_short_message(tab, value, caplog, capfd):
    caplog.set_level(logging.INFO)
    c, s = tab
    q = c.widget("log10 Q θ")
    since = len(c.snapshot())
    c.send(q, value)
    notes = c.wait(lambda _: [n for n in c.notifications(since) if n["title"] == "Not applied"])
    body = notes[0]["body"]
    assert body.startswith("log10 Q θ must be") and len(body) < MAX_MESSAGE, body
    assert s.Q == (1.0, 1.0, 1.0, 1.0), "a refused weight must not reach the design"
    assert c.wait(lambda _: 0.0 in c.updates(q, "value", since)), (
        "the slider is put back to the session's value"
    )
    no_traceback(caplog, capfd)


def test_a_10_mib_string_as_a_slider_value_is_refused_and_not_logged(tab, caplog, capfd):
    caplog.set_level(logging.INFO)
    c, s = tab
    since = len(c.snapshot())
    c.set("Left offset (N m)", "x" * BIG)
    notes = c.wait(lambda _: [n for n in c.notifications(since) if n["title"] == "Not applied"])
    assert notes[0]["body"] == "left offset must be finite and from -20 to 20 N m; got nan", notes[0]["body"]
    assert s.offsets == (0.0, -0.5)
    no_traceback(caplog, capfd)


def test_an_unknown_case_and_a_bad_k_text_are_not_echoed_whole(tab, caplog, capfd):
    caplog.set_level(logging.INFO)
    c, s = tab
    since = len(c.snapshot())
    c.set("Controller case", "z" * (4 * 1024 * 1024))
    c.set("Custom K (8 numbers)", "1 " * (2 * 1024 * 1024))
    c.set("Use custom K", True)
    notes = c.wait(
        lambda _: (
            len([n for n in c.notifications(since) if n["title"] == "Not applied"]) >= 2
            and c.notifications(since)
        )
    )
    bodies = [n["body"] for n in notes if n["title"] == "Not applied"]
    assert any(b.startswith("unknown case 'zzz") and b.endswith("'robot', 'custom'") for b in bodies), bodies
    assert any("K must be 8 numbers; got 4194304 characters" in b for b in bodies), bodies
    assert all(len(b) < MAX_MESSAGE for b in bodies), [len(b) for b in bodies]
    assert s.case == "coupled"
    no_traceback(caplog, capfd)


def test_a_diverging_custom_k_falls_once_and_stops_until_reset(tab):
    c, s = tab
    after = c.widget("Reset after the fall")
    since = len(c.snapshot())
    c.set("Custom K (8 numbers)", "0 0 0 0 0 0 0 0")
    c.set("Use custom K", True)
    assert wait_for(lambda: s.case == "custom", 5)
    assert wait_for(lambda: s.stopped is not None, 10), "K = 0 cannot hold the upright pendulum"
    assert "unstable" in s.stopped and s.paused
    assert c.wait(lambda _: True in c.updates(after, "visible", since)), "a Reset button appears"
    falls = s.falls
    time.sleep(1.5)  # three auto-reset delays: a looping lab would have fallen again
    assert s.falls == falls == 1, f"{s.falls} falls: the lab must stop at the first"
    c.send(after, True)
    assert wait_for(lambda: s.stopped is None and not s.paused, 5), "Reset ends the stop"


def test_a_custom_k_typed_in_runs_as_typed(tab):
    c, s = tab
    c.set("Custom K (8 numbers)", "468 185 0.001 -0.998; 468, 185, -0.998, 0.001")
    c.set("Use custom K", True)
    assert wait_for(lambda: s.case == "custom", 5)
    want = np.array([[468, 185, 0.001, -0.998], [468, 185, -0.998, 0.001]])
    assert np.array_equal(s.sim.K, want), s.sim.K
    assert any(e["kind"] == "custom_K" and e["value"] == want.tolist() for e in s.events)


def test_the_tours_setup_button_runs_the_lessons_experiment(tab):
    """Lesson 5 (the shortened foot): the button sets case, offsets and the cut, resets, and the
    scheduled backward push drives the cut foot's CoP onto its shortened heel edge."""
    c, s = tab
    nxt = c.widget("Next lesson")
    for _ in range(4):
        c.send(nxt, True)
    time.sleep(0.3)
    c.set("Set up this experiment", True)
    assert wait_for(lambda: s.case == "sum" and s.scenario is not None, 5), (s.case, s.scenario)
    assert s.offsets == (0.0, -2.0) and (s.scenario.kind, s.scenario.foot) == ("short_foot", "left")
    heel = -s.params.foot_length / 2 + s.scenario.heel_cut
    edge = wait_for(lambda: [e for e in s.events if e["kind"] == "edge" and e["foot"] == "left"], 15)
    assert edge and edge[0]["edge"] == "heel", list(s.events)
    assert abs(edge[0]["cop"] - heel) < 1.5e-3, (
        f"the left CoP {edge[0]['cop']} m should be at the cut heel {heel} m"
    )
    case = c.widget("Controller case")
    assert "sum" in c.updates(case, "value"), "the case selector shows the lesson's case"


def test_compare_reports_each_case_and_never_a_cop_beyond_the_foot(tab):
    """Case 3 leaves the foot at the time Eq. 6 gives: the torque difference grows as
    Δd (1 + t_s (I2 - I1))^k, and a CoP reaches an edge when it is load x foot length."""
    c, s = tab
    since = len(c.snapshot())
    c.set("Compare the four cases", True)
    texts = c.wait(lambda _: [t for t in c.texts(since) if "leaves the foot" in t], 30)
    text = texts[-1]
    params = s.params.linear_params()
    st = design("independent", params).structure
    z = 1 + params.ts * (st.I2 - st.I1)
    load = params.foot_load(2)
    k = math.log(load * params.foot_length / abs(s.offsets[0] - s.offsets[1])) / math.log(z)
    want = k * params.ts
    got = float(text.split("leaves the foot at ")[1].split(" s")[0])
    assert abs(got - want) < 0.06, f"leaves at {got} s, Eq. 6 gives {want:.3f} s"
    assert "(the linear model no longer applies)" in text
    values = [float(v.replace("−", "-")) for v in re.findall(r"([−+]?\d+\.\d+) mm", text)]
    assert values and max(abs(v) for v in values) <= params.foot_length / 2 * 1e3, text


def test_export_downloads_the_run_with_its_events_and_units(tab):
    c, s = tab
    c.set("Controller case", "sum")
    assert wait_for(lambda: s.case == "sum", 5)
    c.set("Right offset (N m)", -1.0)
    c.set("Push forward", True)
    time.sleep(0.5)
    since = len(c.snapshot())
    c.set("Download CSV", True)
    start = c.wait(lambda msgs: [m for m in msgs[since:] if m.get("type") == "FileTransferStartDownload"])[0]
    parts = c.wait(
        lambda msgs: (
            (
                p := [
                    m
                    for m in msgs
                    if m.get("type") == "FileTransferPart" and m["transfer_uuid"] == start["transfer_uuid"]
                ]
            )
            and len(p) == start["part_count"]
            and p
        )
    )
    body = b"".join(p["content"] for p in sorted(parts, key=lambda p: p["part_index"])).decode()
    assert start["filename"].startswith("footlab-") and "coupled+sum" in start["filename"], start["filename"]
    assert start["filename"].endswith("s.csv")
    lines = body.splitlines()
    assert any(ln.startswith("# units: t [s]; cop_left [m forward of the left ankle]") for ln in lines)
    events = [ln for ln in lines if ln.startswith("# event")]
    assert any('case (value="sum")' in ln for ln in events), events
    assert any("offsets" in ln and "-1.0" in ln for ln in events), events
    assert any("push" in ln and "value=20.0" in ln for ln in events), events
    rows = list(csv.DictReader(ln for ln in lines if not ln.startswith("#")))
    assert {r["case"] for r in rows} == {"coupled", "sum"}, "each sample says which case ran"
    assert any(r["offset_right"] == "-1" for r in rows) and any(float(r["push"]) == 20.0 for r in rows)


def test_lesson_setups_outside_the_gui_keep_the_session_valid():
    """``LabSession.setup`` with each lesson's own setup (as the Tour's button calls it)."""
    from footlab.server.content import LESSONS

    s = LabSession("l")
    for les in LESSONS:
        st = les["setup"]
        s.setup(st["case"], st["offsets"], st.get("scenario"), st.get("foot", "right"), st.get("push"))
        assert s.case == st["case"] and s.offsets == tuple(st["offsets"])
        assert (s.scenario is None) == (st.get("scenario") is None)


def test_the_readouts_build_and_draw_on_a_servers_gui_with_no_client():
    """The read-only part (status, readout, force plate, plots, design) on ``server.gui``, as
    a presenter's broadcast view would build it: no ClientHandle, no notification, no
    download; it draws what changes and nothing when nothing does."""
    import viser

    from footlab.server.readouts import Readouts

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        s = LabSession("presenter")
        ro = Readouts(server.gui, s, large=True)
        ro.add_design()
        ops: list = []
        ro.draw(s, s.frame(), ops.append)
        sent = {id(h) for h, _, _ in ops}
        for h in (ro.status, ro.readout, ro.plate, ro.map, ro.poles, ro.design_md):
            assert id(h) in sent, f"{h} not drawn"
        s.set_paused(True)
        ro.draw(s, s.frame(), [].append)  # the status says paused
        again: list = []
        ro.draw(s, s.frame(), again.append)
        assert again == [], "a paused session sends nothing more"
        s.set_paused(False)
        for _ in range(40):
            s.advance(25)
        moving: list = []
        ro.draw(s, s.frame(), moving.append)
        assert any(h is ro.plot_cop and prop == "data" for h, prop, _ in moving)
    finally:
        server.stop()


def test_the_event_log_shows_the_last_six_events_newest_first_through_every_change():
    """The log is formatted again only when an event comes or replaces the last (a slider
    drag coalesces into one): each time it reads as the session's last six events."""
    import viser

    from footlab.server.readouts import Readouts, event_text

    def expected(s: LabSession) -> str:
        ev = list(s.events)[-6:]
        return (
            ""
            if not ev
            else "**Events** (sim time): "
            + "; ".join(f"{e['t']:.2f} s {event_text(e)}" for e in reversed(ev))
        )

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        s = LabSession("log")
        ro = Readouts(server.gui, s)
        assert ro.events_text(s) == ""
        seen, replaced, last = set(), 0, (0, "")
        for i in range(12):
            if i % 3 == 2:
                s.set_time_scale(0.5 if i % 2 else 1.0)  # a new event, or one replacing the last
            else:
                s.set_weights([1.0 + i, 1.0, 1.0, 1.0], [1.0, 1.0])
            s.advance(50 if i % 4 else 400)  # 0.05 s: a drag goes on; 0.4 s: a new one
            text = ro.events_text(s)
            assert text == expected(s) and ro.events_text(s) == text
            replaced += len(s.events) == last[0] and text != last[1]
            seen.add(text)
            last = (len(s.events), text)
        assert len(seen) > 6 and replaced, "the log followed new events and replaced ones"
    finally:
        server.stop()


def test_each_plot_gets_its_series_thinned_and_scaled_and_its_range_from_every_sample():
    """What the plots are sent (as the wire casts it), against the session's own window
    through ``decimate`` and ``extent``."""
    import viser

    from footlab.server import wire
    from footlab.server.plots import decimate, extent
    from footlab.server.readouts import PLOT_POINTS, Readouts
    from footlab.server.session import SAMPLE_DT

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        s = LabSession("plots")
        ro = Readouts(server.gui, s)
        thinned = 0
        for i in range(4):  # to 14 s: the window full and thinned; a push moves the ranges
            if i == 2:
                s.push(40.0)
            for _ in range(112):  # 3.5 s in the scheduler's ticks (a plot sample per tick at most)
                s.advance(int(round(1 / 32 / s.sim.ts)))
            ops: list = []
            ro.draw(s, s.frame(), ops.append)
            sent = {id(h): v for h, prop, v in ops if prop == "data"}
            p = s.plots()
            plots = (
                (ro.plot_cop, 1e3, ("cop_left", "cop_right", "cop_joint"), "cop"),
                (ro.plot_tau, 1.0, ("tau_left", "tau_right"), "tau"),
                (ro.plot_theta, 1e3, ("theta",), "theta"),
            )
            for handle, scale, names, key in plots:
                ys = tuple(p[n] * scale for n in names)
                want = decimate(p["t"], ys, PLOT_POINTS, SAMPLE_DT)
                got = wire._caster(handle, "data")(sent[id(handle)])  # as it goes out
                assert len(got) == len(want) and len(want[0]) <= PLOT_POINTS + 1
                thinned += len(want[0]) < len(p["t"])
                for g, w in zip(got, want):
                    assert g.dtype == np.float32 and g.flags.c_contiguous
                    assert np.array_equal(g, w.astype(np.float32), equal_nan=True)
                lo, hi = extent(*ys)
                ax = ro._axes[key]
                assert ax.lo <= lo and hi <= ax.hi, f"{key}: [{lo}, {hi}] outside [{ax.lo}, {ax.hi}]"
        assert thinned, "the window was never thinned: the test did not reach decimation"
    finally:
        server.stop()


def test_a_frame_drawn_as_its_tab_closes_is_dropped_without_a_warning(lab, tab):
    """viser marks a closed connection's buffer done before the lab hears of the disconnect;
    a frame the scheduler flushes in between is dropped, not queued (viser would warn that
    it can never be delivered)."""
    import warnings

    view = next(v for v in lab.views.values() if v.session is tab[1])
    buffer = view.client._websock_connection.get_message_buffer()
    done, buffer.done = buffer.done, True  # the connection has just closed
    try:
        view.scene.resend()  # the next frame sends every marker again: it has something to queue
        view.render(view.session, True)
        before = buffer.message_counter
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            view.flush()
        assert buffer.message_counter == before, "a frame was queued on a closed connection"
        assert not [w for w in caught if "closed connection" in str(w.message)], caught
    finally:
        buffer.done = done


@pytest.mark.parametrize(
    "url, other_machines",
    [
        ("http://127.0.0.1:8000/lab/watch/0-a-1/", False),
        ("http://127.8.9.10:8000/lab/watch/0-a-1/", False),
        ("http://[::1]:8000/lab/watch/0-a-1/", False),
        ("http://localhost:8000/lab/watch/0-a-1/", False),
        ("http://LAB.localhost/lab/watch/0-a-1/", False),
        ("http://localhost.:8000/lab/watch/0-a-1/", False),
        ("http://[::ffff:127.0.0.1]:8000/lab/watch/0-a-1/", False),
        ("http://0.0.0.0:8000/lab/watch/0-a-1/", False),
        ("http://[::]:8000/lab/watch/0-a-1/", False),
        ("http://192.168.1.10:8000/lab/watch/0-a-1/", True),
        ("http://[fd00::2]:8000/lab/watch/0-a-1/", True),
        ("https://lab.example.org/lab/watch/0-a-1/", True),
        ("http://localhost.example.org/lab/watch/0-a-1/", True),
        ("http://[abc/lab/watch/0-a-1/", False),  # a Host no browser sends: urlsplit raises
        ("http://]x[/lab/watch/0-a-1/", False),
        ("/lab/watch/0-a-1/", False),  # no origin at all
    ],
)
def test_a_watch_link_only_this_machine_can_open_says_so_and_gets_no_qr_code(url, other_machines):
    """A page opened at 127.0.0.1 gets watch links at 127.0.0.1: on a phone that names the
    phone. Such a link says how to get one that works, and its QR code is left out."""
    from footlab.server.gui import reachable, share_text

    assert reachable(url) is other_machines
    text = share_text(url)
    assert f"[{url}]({url})" in text
    assert ("Only this computer can open it" in text) is not other_machines
    assert other_machines or "--host 0.0.0.0" in text


@pytest.mark.parametrize("host", ["[abc", "]x[", "a:b:c", ""])
def test_a_page_origin_no_browser_sends_still_gets_its_session(lab, host, caplog, capfd):
    """The watch link is built from the Host the page's request carried (the proxy passes it
    to the worker as the session path's origin segment). A client may send any Host: its
    session still opens, with its link and no QR code where the host is no host."""
    from footlab.server.connections import origin_segment

    c = LabClient(lab.port, f"{lab.registry.reserve()}/{origin_segment('http', host)}")
    try:
        c.widget("Controller case")
        c.wait(lambda msgs: any("Watch this session" in str(m) for m in msgs), 20)
        qr = any('class="segno"' in str(m) for m in c.snapshot())
        assert qr is (host == "a:b:c"), "a QR code only where the host names a machine"
    finally:
        c.close()
    no_traceback(caplog, capfd)
