"""MuJoCo's warnings, into footlab's log (``logging.getLogger("footlab.mujoco")``).

By default MuJoCo prints each warning to stderr and appends it to ``MUJOCO_LOG.TXT`` in the
working directory. A diverging gain in a live lab falls and resets every half second, each
time with the same warning ("Nan, Inf or huge value in QACC ..."): the file grows without
bound wherever the server was started. ``install()`` hands MuJoCo a Python warning callback
(``mujoco.set_mju_user_warning``, process-wide) and switches MuJoCo's own file and console
output off (``mujoco.MjLogConfig``, where the bindings have it).

Repeats are rate-limited: the first warning of each kind (its text with the numbers taken
out) is logged at once; further ones within ``INTERVAL`` are counted, and the next one after
it is logged with that count. What is still counted when the process exits is logged then.
So a warning repeated forever costs at most one record per kind per ``INTERVAL``.
"""

from __future__ import annotations

import atexit
import logging
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

log = logging.getLogger("footlab.mujoco")

INTERVAL = 60.0  # s between two records of the same kind of warning
MAX_KINDS = 100  # kinds of warning told apart; any further kind shares one entry
MAX_CHARS = 500  # of one warning's text in the log
_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


@dataclass
class _Kind:
    """One kind of warning: when it was last logged, how often since, its latest text."""

    logged: float  # clock time of its last record
    repeats: int  # warnings of this kind since that record
    text: str  # the latest of them


class RateLimitedLog:
    """A warning sink that logs the first of each kind and then at most one per ``interval``."""

    def __init__(
        self,
        logger: logging.Logger = log,
        interval: float = INTERVAL,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.logger, self.interval, self.clock = logger, interval, clock
        self._lock = threading.Lock()
        self._kinds: dict[str, _Kind] = {}

    def __call__(self, message: str) -> None:
        try:  # called from inside MuJoCo: nothing may escape
            self._warn(str(message).strip()[:MAX_CHARS])
        except Exception:  # a broken log must not break the simulation
            pass

    def _warn(self, text: str) -> None:
        kind = _NUMBER.sub("#", text)
        with self._lock:
            now = self.clock()
            if kind not in self._kinds and len(self._kinds) >= MAX_KINDS:
                kind = "(other)"
            entry = self._kinds.get(kind)
            repeats, since = 0, 0.0
            if entry is None:
                self._kinds[kind] = _Kind(now, 0, text)
            elif now - entry.logged >= self.interval:
                repeats, since = entry.repeats, now - entry.logged
                entry.logged, entry.repeats, entry.text = now, 0, text
            else:
                entry.repeats += 1
                entry.text = text
                return
        if repeats:
            self.logger.warning("MuJoCo: %s (and %d like it in the %.0f s before)", text, repeats, since)
        else:
            self.logger.warning("MuJoCo: %s", text)

    def reset(self) -> None:
        """Forget every kind seen (the next warning of each is logged at once)."""
        with self._lock:
            self._kinds.clear()

    def flush(self) -> None:
        """Log what has been counted but not yet told."""
        with self._lock:
            pending = [(e.text, e.repeats) for e in self._kinds.values() if e.repeats]
            for e in self._kinds.values():
                e.repeats = 0
        for text, repeats in pending:
            self.logger.warning("MuJoCo: %s (repeated %d more times)", text, repeats)


SINK = RateLimitedLog()  # the one MuJoCo calls
_installed = False
_install_lock = threading.Lock()


def install() -> None:
    """Route MuJoCo's warnings to ``footlab.mujoco`` (idempotent; ``sim.biped.build`` calls it)."""
    global _installed
    with _install_lock:
        if _installed:
            return
        import mujoco

        mujoco.set_mju_user_warning(SINK)
        if hasattr(mujoco, "MjLogConfig"):  # newer bindings: MuJoCo's own log file and console, off
            cfg = mujoco.MjLogConfig.get()
            cfg.logto_file = False
            cfg.logto_console = False
            cfg.set()
        atexit.register(SINK.flush)
        _installed = True
