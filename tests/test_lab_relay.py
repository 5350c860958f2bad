"""The raw relay (``server.relay``) against a real websockets server as the worker, on real
sockets: frames of every length reach the browser's socket byte for byte, control frames are
answered and not passed on, the browser's messages arrive masked and whole, a slow browser
stops the reading instead of growing a buffer, and a refused or dead worker is told apart.
The bytes the browser would receive are parsed by websockets' own (client-side) parser."""

from __future__ import annotations

import asyncio
import socket

import pytest
import websockets
from websockets.frames import Opcode
from websockets.protocol import Protocol, Side, State

from footlab.server import relay

PROTO = "viser-v-test"


def frames_in(data: bytes) -> list:
    """The frames a browser would read from ``data``, by websockets' parser."""
    p = Protocol(Side.CLIENT, state=State.OPEN, max_size=None)
    p.receive_data(data)
    return p.events_received()


async def sink():
    """A browser's socket as the relay sees it (a transport), and its peer (the browser)."""
    a, b = socket.socketpair()
    b.setblocking(False)
    transport, _ = await asyncio.get_running_loop().create_unix_connection(asyncio.Protocol, sock=a)
    return transport, b


def drain(b: socket.socket) -> bytes:
    out = bytearray()
    while True:
        try:
            chunk = b.recv(1 << 20)
        except BlockingIOError:
            return bytes(out)
        if not chunk:
            return bytes(out)
        out += chunk


async def received(transport, browser, forwarding=None) -> bytes:
    """All the browser gets: read until ``forwarding`` (if any) has ended and nothing waits in
    its socket's buffer; then both ends closed."""
    data = bytearray()
    while (forwarding is not None and not forwarding.done()) or transport.get_write_buffer_size():
        data += drain(browser)
        await asyncio.sleep(0.005)
    await asyncio.sleep(0.05)
    data += drain(browser)
    transport.close()
    browser.close()
    return bytes(data)


def test_frames_of_every_length_pass_whole_and_control_frames_are_answered_here():
    sent = [b"x" * 10, bytes(range(200)), b"\x00\xff" * 35_000, b"", "a text", b"y" * 125, b"z" * 126]
    sent.append(bytes(range(256)) * (5 << 12))  # 5 MiB: a frame over many reads, joined once
    got_from_browser: list = []

    async def worker(ws):
        got_from_browser.append(await ws.recv())
        for i, m in enumerate(sent):
            await ws.send(m)
            if i == 2:  # a ping between data frames: the relay answers it, the browser never sees it
                await asyncio.wait_for(await ws.ping(b"are you there"), 5)
        await ws.close(1013, "try again later")

    async def main():
        async with websockets.serve(
            worker, "127.0.0.1", 0, subprotocols=[PROTO], ping_interval=None, max_size=None
        ) as srv:
            port = srv.sockets[0].getsockname()[1]
            up = await relay.connect(f"ws://127.0.0.1:{port}/s/token/x", ["other", PROTO], 5)
            assert up.subprotocol == PROTO
            transport, browser = await sink()
            await up.send(b"\x01\x02 a GUI update \xfe")  # masked as a client's must be
            return up, await received(transport, browser, asyncio.ensure_future(up.forward(transport)))

    up, data = asyncio.run(main())
    assert got_from_browser == [b"\x01\x02 a GUI update \xfe"]
    frames = frames_in(data)
    assert [f.opcode for f in frames] == [Opcode.TEXT if isinstance(m, str) else Opcode.BINARY for m in sent]
    assert [f.data for f in frames] == [m.encode() if isinstance(m, str) else m for m in sent]
    assert (up.close_code, up.close_reason) == (1013, "try again later")


def test_a_slow_browser_stops_the_reading_then_gets_everything(monkeypatch):
    """Nothing is written to a browser's socket above the mark (a frame at most beyond it),
    the worker's socket is no longer read, and everything arrives once the browser reads."""
    monkeypatch.setattr(relay, "HIGH_WATER", 256 << 10)
    monkeypatch.setattr(relay, "LOW_WATER", 64 << 10)
    n, size = 200, 32 << 10  # 6.25 MiB in all, far more than the sockets hold

    async def worker(ws):
        for i in range(n):
            await ws.send(bytes([i % 256]) * size)
        await ws.close()

    async def main():
        async with websockets.serve(worker, "127.0.0.1", 0, ping_interval=None, max_size=None) as srv:
            port = srv.sockets[0].getsockname()[1]
            up = await relay.connect(f"ws://127.0.0.1:{port}/", [], 5)
            transport, browser = await sink()
            forwarding = asyncio.ensure_future(up.forward(transport))
            most = 0
            for _ in range(100):  # the browser reads nothing for 2 s
                await asyncio.sleep(0.02)
                most = max(most, transport.get_write_buffer_size())
            return up._paused, most, await received(transport, browser, forwarding)

    paused, most, data = asyncio.run(main())
    assert paused, "a browser that reads nothing paused the worker's connection"
    # one frame at most beyond the mark: what waits is held back a frame at a time
    assert most <= (256 << 10) + size + 16, f"{most} bytes queued for a browser that reads nothing"
    frames = frames_in(data)
    assert [f.data for f in frames] == [bytes([i % 256]) * size for i in range(n)]


def test_a_refused_handshake_and_a_dead_worker_are_told_apart():
    async def refuse(connection, request):
        return connection.respond(403, "no\n")

    async def die(ws):
        await ws.send(b"first")
        ws.transport.abort()  # no close frame: the worker's process was killed

    async def main():
        async with websockets.serve(die, "127.0.0.1", 0, process_request=refuse) as srv:
            port = srv.sockets[0].getsockname()[1]
            with pytest.raises(relay.HandshakeFailed, match="403"):
                await relay.connect(f"ws://127.0.0.1:{port}/", [], 5)
        async with websockets.serve(die, "127.0.0.1", 0) as srv:
            port = srv.sockets[0].getsockname()[1]
            up = await relay.connect(f"ws://127.0.0.1:{port}/", [], 5)
            transport, browser = await sink()
            await asyncio.wait_for(up.forward(transport), 10)
            return up, await received(transport, browser)

    up, data = asyncio.run(main())
    assert up.close_code == 1006 and [f.data for f in frames_in(data)] == [b"first"]


def test_a_browser_that_leaves_while_the_worker_streams_gets_the_closing_handshake_done(monkeypatch):
    """The browser's side ends (``forward`` cancelled) while the worker's frames fill the
    socket and the reading is paused: the relay's close still reads on to the worker's close
    answer (the frames before it dropped), within the proxy's close timeout."""
    monkeypatch.setattr(relay, "HIGH_WATER", 64 << 10)
    monkeypatch.setattr(relay, "LOW_WATER", 16 << 10)
    closed_with: list = []

    async def worker(ws):
        try:
            while True:
                await ws.send(b"f" * (32 << 10))
        except websockets.ConnectionClosed:
            closed_with.append(ws.close_code)

    async def main():
        async with websockets.serve(worker, "127.0.0.1", 0, ping_interval=None) as srv:
            port = srv.sockets[0].getsockname()[1]
            up = await relay.connect(f"ws://127.0.0.1:{port}/", [], 5)
            transport, browser = await sink()
            forwarding = asyncio.ensure_future(up.forward(transport))
            for _ in range(100):
                await asyncio.sleep(0.01)
                if up._paused:
                    break
            paused = up._paused
            forwarding.cancel()  # the browser left
            await asyncio.wait_for(up.close(), 2.0)  # proxy.CLOSE_TIMEOUT
            transport.close()
            browser.close()
            await asyncio.sleep(0.1)
            return paused, up.close_code

    paused, code = asyncio.run(main())
    assert paused, "the browser read nothing: the worker's socket was paused"
    assert code == 1000 and closed_with == [1000]


def test_frames_split_anywhere_across_reads_come_out_whole():
    """The worker's bytes fed a byte at a time, then in odd chunks (a header split anywhere,
    a frame over many reads): the browser's socket gets exactly the data frames, in order;
    websockets' own server framing makes the input."""
    from websockets.frames import Frame

    payloads = [b"", b"a" * 125, b"b" * 126, b"c" * 65_535, b"d" * 65_536, bytes(range(256)) * 3]
    stream = b"".join(Frame(Opcode.BINARY, p).serialize(mask=False, extensions=[]) for p in payloads)

    async def feed(chunk: int) -> bytes:
        up = relay.Upstream()
        up.opened.set_result(None)  # as after the handshake
        transport, browser = await sink()
        up._sink = transport
        for k in range(0, len(stream), chunk):
            up.data_received(stream[k : k + chunk])
        return await received(transport, browser)

    for chunk in (1, 3, 7, 1000, 65_537):
        got = asyncio.run(feed(chunk))
        assert got == stream, f"chunks of {chunk} bytes"
        assert [f.data for f in frames_in(got)] == payloads
