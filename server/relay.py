"""The lab's WebSocket frames from a worker copied to the browser's socket as they are.

A worker's viser server sends server frames (unmasked), byte for byte what the browser must
receive. ``proxy.pipe`` used to read each one with websockets' client and frame it again
for the browser through ASGI: two parsers, two framings and a task switch per frame in the
API process (``benchmarks/sessions.py`` prints that process's share as "proxy").
``footlab serve``'s WebSocket protocol (``LabWebSocketProtocol``) lends the browser's socket
to the app as the ASGI extension ``RAW``, and ``Upstream`` writes the worker's data frames
to it whole. It reads only their headers: to find where each frame ends (it is written
whole, so uvicorn's own pings to the browser never land inside one) and to answer the
worker's control frames itself (a ping with its pong, a close with its close). What the
browser sends still goes through ASGI, the size limit and the throttle, and is framed here
(masked, as a client's frames must be). Under another server there is no ``RAW`` and the
proxy relays as before.
"""

from __future__ import annotations

import asyncio
import base64
import hashlib
import os
from collections import deque
from urllib.parse import urlsplit

from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol

from footlab.server.connections import frame_head

RAW = "footlab.raw"  # the ASGI extension: {"transport": the browser's socket}
GUID = b"258EAFA5-E914-47DA-95CA-C5AB0DC85B11"  # RFC 6455's, for Sec-WebSocket-Accept
MAX_HEAD = 16 * 1024  # bytes of the worker's handshake answer at most
# Bytes queued for a browser above which no more frames are written to it (they wait here,
# and the worker's socket is no longer read), and below which they are again: asyncio's own
# marks, which uvicorn's ``send`` waited on. A browser that falls behind then holds up its
# worker's producer, whose windows gather the newest of each update (viser drops the
# superseded ones), and uvicorn's pings to it wait behind no more than they did.
HIGH_WATER, LOW_WATER = 64 << 10, 16 << 10
CLOSE, PING, PONG = 0x8, 0x9, 0xA


class LabWebSocketProtocol(WebSocketsSansIOProtocol):
    """uvicorn's WebSocket protocol, lending its socket to the app (``RAW``)."""

    async def run_asgi(self) -> None:
        self.scope["extensions"][RAW] = {"transport": self.transport}  # before the app sees it
        await super().run_asgi()


class HandshakeFailed(ConnectionError):
    """The worker did not accept the WebSocket."""


def _frame(opcode: int, payload: bytes) -> bytes:
    """One client frame, final and masked."""
    n = len(payload)
    key = os.urandom(4)
    masked = (
        int.from_bytes(payload, "little") ^ int.from_bytes((key * (n // 4 + 1))[:n], "little")
    ).to_bytes(n, "little")
    return frame_head(opcode, n, masked=True) + key + masked


def _header(data: bytes, i: int) -> tuple[int, int]:
    """(its header's bytes, its bytes) of the frame that starts at ``data[i]``; (0, 0) while
    its header is not all in."""
    n = len(data) - i
    if n < 2:
        return 0, 0
    size, h = data[i + 1] & 0x7F, 2
    if (size == 126 and n < 4) or (size == 127 and n < 10):
        return 0, 0
    if size == 126:
        size, h = int.from_bytes(data[i + 2 : i + 4], "big"), 4
    elif size == 127:
        size, h = int.from_bytes(data[i + 2 : i + 10], "big"), 10
    return h, h + size


class Upstream(asyncio.Protocol):
    """A WebSocket client of a worker at the frame level: what ``proxy.pipe`` uses of a
    websockets connection (``send``, ``close``, ``close_code``, ``close_reason``,
    ``subprotocol``, ``transport``), and ``forward``, which copies the worker's data frames
    to a browser's socket until the worker closes."""

    def __init__(self) -> None:
        loop = asyncio.get_running_loop()
        self.transport: asyncio.Transport | None = None
        self.subprotocol: str | None = None
        self.close_code: int | None = None
        self.close_reason = ""
        self.opened: asyncio.Future[None] = loop.create_future()
        self.closed: asyncio.Future[None] = loop.create_future()
        self._key = b""
        self._head = bytearray()  # the handshake's answer, until its blank line
        self._rest: list[bytes] = []  # the parts of a frame not yet whole
        self._rest_len = self._want = 0  # their bytes, and the frame's (0: its header not in yet)
        self._done = False  # ``forward`` has ended: the worker's frames are no longer wanted
        self._out: deque[bytes] = deque()  # frames not yet written: before ``forward``, or blocked
        self._out_bytes = 0
        self._sink: asyncio.Transport | None = None
        self._close_sent = self._paused = self._blocked = False
        self._drainer: asyncio.Future[None] | None = None  # held: a task nobody holds may be collected

    # -- handshake ---------------------------------------------------------------------
    def connection_made(self, transport) -> None:  # type: ignore[no-untyped-def]
        self.transport = transport

    def request(self, path: str, host: str, subprotocols: list[str]) -> None:
        self._key = base64.b64encode(os.urandom(16))
        lines = [
            f"GET {path} HTTP/1.1",
            f"Host: {host}",
            "Upgrade: websocket",
            "Connection: Upgrade",
            f"Sec-WebSocket-Key: {self._key.decode()}",
            "Sec-WebSocket-Version: 13",
        ]
        if subprotocols:
            lines.append("Sec-WebSocket-Protocol: " + ", ".join(subprotocols))
        assert self.transport is not None
        self.transport.write(("\r\n".join(lines) + "\r\n\r\n").encode("latin-1"))

    def _answer(self, head: bytes) -> None:
        status, *fields = head.decode("latin-1").split("\r\n")
        headers = {k.strip().lower(): v.strip() for k, _, v in (f.partition(":") for f in fields)}
        accept = base64.b64encode(hashlib.sha1(self._key + GUID).digest()).decode()
        if status.split(" ")[1:2] != ["101"]:
            raise HandshakeFailed(f"the worker answered {status[:80]!r}")
        if headers.get("sec-websocket-accept") != accept:
            raise HandshakeFailed("the worker's Sec-WebSocket-Accept does not match")
        self.subprotocol = headers.get("sec-websocket-protocol") or None

    # -- frames ------------------------------------------------------------------------
    def data_received(self, data: bytes) -> None:
        if not self.opened.done():
            self._head += data
            end = self._head.find(b"\r\n\r\n")
            if end < 0:
                if len(self._head) > MAX_HEAD:
                    self._fail(HandshakeFailed("the worker's handshake answer is too long"))
                return
            head, data = bytes(self._head[:end]), bytes(self._head[end + 4 :])
            self._head.clear()
            try:
                self._answer(head)
            except HandshakeFailed as e:
                self._fail(e)
                return
            self.opened.set_result(None)
        if self._rest:  # a frame not yet whole: its parts are joined once it is
            self._rest.append(data)
            self._rest_len += len(data)
            if self._rest_len < self._want:
                return
            data, self._rest = b"".join(self._rest), []
        n, i = len(data), 0
        while n - i >= 2 and self.close_code is None:
            if data[i + 1] & 0x80 or data[i] & 0x70:  # a masked server frame, or an extension's bits
                self._protocol_error()
                return
            h, size = _header(data, i)
            end = i + size
            if not h or end > n:
                break
            opcode = data[i] & 0x0F
            if opcode >= CLOSE:
                self._control(opcode, data[i + h : end])
            else:  # a frame at a time (one read is one frame most often: then no copy)
                self._deliver(data if (i, end) == (0, n) else data[i:end])
            i = end
        if i < n and self.close_code is None:
            self._rest, self._rest_len, self._want = [data[i:]], n - i, _header(data, i)[1]

    def _protocol_error(self) -> None:
        """A frame no websockets server sends: the connection is dropped (1002 to the browser)."""
        self.close_code, self._rest = 1002, []
        if self.transport is not None:
            self.transport.abort()

    def _control(self, opcode: int, payload: bytes) -> None:
        if opcode == PING:
            self._write(_frame(PONG, payload))
        elif opcode == CLOSE:
            if len(payload) == 1:  # a close frame's code has two bytes
                self._protocol_error()
                return
            self.close_code = int.from_bytes(payload[:2], "big") if len(payload) >= 2 else 1005
            self.close_reason = payload[2:].decode(errors="replace")
            if not self._close_sent:  # the closing handshake's answer
                self._close_sent = True
                self._write(_frame(CLOSE, payload[:2]))
            if not self.closed.done():
                self.closed.set_result(None)

    def _deliver(self, frame: bytes) -> None:
        if self._done:  # the browser's side has ended: only the worker's close is awaited
            return
        sink = self._sink
        if sink is None or self._blocked:  # not yet accepted, or behind a browser that is behind
            self._out.append(frame)
            self._out_bytes += len(frame)
            if self._out_bytes > HIGH_WATER:
                self._pause()
        elif not sink.is_closing():
            sink.write(frame)
            if sink.get_write_buffer_size() > HIGH_WATER:  # a browser that falls behind
                self._block(sink)

    def _pause(self) -> None:
        """Stop reading the worker (its frames then wait in its own buffers)."""
        if not self._paused and self.transport is not None:
            self._paused = True
            self.transport.pause_reading()

    def _block(self, sink: asyncio.Transport) -> None:
        self._blocked = True
        self._pause()
        self._drainer = asyncio.ensure_future(self._drain(sink))

    async def _drain(self, sink: asyncio.Transport) -> None:
        """Write what waits here as the browser's socket drains, then read the worker again."""
        while not self._done and not sink.is_closing():
            if sink.get_write_buffer_size() > LOW_WATER:
                await asyncio.sleep(0.01)
                continue
            if self._flush(sink):
                break
        self._blocked = False
        self._resume()

    def _flush(self, sink: asyncio.Transport) -> bool:
        """Write what waits here while the browser's socket takes it; True if nothing is left."""
        while self._out and sink.get_write_buffer_size() <= HIGH_WATER and not sink.is_closing():
            frame = self._out.popleft()
            self._out_bytes -= len(frame)
            sink.write(frame)
        return not self._out

    def _resume(self) -> None:
        if self._paused and self.transport is not None and not self.transport.is_closing():
            self._paused = False
            self.transport.resume_reading()

    async def forward(self, sink: asyncio.Transport) -> None:
        """Copy the worker's data frames to ``sink`` until the worker closes (or is lost);
        nothing after: the browser's close frame follows from the caller."""
        self._sink = sink
        if not self._flush(sink):  # what came before the browser was accepted, as far as it goes
            self._block(sink)
        else:
            self._resume()
        try:
            await asyncio.shield(self.closed)
            while self._out and not sink.is_closing():  # the worker's last frames, before its close
                sink.write(self._out.popleft())
        finally:
            self._sink, self._done = None, True
            self._out.clear()

    def connection_lost(self, exc: Exception | None) -> None:
        if self.close_code is None:
            self.close_code = 1006  # no close frame: the worker died
        if not self.opened.done():
            self.opened.set_exception(HandshakeFailed("the worker closed the connection"))
        if not self.closed.done():
            self.closed.set_result(None)
        self._sink = None

    def _fail(self, e: Exception) -> None:
        if not self.opened.done():
            self.opened.set_exception(e)
        if self.transport is not None:
            self.transport.abort()

    def _write(self, data: bytes) -> None:
        if self.transport is not None and not self.transport.is_closing():
            self.transport.write(data)

    # -- what proxy.pipe calls ---------------------------------------------------------
    async def send(self, data: bytes | str) -> None:
        if self._close_sent or self.close_code is not None:  # nothing after a close (RFC 6455 5.5.1)
            raise ConnectionError("the lab's WebSocket is closing")
        if isinstance(data, str):
            self._write(_frame(0x1, data.encode()))
        else:
            self._write(_frame(0x2, bytes(data)))

    async def close(self, code: int = 1000) -> None:
        """Start the closing handshake (unless the worker has), and wait for its end."""
        self._done = True
        self._out.clear()
        self._resume()  # the worker's close answer must be read
        if not self._close_sent and self.close_code is None:
            self._close_sent = True
            self._write(_frame(CLOSE, code.to_bytes(2, "big")))
        await asyncio.shield(self.closed)
        if self.transport is not None:
            self.transport.close()


async def connect(url: str, subprotocols: list[str], timeout: float) -> Upstream:
    """A frame-level WebSocket client of the worker at ``url`` (ws://127.0.0.1:port/path)."""
    u = urlsplit(url)
    loop = asyncio.get_running_loop()
    async with asyncio.timeout(timeout):
        _, up = await loop.create_connection(Upstream, u.hostname, u.port)
        try:
            up.request(u.path or "/", u.netloc, subprotocols)
            await up.opened
        except BaseException:
            if up.transport is not None:
                up.transport.abort()
            raise
    return up
