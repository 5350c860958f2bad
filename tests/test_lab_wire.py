"""``server.wire.apply`` queues exactly the messages viser's own property setters queue (it
only skips their validation), for every kind of update the lab sends per frame."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest
import viser
from live_server import free_port

from footlab.server import wire


@pytest.fixture(scope="module")
def server():
    s = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    yield s
    s.stop()


def queued(server, assign) -> list:
    """The messages ``assign`` queues."""
    got = []
    ws = server._websock_server
    original = ws.queue_message
    ws.queue_message = lambda m: (got.append(m), original(m))[1]
    try:
        assign()
    finally:
        ws.queue_message = original
    return got


def serial(messages: list) -> list:
    """(type, serialisable form, binary buffers) of each message, as viser sends it."""
    out = []
    for m in messages:
        buffers: list = []
        d = m.as_serializable_dict(buffers)
        out.append((type(m).__name__, d, [bytes(b) for b in buffers]))
    return out


def both(server, make, prop, value):
    """What viser's setter and ``wire.apply`` queue for the same update, on twin handles."""
    a, b = make("a"), make("b")
    viser_way = serial(queued(server, lambda: setattr(a, prop, value)))
    ours = serial(queued(server, lambda: wire.apply([(b, prop, value)])))
    for m in viser_way + ours:  # the node's name differs; nothing else may
        m[1].pop("name", None)
        m[1].pop("uuid", None)
    return viser_way, ours, a, b


def test_pose_visibility_points_text_colour_plots_and_markdown_match_viser(server):
    sc, gui = server.scene, server.gui
    cases = [
        (lambda n: sc.add_frame(f"/f_{n}", show_axes=False), "position", np.array([0.1, -0.2, 0.3])),
        (lambda n: sc.add_frame(f"/g_{n}", show_axes=False), "wxyz", np.array([0.9, 0.1, 0.2, 0.3])),
        (lambda n: sc.add_icosphere(f"/s_{n}", radius=0.1), "visible", False),
        (
            lambda n: sc.add_arrows(
                f"/a_{n}",
                points=np.zeros((1, 2, 3)),
                colors=(1, 2, 3),
                shaft_radius=0.01,
                head_radius=0.02,
                head_length=0.03,
            ),
            "points",
            np.array([[[0.0, 0.1, 0.2], [0.3, 0.4, 0.5]]]),
        ),
        (lambda n: sc.add_label(f"/l_{n}", "x"), "text", "left: on its heel"),
        (lambda n: sc.add_box(f"/b_{n}", color=(1, 2, 3), dimensions=(1, 1, 1)), "color", (230, 180, 0)),
        (lambda n: gui.add_markdown("x"), "content", "t = 1.00 s · case **coupled**"),
        (
            lambda n: gui.add_uplot(
                tuple(np.zeros(1) for _ in range(3)), ({"label": "t"}, {"label": "a"}, {"label": "b"})
            ),
            "data",
            (np.linspace(0, 1, 50), np.sin(np.linspace(0, 1, 50)), np.cos(np.linspace(0, 1, 50))),
        ),
    ]
    for make, prop, value in cases:
        viser_way, ours, a, b = both(server, make, prop, value)
        assert viser_way, f"{prop}: viser queued nothing; the comparison would be empty"
        if prop == "data":  # a plot's data go as float32 (wire.PLOT_DTYPE), the rest as viser's
            (kind, _, buffers), (our_kind, our_d, our_buffers) = viser_way[0], ours[0]
            assert our_kind == kind and all(x["dtype"] == "<f4" for x in our_d["updates"]["data"])
            assert our_buffers == [np.frombuffer(b).astype(np.float32).tobytes() for b in buffers]
            assert all(
                x.dtype == np.float32 and np.array_equal(x, y.astype(np.float32))
                for x, y in zip(b.data, a.data)
            )
            continue
        assert ours == viser_way, f"{prop}: wire.apply queued {ours}, viser {viser_way}"
        got_a, got_b = getattr(a, prop), getattr(b, prop)
        if isinstance(got_a, tuple) and got_a and isinstance(got_a[0], np.ndarray):
            assert all(np.array_equal(x, y) for x, y in zip(got_a, got_b, strict=True))
        else:
            assert np.array_equal(np.asarray(got_a), np.asarray(got_b)), f"{prop}: the handle's state differs"


def test_the_queued_array_is_a_copy(server):
    arrows = server.scene.add_arrows(
        "/copy",
        points=np.zeros((1, 2, 3)),
        colors=(1, 2, 3),
        shaft_radius=0.01,
        head_radius=0.02,
        head_length=0.03,
    )
    pts = np.ones((1, 2, 3), dtype=np.float32)
    got = queued(server, lambda: wire.apply([(arrows, "points", pts)]))
    pts[:] = 7.0  # the caller reuses its buffer before viser has sent the message
    assert serial(got)[0][2] == [np.ones((1, 2, 3), dtype=np.float32).tobytes()]


def test_messages_pushed_from_threads_wake_the_loop_and_never_race_its_waiters():
    """viser's message buffer is pushed from the scheduler and callback threads while its
    event loop waits on it: every push must wake the loop (no lost wakeup), and a push
    must never walk the loop's waiters from another thread."""
    import asyncio
    import sys
    import threading

    from viser import _messages as M
    from viser.infra._async_message_buffer import AsyncMessageBuffer

    loop = asyncio.new_event_loop()
    buf = AsyncMessageBuffer(loop, persistent_messages=False)
    assert isinstance(buf.message_event, wire.LoopSideEvent)
    pushes, errors = 20_000, []
    seen = threading.Event()

    async def consume() -> None:  # what viser's window loop does: wait, clear, read the counter
        while buf.message_counter < pushes * 2:
            await buf.message_event.wait()
            buf.message_event.clear()
        seen.set()

    def push() -> None:
        try:
            for i in range(pushes):
                buf.push(M.SetPositionMessage(f"/n{i % 7}", (0.0, 0.0, float(i))))
        except Exception as e:  # noqa: BLE001 - the race surfaces as any error in push
            errors.append(e)

    # Threads switched as often as possible: with a plain asyncio.Event in the buffer this
    # loses the loop's wakeup in every run (its future is completed from the pushing thread).
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        runner = threading.Thread(target=loop.run_until_complete, args=(consume(),), daemon=True)
        runner.start()
        threads = [threading.Thread(target=push) for _ in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        woke = seen.wait(10)
    finally:
        sys.setswitchinterval(interval)
    assert woke, f"the loop missed a wakeup: {buf.message_counter} pushed"
    runner.join(5)
    loop.close()
    assert not errors, errors[:3]


class Sent(Exception):
    """Stops a producer after its first window."""


class Socket:
    """What a producer sends to one connection (its first window)."""

    def __init__(self) -> None:
        self.got: list[bytes] = []

    async def send(self, data: bytes) -> None:
        self.got.append(data)
        raise Sent


def decode(data: bytes) -> tuple[dict, bytes]:
    """A window's msgpack part (less its timestamp) and its binary part, as viser's client reads it."""
    import msgspec
    import zstandard

    n = int.from_bytes(data[8:16], "little")
    inner = msgspec.msgpack.decode(zstandard.ZstdDecompressor().decompress(data[16 : 16 + n]))
    inner.pop("timestampSec")
    start = 16 + n + (8 - (16 + n) % 8) % 8  # the arrays start 8-byte aligned
    return inner, data[start:]


def test_a_broadcast_window_is_encoded_once_for_every_connection_as_viser_encodes_it():
    import asyncio

    from viser import _messages as M
    from viser.infra._async_message_buffer import AsyncMessageBuffer

    async def first_window(producer, buffer, client_id: int) -> bytes:
        sock = Socket()
        with pytest.raises(Sent):
            await producer(sock, buffer, client_id)
        return sock.got[0]

    async def go() -> None:
        buffer = AsyncMessageBuffer(asyncio.get_running_loop(), persistent_messages=True)
        buffer.push(M.SetPositionMessage("/body", (0.1, 0.2, 0.3)))
        buffer.push(M.SetOrientationMessage("/body", (1.0, 0.0, 0.0, 0.0)))
        points = np.arange(6, dtype=np.float32).reshape(1, 2, 3)  # an array: a binary buffer
        buffer.push(M.SceneNodeUpdateMessage("/force", {"points": points}))
        viser_way = await first_window(wire._viser_producer, buffer, 0)
        a = await first_window(wire._shared_producer, buffer, 1)
        b = await first_window(wire._shared_producer, buffer, 2)
        assert a is b, "the second connection's same window is not encoded again"
        assert decode(a) == decode(viser_way), "the shared window differs from viser's own"
        assert len(decode(a)[0]["messages"]) == 3 and decode(a)[1], "three messages, one with an array"
        own = AsyncMessageBuffer(asyncio.get_running_loop(), persistent_messages=False)
        own.push(M.SetPositionMessage("/body", (0.1, 0.2, 0.3)))
        assert (
            decode(await first_window(wire._shared_producer, own, 3))[0]["messages"]
            == (decode(a)[0]["messages"][:1])
        ), "a client's own buffer is encoded as viser does"

    asyncio.run(go())


def test_a_frame_s_messages_are_serialised_as_viser_serialises_them(monkeypatch):
    from viser import _messages as M

    plain = [  # what a frame queues: built directly
        M.SetPositionMessage("/body", (0.1, -0.2, 1.3)),
        M.SetOrientationMessage("/feet/left", (1.0, 0.0, 0.0, 0.0)),
        M.SetSceneNodeVisibilityMessage("/markers/cop_left", False),
        M.GuiUpdateMessage("a1b2", {"content": "<svg viewBox='0 0 4 3'></svg>"}),
        M.GuiUpdateMessage("a1b2", {"_markdown": "t = 3.19 s", "visible": True, "value": 0.5}),
        M.SceneNodeUpdateMessage("/markers/contact_left", {"text": "flat", "position": (0.0, 1.0, 2.0)}),
        M.GuiUpdateMessage("a1b2", {"data": (np.arange(3.0), np.ones(3, np.float32))}),  # a plot
        M.SceneNodeUpdateMessage("/force", {"points": np.zeros((1, 2, 3), np.float32)}),  # an arrow
        M.GuiUpdateMessage("a1b2", {"data": (np.arange(2.0),), "title": "CoP", "scale": 2.0}),
        M.GuiUpdateMessage("a1b2", {"data": (np.arange(3.0), np.ones(3)), "marks": 3}),  # an int after arrays
        M.GuiUpdateMessage("a1b2", {"options": {"nested": (1.0,)}}),
        M.GuiUpdateMessage(  # a plot's axes and scales: lists and dicts of plain values
            "a1b2",
            {
                "axes": (
                    {"label": "t", "size": 26, "splits": [1.0, 2.0], "grid": {"show": True, "dash": [6, 4]}},
                ),
                "scales": {"x": {"time": False, "range": [0.5, 10.5]}, "y": {"range": [-1.0, 1.0]}},
                "padding": (10, 8, 0, 0),
                "hidden": None,
            },
        ),
        M.GuiUpdateMessage("a1b2", {"series": [[np.arange(2.0), 1], ({"k": np.ones(2, np.float32)},)]}),
    ]
    plain[1].owner = "client-3"
    odd = [  # not plain: viser's own walk converts these (or copies the arrays)
        M.SetPositionMessage("/body", tuple(np.float32([0.1, 0.2, 0.3]))),
        M.SetOrientationMessage("/body", (1, 0, 0, 0)),
        M.SetSceneNodeVisibilityMessage("/body", np.bool_(True)),
        M.GuiUpdateMessage("a1b2", {"value": 3, "scale": np.float64(2.0)}),
        M.GuiUpdateMessage("a1b2", {"data": (np.arange(6.0)[::2],)}),  # not contiguous
        M.SceneNodeUpdateMessage("/force", {"points": np.zeros((1, 2, 3), np.float32)[:, :, :2]}),
        M.GuiUpdateMessage("a1b2", {"axes": [{"size": np.int64(3)}]}),  # a numpy scalar, nested
        M.GuiUpdateMessage("a1b2", {"data": (np.arange(3.0),), "ticks": {1: "one"}}),  # an int key
        M.GuiUpdateMessage("a1b2", {"splits": [1.0, np.float32(2.0)]}),
        M.GuiUpdateMessage("a1b2", {"flag": np.bool_(False), "name": np.str_("x")}),
        # nested: a longdouble (its .item() is a longdouble: float() first) and an array's subclass
        M.GuiUpdateMessage("a1b2", {"k": [np.longdouble(1.5), np.float16(0.5), np.uint64(2**63)]}),
        M.GuiUpdateMessage("a1b2", {"k": [np.arange(2.0).view(type("Sub", (np.ndarray,), {}))]}),
    ]

    def viser_window(messages):
        buffers: list = []  # one window: the buffers' indices run on across its messages
        packed = msgspec.msgpack.encode(tuple(m.as_serializable_dict(buffers) for m in messages))
        return packed, [bytes(b) for b in buffers]

    def our_window(messages):
        packed, buffers = wire._window().messages(messages)
        return bytes(packed), [bytes(b) for b in buffers]

    for window in [[m] for m in plain + odd] + [
        plain + odd,
        odd + plain,
        plain[::2] + odd[::3] + plain[1::2],
    ]:
        (ours, our_buffers), (theirs, their_buffers) = our_window(window), viser_window(window)
        assert ours == theirs, (window, msgspec.msgpack.decode(ours), msgspec.msgpack.decode(theirs))
        assert our_buffers == their_buffers

    walks = []
    walk = M.Message.as_serializable_dict
    monkeypatch.setattr(
        M.Message, "as_serializable_dict", lambda self, b=None: (walks.append(self), walk(self, b))[1]
    )
    our_window(plain)
    assert walks == [], "every plain message is encoded without viser's walk"
    our_window(odd)  # a field to convert is viser's walk; a dict's odd values are the hook's
    assert [id(m) for m in walks] == [id(odd[i]) for i in (0, 1, 2, 3, 9)]


def test_one_wakeup_wakes_each_event_loop_once_for_a_whole_send_phase():
    """Inside ``one_wakeup`` an ``atomic()`` block that ends does not write to its loop's
    self-pipe (each write hands the GIL to the loop it wakes); the block's end wakes every
    buffer in one call per loop. Outside it, viser wakes the loop at each block's end."""
    import asyncio
    import threading

    from viser import _messages as M
    from viser.infra._async_message_buffer import AsyncMessageBuffer

    loops = [asyncio.new_event_loop() for _ in range(2)]
    calls = {id(loop): 0 for loop in loops}
    for loop in loops:
        real = loop.call_soon_threadsafe

        def counting(*args, loop=loop, real=real):
            calls[id(loop)] += 1
            return real(*args)

        loop.call_soon_threadsafe = counting  # type: ignore[method-assign]
    buffers = [AsyncMessageBuffer(loops[i % 2], persistent_messages=False) for i in range(6)]
    woken = [threading.Event() for _ in buffers]

    async def wait(b: AsyncMessageBuffer, done: threading.Event) -> None:
        await b.message_event.wait()
        done.set()

    async def wait_all(loop: asyncio.AbstractEventLoop) -> None:
        await asyncio.gather(*(wait(b, e) for b, e in zip(buffers, woken) if b.event_loop is loop))

    runners = []
    for loop in loops:
        runners.append(threading.Thread(target=loop.run_until_complete, args=(wait_all(loop),)))
        runners[-1].start()
    try:

        def frame(b: AsyncMessageBuffer) -> None:  # what LabView.flush does, in client.atomic()
            b.atomic_start()
            b.atomic_start()  # nested, as atomic() inside atomic()
            b.push(M.SetPositionMessage("/body", (0.0, 0.0, 1.0)))
            b.atomic_end()
            b.atomic_end()

        base = dict(calls)
        with wire.one_wakeup():
            for b in buffers:
                frame(b)
            with wire.one_wakeup():  # nested: the outer one wakes
                frame(buffers[0])
            assert calls == base, "a loop was woken inside one_wakeup"
            assert not any(e.is_set() for e in woken)
        assert all(calls[k] - base[k] == 1 for k in calls), calls
        assert all(e.wait(5) for e in woken), "a buffer's waiter was not woken"
        assert all(b.atomic_counter == 0 for b in buffers)
        base = dict(calls)
        frame(buffers[0])  # outside: viser's own wake-up, once per block
        assert calls[id(loops[0])] - base[id(loops[0])] == 1
    finally:
        for r in runners:
            r.join(5)
        for loop in loops:
            loop.close()


def test_windows_are_viser_s_windows_sent_without_its_pauses():
    """``wire.windows`` yields what viser's ``window_generator`` yields, for a client's own
    buffer and a broadcast one: the backlog, then the end-of-replay marker, never a message
    excluded for that client, nothing inside an ``atomic()`` block, at most
    ``max_window_size`` messages; it ends when the buffer is done, and drops its cursor.
    Unlike viser's, a window is ready as soon as its messages are in (no timer)."""
    import asyncio

    from viser import _messages as M
    from viser.infra._async_message_buffer import AsyncMessageBuffer

    def pos(i: int, excluded: int | None = None) -> M.Message:
        m = M.SetPositionMessage(f"/n{i % 150}", (float(i), 0.0, 0.0))
        m.excluded_self_client = excluded
        return m

    def names(window) -> list:
        return [(type(m).__name__, getattr(m, "name", None), getattr(m, "position", None)) for m in window]

    async def ready(task: asyncio.Task, turns: int = 20) -> bool:
        for _ in range(turns):  # loop turns only: a timer would not fire in them
            if task.done():
                return True
            await asyncio.sleep(0)
        return task.done()

    async def script(buffer: AsyncMessageBuffer, gen, theirs: bool) -> list:
        got = []

        async def next_window(*pushed: M.Message) -> list:
            task = asyncio.ensure_future(gen.__anext__())
            if pushed:  # pushed while the generator waits for them
                assert not await ready(task)
                for m in pushed:
                    buffer.push(m)
            if not theirs:
                assert await ready(task), "a window waits for a timer"
            return names(await task)

        got.append(await next_window())  # the backlog, then the marker
        got.append(await next_window(pos(3, excluded=7), pos(4)))  # the excluded one left out
        buffer.atomic_start()
        buffer.push(pos(5))
        task = asyncio.ensure_future(gen.__anext__())
        assert not await ready(task), "a window inside an atomic() block"
        buffer.atomic_end()
        got.append(names(await task))
        for i in range(6, 136):  # more than a window holds
            buffer.push(pos(i))
        got.append(await next_window())
        got.append(await next_window())
        buffer.set_done()
        with pytest.raises(StopAsyncIteration):
            await gen.__anext__()
        await gen.aclose()
        assert 7 not in buffer.generator_cursors, "a departed client holds the GC floor"
        return got

    async def both(persistent: bool) -> tuple[list, list]:
        out = []
        for theirs in (False, True):
            buffer = AsyncMessageBuffer(asyncio.get_running_loop(), persistent_messages=persistent)
            buffer.push(pos(1))
            buffer.push(pos(2))
            marker = M.ReplayDoneMessage()
            gen = buffer.window_generator(7, marker) if theirs else wire.windows(buffer, 7, marker)
            out.append(await script(buffer, gen, theirs))
        return out[0], out[1]

    async def cancelled() -> None:  # a tab closed while its producer waits: viser cancels it
        buffer = AsyncMessageBuffer(asyncio.get_running_loop(), persistent_messages=True)
        gen = wire.windows(buffer, 9)
        task = asyncio.ensure_future(gen.__anext__())
        assert not await ready(task) and 9 in buffer.generator_cursors
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        await gen.aclose()
        assert 9 not in buffer.generator_cursors, "a cancelled client holds the GC floor"

    for persistent in (False, True):
        ours, theirs = asyncio.run(both(persistent))
        assert ours == theirs, (persistent, ours, theirs)
        assert [len(w) for w in ours] == [3, 1, 1, 128, 2]
    asyncio.run(cancelled())


def test_the_zstd_compressor_is_one_per_thread():
    """Every producer of an event loop compresses with its thread's one compressor (their
    calls never overlap); another thread, another loop, gets its own."""
    import threading

    other: list = []
    t = threading.Thread(target=lambda: other.append(wire._compressor()))
    t.start()
    t.join()
    assert wire._compressor() is wire._compressor()
    assert other[0] is not wire._compressor()


def test_a_window_written_straight_to_the_socket_is_the_frame_websockets_would_send():
    """``write_frame`` against websockets' own ``send`` on a real connection: every length
    class of the frame header (7-bit, 16-bit, 64-bit), read back by websockets' client; and
    the usual way taken (False) whenever ``send`` would do more than write: an extension
    (permessage-deflate), data already queued (flow control), the connection closing."""
    import asyncio

    import websockets

    sizes = [0, 1, 125, 126, 4000, 65535, 65536, 200_000]
    fallbacks: list[bool] = []

    async def handler(ws):
        if ws.protocol.extensions:  # permessage-deflate: send() would compress
            fallbacks.append(wire.write_frame(ws, b"deflated"))
            await ws.send(b"deflated")
            return
        for n in sizes:
            data = bytes(range(256)) * (n // 256) + bytes(n % 256)
            assert wire.write_frame(ws, data), f"{n} bytes: the fast path not taken on an idle connection"
            await ws.send(data)
        big = b"q" * (32 << 20)
        ws.transport.write(b"\x82\x7f" + len(big).to_bytes(8, "big") + big)  # more than the sockets hold
        fallbacks.append(wire.write_frame(ws, b"late"))  # queued behind it: left to send()
        ws.transport.resume_reading()
        await ws.close()
        fallbacks.append(wire.write_frame(ws, b"after"))

    async def main():
        async with websockets.serve(handler, "127.0.0.1", 0, max_size=None) as srv:
            port = srv.sockets[0].getsockname()[1]
            async with websockets.connect(f"ws://127.0.0.1:{port}") as c:
                assert await c.recv() == b"deflated"
            async with websockets.connect(f"ws://127.0.0.1:{port}", max_size=None, compression=None) as c:
                got = [await c.recv() for _ in range(2 * len(sizes) + 1)]
                with pytest.raises(websockets.ConnectionClosed):
                    await c.recv()
        return got

    got = asyncio.run(main())
    for i, n in enumerate(sizes):
        want = bytes(range(256)) * (n // 256) + bytes(n % 256)
        assert got[2 * i] == want and got[2 * i + 1] == want, f"{n} bytes"
    assert len(got[-1]) == 32 << 20
    assert fallbacks == [False, False, False]


def test_a_frame_is_one_entry_of_its_client_s_buffer_and_reads_as_if_pushed_one_by_one():
    """Inside ``wire.batched(client)`` what is queued for that client becomes one entry of its
    buffer; a window holds its messages in order, the same as viser's buffer would after the
    same pushes one by one (its culling included: a frame queued before the client took the
    last is merged, the newest of each key last). Other connections' messages, a broadcast
    buffer's, and what comes after a window took the entry are pushed as viser pushes them."""
    import asyncio
    from types import SimpleNamespace

    import zstandard
    from viser import _messages as M
    from viser.infra import _infra
    from viser.infra._async_message_buffer import AsyncMessageBuffer

    loop = asyncio.new_event_loop()

    class Connection(_infra.WebsockMessageHandler):
        def __init__(self, persistent: bool = False) -> None:
            super().__init__()
            self.buffer = AsyncMessageBuffer(loop, persistent_messages=persistent)

        def get_message_buffer(self) -> AsyncMessageBuffer:
            return self.buffer

    def pos(name: str, x: float) -> M.Message:
        return M.SetPositionMessage(name, (x, 0.0, 0.0))

    def text(uuid: str, content: str) -> M.Message:
        return M.GuiUpdateMessage(uuid, {"content": content, "data": (np.arange(2.0) + len(content),)})

    def frame(connection: Connection, client, messages, elsewhere=()) -> None:
        with wire.batched(client):
            for m in messages:
                connection.queue_message(m)
            for other, m in elsewhere:
                other.queue_message(m)

    def window(buffer: AsyncMessageBuffer) -> list:
        gen = wire.windows(buffer, 1)
        got = loop.run_until_complete(gen.__anext__())
        loop.run_until_complete(gen.aclose())
        return wire.window_messages(wire._encode(got, zstandard.ZstdCompressor()))

    def pushed_one_by_one(messages) -> list:
        buffer = AsyncMessageBuffer(loop, persistent_messages=False)
        for m in messages:
            buffer.push(m)
        return window(buffer)

    mine, other, broadcast = Connection(), Connection(), Connection(persistent=True)
    client = SimpleNamespace(_websock_connection=mine)
    first = [pos("/a", 1.0), pos("/b", 1.0), text("u1", "x")]
    second = [pos("/b", 2.0), text("u1", "yy"), pos("/c", 2.0)]
    frame(mine, client, first, elsewhere=[(other, pos("/z", 0.0)), (other, pos("/y", 0.0))])
    frame(mine, client, second)
    assert len(mine.buffer.message_from_id) == 1, "two frames before a window: one entry"
    assert wire.merged(client) == 1 and wire.merged(SimpleNamespace(_websock_connection=other)) == 0
    assert len(other.buffer.message_from_id) == 2, "another client's messages are its own"
    ours = window(mine.buffer)
    assert ours == pushed_one_by_one(first + second)
    assert [m["name"] if "name" in m else m["updates"]["content"] for m in ours] == ["/a", "/b", "yy", "/c"]

    frame(mine, client, [pos("/a", 3.0)])
    (entry,) = mine.buffer.message_from_id.values()
    mine.queue_message(pos("/d", 4.0))  # outside a frame: an entry of its own, after it
    frame(mine, client, [pos("/a", 5.0)])
    assert len(mine.buffer.message_from_id) == 3, "a frame is merged only into the last entry"
    one_each = [
        wire.window_messages(wire._encode([m], zstandard.ZstdCompressor()))[0]
        for m in (pos("/a", 3.0), pos("/d", 4.0), pos("/a", 5.0))
    ]
    # viser would have dropped /a at 3.0 for the newer one; kept, it is overwritten in order
    assert window(mine.buffer) == one_each
    assert entry.taken, "a window took it"
    frame(mine, client, [pos("/a", 6.0)])
    (fresh,) = mine.buffer.message_from_id.values()
    assert (
        fresh is not entry and not fresh.taken and [m.position for m in fresh.messages] == [(6.0, 0.0, 0.0)]
    )
    assert wire.merged(client) == 1, "a frame after a window took the last, or after a message, is not merged"

    frame(broadcast, SimpleNamespace(_websock_connection=broadcast), first)
    assert [type(m) for m in broadcast.buffer.message_from_id.values()] == [type(m) for m in first]

    # A removal merged into a frame the client has not taken drops that entity's updates, as
    # viser's push does.
    window(mine.buffer)
    frame(mine, client, [pos("/r", 1.0), pos("/s", 1.0)])
    frame(mine, client, [M.RemoveSceneNodeMessage("/r")])
    assert wire.merged(client) == 2
    assert window(mine.buffer) == pushed_one_by_one(
        [pos("/r", 1.0), pos("/s", 1.0), M.RemoveSceneNodeMessage("/r")]
    )

    # Another thread's message for the client, queued while a frame is collected, goes on the
    # wire where it was queued: after what the frame had queued before it, before the rest.
    import threading

    with wire.batched(client):
        mine.queue_message(pos("/a", 7.0))
        callback = threading.Thread(target=mine.queue_message, args=(text("u2", "from a callback"),))
        callback.start()
        callback.join()
        mine.queue_message(pos("/b", 8.0))
    got = window(mine.buffer)
    assert [m.get("name") or m["updates"]["content"] for m in got] == ["/a", "from a callback", "/b"]
    assert wire.merged(client) == 2, "the frame so far and its rest after a callback's message: not merged"

    # A message viser records (a scene serializer registered meanwhile) is queued as viser
    # queues it, after what the frame had before it.
    recorded: list = []
    with wire.batched(client):
        mine.queue_message(pos("/c", 9.0))
        mine._record_handles.append(SimpleNamespace(_insert_message=recorded.append))
        mine.queue_message(pos("/d", 9.0))
    mine._record_handles.clear()
    assert [m["name"] for m in window(mine.buffer)] == ["/c", "/d"] and [m.name for m in recorded] == ["/d"]
    loop.close()


def test_every_window_a_live_session_sends_is_encoded_as_viser_encodes_it(monkeypatch):
    """A real session (its whole GUI built, a case change, pushes, a fall and a reset): each
    window's messages as ``_encode`` packs them are, byte for byte, viser's own walk."""
    import threading
    import time

    from lab_client import LabClient

    from footlab.server.lab import Lab

    compared, differ, lock = [], [], threading.Lock()
    encode = wire._encode

    def checked(outgoing, zstd):
        messages = list(wire._unbatched(outgoing))
        ours, our_buffers = wire._window().messages(messages)
        buffers: list = []
        theirs = msgspec.msgpack.encode(tuple(m.as_serializable_dict(buffers) for m in messages))
        with lock:
            compared.append(len(our_buffers))
            if bytes(ours) != theirs or [bytes(b) for b in our_buffers] != [bytes(b) for b in buffers]:
                differ.append([type(m).__name__ for m in messages])
        return encode(outgoing, zstd)

    monkeypatch.setattr(wire, "_encode", checked)
    lab = Lab(max_sessions=1, port=free_port())
    try:
        tab = LabClient(lab.port, lab.registry.reserve())
        tab.set("Controller case", "independent")  # rocks and falls: arrows, bars, notifications
        for label in ("Push forward", "Push backward", "Reset"):
            time.sleep(0.7)
            tab.set(label, True)
        time.sleep(2.0)
        tab.close()
    finally:
        lab.stop()
    assert len(compared) > 60 and sum(n > 0 for n in compared) > 10, "frames and plot rounds were sent"
    assert differ == [], differ[:3]


def test_a_lab_s_viser_server_prints_no_banner_with_its_internal_port(capsys):
    server = wire.quiet_server("127.0.0.1", 0)
    try:
        out = capsys.readouterr().out
        assert str(server.get_port()) not in out and "viser" not in out, out
    finally:
        server.stop()
