"""GUI actions run off the scheduler, fairly: the latest value wins, one action at a time.

A student who drags a slider fast sends dozens of values a second, and a stuck key or a
script thousands; each value of a *log10 Q* slider is a redesign, each *Compare* click four
simulations. Run as they arrive (viser's thread pool has 32 threads), they filled the
thread pool and the GIL and stalled every other session. Here each session has one slot
per kind of action (``key``): a new submission replaces what waits in its slot (a slider's
latest value wins; a click while the same action runs is queued once), and one thread runs
the slots of all sessions in turn, one action per session per turn. After an action a
session waits as long as that action took before its next one starts, so a session that
floods gets at most half of the action thread; the others' actions are not delayed by it
by more than one action.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable, Hashable
from typing import Any

log = logging.getLogger("footlab.lab")

Job = tuple[Callable[..., Any], tuple[Any, ...]]


class Actions:
    """Coalescing, round-robin action queues for many owners (sessions), on one thread."""

    def __init__(self, name: str = "lab-actions") -> None:
        self._cond = threading.Condition()
        self._slots: dict[Hashable, OrderedDict[Hashable, Job]] = {}  # owner -> key -> latest job
        self._turns: deque[Hashable] = deque()  # owners with work waiting, in turn order
        self._not_before: dict[Hashable, float] = {}  # owner -> monotonic time of its next turn
        self._running: Hashable | None = None
        self._stopped = False
        self.done = 0  # actions run (for tests and /api/lab/sessions)
        self.dropped = 0  # submissions replaced before they ran
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, owner: Hashable, key: Hashable, fn: Callable[..., Any], *args: Any) -> None:
        """Run ``fn(*args)`` for ``owner`` soon; replaces a job of the same ``key`` that has
        not started yet."""
        with self._cond:
            if self._stopped:
                return
            slots = self._slots.setdefault(owner, OrderedDict())
            if key in slots:
                self.dropped += 1
            slots[key] = (fn, args)
            if owner not in self._turns and owner != self._running:
                self._turns.append(owner)
            self._cond.notify()

    def forget(self, owner: Hashable) -> None:
        """Drop every waiting job of ``owner`` (its tab closed); a running one finishes."""
        with self._cond:
            self._slots.pop(owner, None)
            self._not_before.pop(owner, None)
            try:
                self._turns.remove(owner)
            except ValueError:
                pass

    def pending(self, owner: Hashable) -> int:
        with self._cond:
            return len(self._slots.get(owner, ()))

    def idle(self, timeout: float = 5.0) -> bool:
        """Wait until nothing waits or runs (tests); False on timeout."""
        end = time.monotonic() + timeout
        with self._cond:
            while self._turns or self._running is not None:
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.05))
        return True

    def stop(self) -> None:
        with self._cond:
            self._stopped = True
            self._slots.clear()
            self._turns.clear()
            self._cond.notify_all()
        if threading.current_thread() is not self._thread:
            self._thread.join(2.0)

    def _next(self) -> tuple[Hashable, Job] | None:
        """The first owner in turn order whose wait is over, and its oldest slot (under the lock)."""
        now = time.monotonic()
        for _ in range(len(self._turns)):
            owner = self._turns.popleft()
            slots = self._slots.get(owner)
            if not slots:
                continue
            if self._not_before.get(owner, 0.0) > now:
                self._turns.append(owner)  # still resting: the next owner's turn
                continue
            _, job = slots.popitem(last=False)
            if not slots:
                del self._slots[owner]
            return owner, job
        return None

    def _wait_time(self) -> float:
        now = time.monotonic()
        waits = [self._not_before.get(o, 0.0) - now for o in self._turns]
        return max(0.001, min(waits, default=1.0))

    def _run(self) -> None:
        while True:
            with self._cond:
                picked = None
                while not self._stopped and (picked := self._next()) is None:
                    self._cond.wait(self._wait_time() if self._turns else None)
                if self._stopped or picked is None:
                    return
                owner, (fn, args) = picked
                self._running = owner
            t0 = time.monotonic()
            try:
                fn(*args)
            except Exception:  # the callers guard their own errors; this is the last net
                log.exception("lab action %r failed", getattr(fn, "__name__", fn))
            took = time.monotonic() - t0
            with self._cond:
                self._running = None
                self.done += 1
                self._not_before[owner] = time.monotonic() + took
                if self._slots.get(owner) and owner not in self._turns:
                    self._turns.append(owner)
                self._cond.notify_all()
