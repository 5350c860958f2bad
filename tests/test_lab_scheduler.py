"""The scheduler survives what one session does wrong: a failing render does not reset
that session's physics, a session that keeps failing is stopped, its place freed and its
viewer told, and nothing one session raises stops the thread the others run on."""

from __future__ import annotations

import threading

from lab_client import wait_for
from live_server import free_port

from footlab.server.scheduler import MAX_ERRORS, STOPPED, SessionRegistry
from footlab.server.session import LabSession


def test_a_failing_render_keeps_the_physics_and_stops_the_session_after_max_errors():
    reg = SessionRegistry(cap=3)
    stopped: list[tuple[str, str]] = []
    times: list[float] = []

    def broken(s, plots):
        times.append(s.sim.t)
        raise RuntimeError("a drawing bug")

    healthy: list[float] = []
    try:
        bad = reg.open("bad", start=False)
        reg.start("bad", broken, on_stop=lambda s, why: stopped.append((s.sid, why)))
        reg.open("good", render=lambda s, plots: healthy.append(s.sim.t))
        assert wait_for(lambda: stopped, 10), "the failing session must be stopped"
        assert stopped == [("bad", STOPPED)]
        assert "bad" not in reg.sids() and not reg.full, "its place is freed"
        assert len(times) == MAX_ERRORS
        # A tick may take no step (one that comes right after a late one), but none goes back.
        assert all(b >= a for a, b in zip(times, times[1:])) and times[-1] > times[0], times
        assert not [e for e in bad.events if e["kind"] == "reset"], "render errors must not reset the physics"
        n = len(healthy)
        assert wait_for(lambda: len(healthy) > n + 10), "the other session runs on"
        assert reg.get("good").errors == 0
    finally:
        reg.close_all()


def test_a_failing_step_resets_the_session():
    reg = SessionRegistry(cap=1, factory=lambda sid: Flaky(sid))
    try:
        s = reg.open("flaky")
        assert wait_for(lambda: s.resets >= 1 and s.errors >= 1)
        assert s.sim.t < 1.0, "reset puts the physics back at its start"
    finally:
        reg.close_all()


class Flaky(LabSession):
    """Its third advance raises, as a broken simulation would."""

    def __init__(self, sid: str) -> None:
        super().__init__(sid)
        self.calls = self.resets = 0

    def advance(self, steps: int) -> int:
        self.calls += 1
        if self.calls == 3:
            raise FloatingPointError("a broken simulation")
        return super().advance(steps)

    def reset(self) -> None:
        self.resets += 1
        super().reset()


def test_what_escapes_a_tick_stops_that_session_not_the_scheduler():
    reg = SessionRegistry(cap=2)
    ran: list[str] = []
    try:
        bad = reg.open("bad", render=lambda s, plots: ran.append("bad"))
        reg.open("good", render=lambda s, plots: ran.append("good"))
        assert wait_for(lambda: "bad" in ran and "good" in ran)
        ticker = next(t for t in reg._scheduler._tickers if t.session is bad)
        ticker._stats = None  # the tick's own bookkeeping breaks
        assert wait_for(lambda: ticker not in reg._scheduler._tickers)
        n = ran.count("good")
        assert wait_for(lambda: ran.count("good") > n + 10), "the scheduler thread must survive"
        assert reg._scheduler.is_alive()
    finally:
        reg.close_all()


def test_every_session_is_sent_inside_one_wakeup_of_the_event_loop():
    """The send phase runs under ``wire.one_wakeup``: the sessions' flushes queue their
    frames and viser's loop is woken once for all of them (``test_lab_wire`` checks what
    ``one_wakeup`` itself does)."""
    from footlab.server import wire

    reg = SessionRegistry(cap=3)
    inside: dict[str, list[bool]] = {sid: [] for sid in ("a", "b", "c")}
    try:
        for sid in inside:
            reg.open(sid, start=False)
            reg.start(sid, flush=lambda sid=sid: inside[sid].append(wire._deferred.buffers is not None))
        assert wait_for(lambda: all(len(v) > 5 for v in inside.values()))
        assert all(all(v) for v in inside.values()), {k: v.count(False) for k, v in inside.items()}
    finally:
        reg.close_all()


def test_remove_waits_for_the_scheduler_to_leave_that_session_and_it_is_not_entered_again():
    """A closing tab's session is torn down once ``remove`` returns: the scheduler must not
    be inside it then, nor enter it afterwards."""
    reg = SessionRegistry(cap=2)
    inside, release = threading.Event(), threading.Event()
    calls: list[float] = []

    def slow(s, plots):
        calls.append(s.sim.t)
        if len(calls) == 5:
            inside.set()
            release.wait(5)

    try:
        reg.open("slow", render=slow)
        ticker = next(t for t in reg._scheduler._tickers if t.session.sid == "slow")
        assert inside.wait(10)
        done = threading.Event()
        threading.Thread(target=lambda: (reg._scheduler.remove(ticker, timeout=5), done.set())).start()
        assert not done.wait(0.3), "remove returned while the scheduler was inside the session"
        release.set()
        assert done.wait(5)
        n, ticks = len(calls), []
        reg.open("other", render=lambda s, plots: ticks.append(1))
        assert wait_for(lambda: len(ticks) > 10), "the scheduler runs on"
        assert len(calls) == n, "the removed session was entered again"
    finally:
        release.set()
        reg.close_all()


def test_a_draw_phase_s_cpu_is_shared_by_the_stages_wall_times():
    from footlab.server.scheduler import Costs

    c = Costs()
    c.wall.update(frame=1.0, draw=3.0, plots=0.0)
    c.share(0.008)
    assert c.seconds == {"physics": 0.0, "frame": 0.002, "draw": 0.006, "plots": 0.0, "send": 0.0}
    assert c.wall == dict.fromkeys(Costs.DRAWN, 0.0), "the next phase starts from nothing"
    c.share(0.001)  # nothing drawn: nothing to share
    assert c.seconds["frame"] == 0.002


def test_a_live_session_s_stage_costs_are_the_scheduler_thread_s_cpu():
    """Every stage of a session with a viewer is counted, and no more than the scheduler
    thread spent (each phase's CPU is read once, the draw phase's shared among its stages)."""
    import time

    from lab_client import LabClient

    from footlab.server.lab import Lab
    from footlab.server.labworker import thread_cpu

    lab = Lab(max_sessions=1, port=free_port())
    try:
        tab = LabClient(lab.port, lab.registry.reserve())
        tab.set("Controller case", "independent")
        assert wait_for(lambda: lab.registry._scheduler is not None)
        time.sleep(2.0)
        costs, scheduler = lab.registry.costs.seconds, lab.registry._scheduler
        spent, counted = thread_cpu(scheduler), sum(costs.values())
        assert all(v > 0 for v in costs.values()), costs
        assert counted <= spent + 0.02, (costs, spent)  # /proc counts in 10 ms ticks
        assert costs["physics"] > costs["frame"], costs
        tab.close()
    finally:
        lab.stop()
