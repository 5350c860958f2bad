"""Running many lab sessions: the scheduler thread that steps them in real time and the
registry that holds them, at most ``cap``.

``SessionRegistry`` holds the sessions of one server: at most ``cap`` of them, run by a
``Scheduler`` thread that advances every session's physics in real time and calls its
viewer's ``render`` hook at ``scene_hz`` (scene) and ``plot_hz`` (plots); one thread for
all sessions, because the GIL makes a thread per session slower (see ``Scheduler``). An
exception in one session's step or render is logged and contained: that session is reset
and carries on, and the others never notice.
"""

from __future__ import annotations

import contextlib
import logging
import secrets
import threading
import time
from collections import deque
from collections.abc import Callable

from footlab.server import wire
from footlab.server.session import MAX_TICK_SIM, LabSession
from footlab.sim.checks import FootlabError

log = logging.getLogger("footlab.lab")

RESERVATION_TTL = 15.0  # s a reserved place waits for its browser's WebSocket
MAX_ERRORS = 50  # contained errors after which a session is stopped and its place freed
STOPPED = "This lab session stopped after repeated internal errors (they are logged). Reload the page for a new one."


class CapacityError(FootlabError):
    """The lab has its ``cap`` sessions already."""


class Costs:
    """CPU seconds the scheduler thread spent per stage of its sessions' ticks (what
    ``benchmarks/sessions.py`` prints as the breakdown). Written by that thread only.

    The thread's CPU clock is read once per phase of a tick, not per session and stage (a
    read is a system call, and there were eight a session and tick). The step phase is the
    physics, the send phase the sending; the draw phase's CPU is shared among ``DRAWN`` by
    their wall times within it (``perf_counter``, no system call)."""

    STAGES = ("physics", "frame", "draw", "plots", "send")
    DRAWN = ("frame", "draw", "plots")

    def __init__(self) -> None:
        self.seconds = dict.fromkeys(self.STAGES, 0.0)
        self.wall = dict.fromkeys(self.DRAWN, 0.0)  # this draw phase's wall seconds so far

    def add(self, stage: str, dt: float) -> None:
        self.seconds[stage] += dt

    def phase(self, phase: str, cpu: float) -> None:
        """The ``cpu`` seconds of one phase of a tick (``PHASES``), to its stage or stages."""
        if phase == "draw":
            self.share(cpu)
        else:
            self.add("physics" if phase == "step" else "send", cpu)

    def share(self, cpu: float) -> None:
        """A draw phase's ``cpu`` seconds, shared among ``DRAWN`` by their wall times."""
        total = sum(self.wall.values())
        for k, w in self.wall.items():
            if total > 0:
                self.seconds[k] += cpu * w / total
            self.wall[k] = 0.0


class Ticker:
    """One session inside a ``Scheduler``: its sim-time debt, render hook and rates."""

    def __init__(
        self,
        session: LabSession,
        render: Callable[[LabSession, bool], None] | None,
        on_stop: Callable[[LabSession, str], None] | None = None,
        flush: Callable[[], None] | None = None,
    ) -> None:
        self.session, self.render, self.on_stop, self.flush = session, render, on_stop, flush
        self.active = True
        self.owed = 0.0  # sim seconds due but not yet stepped
        self.last: float | None = None
        self.ticks = 0
        self.phase = 0  # which tick of plot_every this session's plots go in (set by the Scheduler)
        self._stats: deque[tuple[float, float, float]] = deque()  # (wall, sim time, scale wanted)
        self._frames: deque[float] = deque()

    def step(self, now: float) -> None:
        """Advance the physics to real time (times the time scale asked for)."""
        s = self.session
        dt = 0.0 if self.last is None else now - self.last
        self.last = now
        try:
            if not s.paused:
                self.owed = min(self.owed + dt * s.time_scale, MAX_TICK_SIM)
                self.owed -= s.advance(int(self.owed / s.sim.ts)) * s.sim.ts
            else:
                self.owed = 0.0
        except Exception:  # the physics is in a state it cannot step from: start it again
            self._failed("step", reset=True)

    def draw(self, now: float, plot_every: int) -> None:
        """Collect what the session's viewer will send (its ``render`` hook)."""
        s = self.session
        try:
            if self.render is not None:
                self.render(s, (self.ticks + self.phase) % plot_every == 0)
            self._frames.append(now)
        except Exception:  # a drawing bug: the physics is fine, keep it
            self._failed("render", reset=False)
        self.ticks += 1
        self._stats.append((now, s.sim.t, 0.0 if s.paused else s.time_scale))
        while self._stats and now - self._stats[0][0] > 3.0:
            self._stats.popleft()
        while self._frames and now - self._frames[0] > 3.0:
            self._frames.popleft()

    def send(self) -> None:
        """Hand what ``draw`` collected to the viewer's connection (its ``flush`` hook)."""
        if self.flush is None:
            return
        try:
            self.flush()
        except Exception:
            self._failed("send", reset=False)

    def _failed(self, what: str, reset: bool) -> None:
        """One contained error: logged, counted; the session is reset if its physics failed,
        and stopped (``on_stop``: its place freed, its student told) after ``MAX_ERRORS``."""
        s = self.session
        s.errors += 1
        log.exception("lab session %s: error in %s%s", s.sid, what, "; resetting it" if reset else "")
        if reset:
            try:
                s.reset()
            except Exception:
                log.exception("lab session %s: reset failed", s.sid)
        if s.errors >= MAX_ERRORS and self.active:
            log.error("lab session %s: %d errors; it stops", s.sid, s.errors)
            self.active = False
            if self.on_stop is not None:
                self.on_stop(s, STOPPED)

    def rates(self) -> tuple[float | None, float | None]:
        """(real-time factor relative to the time scale asked for, scene updates per s),
        over the last 3 s; None until there is a second of history or while paused."""
        st, fr = list(self._stats), list(self._frames)
        rtf = rate = None
        if len(st) > 2 and st[-1][0] - st[0][0] > 1.0:
            want = sum((b[0] - a[0]) * b[2] for a, b in zip(st[:-1], st[1:]))
            if want > 0:
                rtf = (st[-1][1] - st[0][1]) / want
        if len(fr) > 2 and fr[-1] - fr[0] > 1.0:
            rate = (len(fr) - 1) / (fr[-1] - fr[0])
        return rtf, rate


PHASES = ("step", "draw", "send")


class Scheduler(threading.Thread):
    """A worker thread that runs many sessions: each tick (``scene_hz``) every session
    steps its physics up to real time (times its time scale) and renders; plots every
    ``plot_every``-th tick, the sessions spread over those ticks (``Ticker.phase``) so their
    plot updates do not all land in the same one. Ticks keep to a fixed beat (absolute
    deadlines): the scene rate is ``scene_hz`` whenever a tick fits in its period.

    Why not one thread per session: each MuJoCo step releases and retakes the GIL, and with
    20 threads contending those hand-offs dominate (measured: 20 sessions reached 0.72 of
    real time on 1.3 cores with a thread each, 0.99 on 0.57 cores stepped by one thread).
    """

    def __init__(
        self, name: str, scene_hz: float = 32.0, plot_hz: float = 10.0, costs: Costs | None = None
    ) -> None:
        super().__init__(name=name, daemon=True)
        self.costs = costs or Costs()
        self.period = 1.0 / scene_hz
        self.plot_every = max(1, int(round(scene_hz / plot_hz)))
        self.stop_event = threading.Event()
        self._lock = threading.Lock()
        self._tickers: list[Ticker] = []
        self.current: Ticker | None = None  # the session this thread is inside, if any
        self.phase_ms = {"step": 0.0, "draw": 0.0, "send": 0.0}  # wall time per tick, smoothed

    def __len__(self) -> int:
        with self._lock:
            return len(self._tickers)

    def add(self, ticker: Ticker) -> None:
        with self._lock:
            used = [0] * self.plot_every
            for t in self._tickers:
                used[t.phase % self.plot_every] += 1
            ticker.phase = used.index(min(used))
            self._tickers.append(ticker)

    def remove(self, ticker: Ticker, timeout: float = 2.0) -> None:
        """Take ``ticker`` out; on return the scheduler is no longer inside it."""
        ticker.active = False
        with self._lock:
            if ticker in self._tickers:
                self._tickers.remove(ticker)
        if threading.current_thread() is not self:
            deadline = time.monotonic() + timeout
            while self.current is ticker and time.monotonic() < deadline:
                time.sleep(0.001)

    def stop(self, timeout: float = 2.0) -> None:
        self.stop_event.set()
        if self.is_alive() and threading.current_thread() is not self:
            self.join(timeout)

    def run(self) -> None:
        deadline = time.perf_counter()
        while not self.stop_event.is_set():
            with self._lock:
                tickers = [t for t in self._tickers if t.active]
            # Three phases: every session's physics, then every frame collected, then all sent.
            # The physics releases the GIL at each MuJoCo call; were frames sent in between,
            # viser's event loop would take it each time and the physics wait for it back.
            # Sent last, under one wake-up of viser's loop (``wire.one_wakeup``), it writes
            # them while this thread sleeps until the next beat.
            marks = [time.perf_counter()]
            for phase in PHASES:
                cpu = time.thread_time()
                with wire.one_wakeup() if phase == "send" else contextlib.nullcontext():
                    self._each(tickers, phase)
                self.costs.phase(phase, time.thread_time() - cpu)
                marks.append(time.perf_counter())
            for i, name in enumerate(PHASES):  # wall ms per tick, smoothed
                self.phase_ms[name] = 0.9 * self.phase_ms[name] + 0.1 * (marks[i + 1] - marks[i]) * 1e3
            deadline += self.period
            now = time.perf_counter()
            if deadline < now - self.period:  # more than a tick behind: drop it, no burst to catch up
                deadline = now
            self.stop_event.wait(max(0.0, deadline - now))

    def _each(self, tickers: list[Ticker], phase: str) -> None:
        """One phase of every active session. ``current`` is set before ``active`` is read
        and ``remove`` clears ``active`` before it reads ``current``: one of them sees the
        other's write, so a removed session is either skipped or waited for."""
        every = self.plot_every
        for t in tickers:
            self.current = t
            if not t.active:
                continue
            try:
                if phase == "step":
                    t.step(time.perf_counter())
                elif phase == "draw":
                    t.draw(time.perf_counter(), every)
                else:
                    t.send()
            except Exception:  # escaped a tick's own guards: this session stops, not the thread
                log.exception("lab scheduler: session %s stops", t.session.sid)
                self.remove(t)
        self.current = None


def full_message(cap: int) -> str:
    """What a visitor beyond the cap reads (``cap``: the whole lab's)."""
    return (
        f"The lab is full: all {cap} sessions are in use. "
        "Please try again in a minute (a session is freed as soon as its tab closes)."
    )


class SessionRegistry:
    """The live sessions of one lab worker, at most ``cap``, run by one ``Scheduler`` thread
    (started with the first session, stopped with ``close_all``). Thread-safe.

    The cap is enforced here, atomically: ``reserve`` hands out a token for a place (the
    proxy reserves before it connects a browser), and ``open`` with that token fills it.
    Sessions, sessions being built and unexpired tokens together never exceed ``cap``."""

    def __init__(
        self,
        cap: int = 16,
        factory: Callable[[str], LabSession] | None = None,
        scene_hz: float = 32.0,
        plot_hz: float = 10.0,
    ) -> None:
        if not isinstance(cap, int) or isinstance(cap, bool) or cap < 1:
            raise FootlabError(f"max sessions must be an integer >= 1; got {cap!r}")
        self.cap = cap
        self.factory = factory or LabSession
        self.scene_hz, self.plot_hz = scene_hz, plot_hz
        self._lock = threading.Lock()
        self._sessions: dict[str, tuple[LabSession, Ticker | None]] = {}
        self._building = 0  # sessions being built (outside the lock: a BipedSim takes ~0.2 s)
        self._tokens: dict[str, float] = {}  # reservation -> monotonic expiry
        self._scheduler: Scheduler | None = None
        self.costs = Costs()
        self.closed = 0  # sessions closed so far

    def full_message(self) -> str:
        return full_message(self.cap)

    def _taken(self) -> int:
        """Places in use (under self._lock): sessions, builds and live reservations."""
        now = time.monotonic()
        for token in [t for t, end in self._tokens.items() if end <= now]:
            del self._tokens[token]
        return len(self._sessions) + self._building + len(self._tokens)

    @property
    def full(self) -> bool:
        with self._lock:
            return self._taken() >= self.cap

    def reserve(self, ttl: float = RESERVATION_TTL) -> str:
        """A token for one place, valid ``ttl`` s; ``CapacityError`` when full."""
        with self._lock:
            if self._taken() >= self.cap:
                raise CapacityError(self.full_message())
            token = secrets.token_urlsafe(12)
            self._tokens[token] = time.monotonic() + ttl
            return token

    def release(self, token: str) -> bool:
        """Give back a reserved place that was not used (its browser went away first)."""
        with self._lock:
            return self._tokens.pop(token, None) is not None

    def open(
        self,
        sid: str,
        render: Callable[[LabSession, bool], None] | None = None,
        start: bool = True,
        token: str | None = None,
    ) -> LabSession:
        """A new session ``sid``, running (unless ``start=False``), in the place ``token``
        reserved (None: a free place); ``CapacityError`` when full or the token is not valid."""
        with self._lock:
            if sid in self._sessions:
                raise FootlabError(f"session {sid!r} exists already")
            taken = self._taken()
            if token is not None:
                if self._tokens.pop(token, None) is None:
                    raise CapacityError(
                        "this place in the lab expired or was never reserved; reload the page"
                    )
            elif taken >= self.cap:
                raise CapacityError(self.full_message())
            self._building += 1
        try:
            session = self.factory(sid)
        finally:
            with self._lock:
                self._building -= 1
        with self._lock:
            self._sessions[sid] = (session, None)
        if start:
            self.start(sid, render)
        return session

    def start(
        self,
        sid: str,
        render: Callable[[LabSession, bool], None] | None = None,
        on_stop: Callable[[LabSession, str], None] | None = None,
        flush: Callable[[], None] | None = None,
    ) -> None:
        """Run a session opened with ``start=False``: its physics and ``render`` hook. A
        session that fails too often is closed (its place freed), then ``on_stop`` tells
        its viewer why. ``render`` collects a frame, ``flush`` sends it (see ``Scheduler``)."""
        with self._lock:
            if sid not in self._sessions:  # closed before it started (the tab went away)
                return
            session, ticker = self._sessions[sid]
            if ticker is not None:
                raise FootlabError(f"session {sid!r} runs already")
            ticker = Ticker(session, render, lambda s, why: self._stopped(s, why, on_stop), flush)
            self._sessions[sid] = (session, ticker)
            if self._scheduler is None:
                self._scheduler = Scheduler("lab-scheduler", self.scene_hz, self.plot_hz, self.costs)
                self._scheduler.start()
            self._scheduler.add(ticker)

    def _stopped(self, session: LabSession, why: str, tell) -> None:
        self.close(session.sid)
        if tell is not None:
            try:
                tell(session, why)
            except Exception:
                log.exception("lab session %s: telling its viewer it stopped failed", session.sid)

    def get(self, sid: str) -> LabSession | None:
        with self._lock:
            entry = self._sessions.get(sid)
        return entry[0] if entry else None

    def close(self, sid: str) -> bool:
        """Stop and forget session ``sid``; False if there was none. On return its render
        hook is not running and will not be called again."""
        with self._lock:
            entry = self._sessions.pop(sid, None)
            sch = self._scheduler
        if entry is None:
            return False
        if entry[1] is not None and sch is not None:
            sch.remove(entry[1])
        self.closed += 1
        return True

    def close_all(self) -> None:
        """Close every session and stop the scheduler thread (server shutdown)."""
        with self._lock:
            sids = list(self._sessions)
        for sid in sids:
            self.close(sid)
        with self._lock:
            sch, self._scheduler = self._scheduler, None
        if sch is not None:
            sch.stop()

    def __len__(self) -> int:
        with self._lock:
            return len(self._sessions)

    def sids(self) -> list[str]:
        with self._lock:
            return list(self._sessions)

    def info(self) -> dict:
        """This registry's part of GET /api/lab/sessions."""
        with self._lock:
            entries = list(self._sessions.items())
            reserved = len(self._tokens) + self._building
        sessions = []
        for sid, (s, ticker) in entries:
            rtf, rate = ticker.rates() if ticker is not None else (None, None)
            sessions.append(
                {
                    "id": sid,
                    "case": s.case,
                    "sim_time": round(s.sim.t, 4),
                    "real_time_factor": None if rtf is None else round(rtf, 4),
                    "scene_rate": None if rate is None else round(rate, 2),
                    "time_scale": s.time_scale,
                    "paused": s.paused,
                    "offsets": list(s.offsets),
                    "falls": s.falls,
                    "errors": s.errors,
                    "frames_merged": s.frames_merged,
                    "age": round(time.monotonic() - s.created, 2),
                }
            )
        sch = self._scheduler
        phases = {k: round(v, 2) for k, v in sch.phase_ms.items()} if sch is not None else {}
        return {
            "count": len(sessions),
            "cap": self.cap,
            "reserved": reserved,
            "tick_ms": phases,
            "sessions": sessions,
        }
