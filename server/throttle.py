"""A browser's messages to the lab, coalesced before they reach the worker.

A slider dragged fast sends a value per pixel; a stuck key or a script sends thousands a
second. Each reaches viser's event loop in the worker, which decodes it, casts it, echoes it
to the page and hands it to a thread: 6000 of them in a second took ~1 s of the worker's GIL
from every other session's physics. The proxy therefore forwards, per widget (and for the
camera), at most one update per ``INTERVAL``: the latest wins, so the value a student lets go
of always arrives, ``INTERVAL`` late at most. Everything forwarded also spends from a budget
of ``RATE`` messages a second (bursts of ``BURST``): beyond it a message is dropped, which a
browser never reaches (it sends a few dozen a second while dragging).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable

import msgspec

INTERVAL = 0.025  # s between two updates of one widget, or of the camera
RATE, BURST = 200.0, 400.0  # messages a second one connection may forward, and its burst
_COALESCED = {"GuiUpdateMessage": "uuid", "ViewerCameraMessage": None}
_decode = msgspec.msgpack.Decoder().decode


def key_of(data: bytes | str) -> tuple | None:
    """What a message updates (a widget, the camera), if its latest value is all that counts."""
    if not isinstance(data, bytes):
        return None
    try:
        msg = _decode(data)
    except (msgspec.DecodeError, ValueError):
        return None
    if not isinstance(msg, dict) or msg.get("type") not in _COALESCED:
        return None
    field = _COALESCED[msg["type"]]
    target = msg.get(field) if field else None
    return (msg["type"], target if isinstance(target, str) else None)


class Throttle:
    """Forwards one connection's messages through ``send``, coalesced and within budget."""

    def __init__(self, send: Callable[[bytes | str], Awaitable[None]]) -> None:
        self.send = send
        self.dropped = 0
        self._tokens, self._refilled = BURST, time.monotonic()
        self._last: dict[tuple, float] = {}  # key -> when its last update went out
        self._pending: dict[tuple, bytes | str] = {}  # key -> the latest update held back
        self._flusher: asyncio.Task | None = None

    def _spend(self) -> bool:
        now = time.monotonic()
        self._tokens = min(BURST, self._tokens + (now - self._refilled) * RATE)
        self._refilled = now
        if self._tokens < 1.0:
            self.dropped += 1
            return False
        self._tokens -= 1.0
        return True

    async def put(self, data: bytes | str) -> None:
        key = key_of(data)
        now = time.monotonic()
        if key is None or (key not in self._pending and now - self._last.get(key, -1e9) >= INTERVAL):
            if key is not None:
                self._last[key] = now
                if len(self._last) > 4096:  # many distinct keys: an attack; forget the oldest
                    self._last.pop(next(iter(self._last)))
            if self._spend():
                await self.send(data)
            return
        self._pending[key] = data  # the latest wins
        if self._flusher is None or self._flusher.done():
            self._flusher = asyncio.create_task(self._flush())

    async def _flush(self) -> None:
        while self._pending:
            due = min(self._last.get(k, 0.0) + INTERVAL for k in self._pending)
            await asyncio.sleep(max(0.0, due - time.monotonic()))
            now = time.monotonic()
            ready = [k for k in self._pending if now - self._last.get(k, -1e9) >= INTERVAL]
            for k in ready:
                data = self._pending.pop(k)
                self._last[k] = now
                if self._spend():
                    await self.send(data)

    def close(self) -> None:
        if self._flusher is not None:
            self._flusher.cancel()
