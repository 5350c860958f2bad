"""A frame's updates to viser, sent the cheap way.

Assigning a property of a viser handle (``node.position = p``) validates and compares the
value first: ``np.allclose`` for a pose, a cast and two copies for a plot's arrays. The lab
has done its own comparison already (``Scene.draw`` sends only what moved), and that
validation was most of the cost of drawing a frame (``benchmarks/sessions.py`` prints the
breakdown). ``apply`` builds the same messages viser's setters build and queues them the
same way, keeping the handle's own state in step (a plot's data excepted: they go as
float32, ``PLOT_DTYPE``); anything it does not know goes through the plain assignment. It
relies on viser's message classes and handle internals (viser 1.1): ``tests/test_lab_wire.py``
checks that every fast path queues exactly what viser's own setter queues, so an upgrade
that changes them fails there, not in a browser.

The rest is also about viser's costs: one wake-up of its event loop per send phase
(``one_wakeup``), a frame's messages one entry of its client's buffer (``batched``), a
window's messages encoded by msgspec in one call (``_Window``), a window sent as soon as its
messages are in (``windows``), and a broadcast window encoded once for all the viewers of a
watch (``_shared_producer``).
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import threading
import time
from collections.abc import AsyncGenerator, Callable, Iterable, Iterator, Sequence
from typing import Any, get_args, get_origin

import msgspec
import numpy as np
import numpy.typing as npt
import zstandard
from viser import _messages as M
from viser._gui_handles import GuiMarkdownHandle, GuiUplotHandle
from viser._scene_handles import SceneNodeHandle
from viser.infra import _infra
from viser.infra._async_message_buffer import AsyncMessageBuffer
from viser.infra._messages import Message as InfraMessage
from viser.infra._messages import get_type_hints_cached, wire_field_names
from websockets.asyncio.server import ServerConnection
from websockets.protocol import Side, State

from footlab.server.connections import frame_head


def quiet_server(host: str, port: int) -> Any:
    """A ``viser.ViserServer`` without its banner: viser 1.1 prints one with its own
    loopback port whatever ``verbose`` says, one per worker and per watch, and a lecturer
    reading ``footlab serve``'s output would open that port instead of footlab's."""
    import io

    import viser

    with contextlib.redirect_stdout(io.StringIO()):
        return viser.ViserServer(host=host, port=port, verbose=False)


class LoopSideEvent(asyncio.Event):
    """An ``asyncio.Event`` that only its own event loop sets.

    viser's ``AsyncMessageBuffer.push`` calls ``message_event.set()`` from whichever thread
    pushes (here the scheduler thread and viser's callback threads), then again through
    ``call_soon_threadsafe``. ``asyncio.Event`` is not thread-safe: the off-loop ``set`` walks
    the waiters while the loop adds or removes one, which raised "deque mutated during
    iteration" in a push, failing that frame or that tab's GUI (seen under load in
    ``tests/test_lab_fairness.py``). Every push also sets the event on its loop (directly or
    at ``atomic_end``), and viser's only reader waits on it there, so the off-loop call is
    left out."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        super().__init__()
        self._owner = loop

    def set(self) -> None:
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            return  # another thread: its call_soon_threadsafe(set) follows
        if running is self._owner:
            super().set()


_buffer_init = AsyncMessageBuffer.__init__


def _safe_buffer_init(self: AsyncMessageBuffer, *args: Any, **kwargs: Any) -> None:
    _buffer_init(self, *args, **kwargs)
    self.message_event = LoopSideEvent(self.event_loop)
    self.footlab_merged = 0  # type: ignore[attr-defined]  # frames merged into a pending one (``merged``)


AsyncMessageBuffer.__init__ = _safe_buffer_init  # type: ignore[method-assign]  # before any server is made

# One wake-up of viser's event loop for a whole send phase, not one per session. viser's
# ``atomic_end`` wakes the loop with ``call_soon_threadsafe``, a write to the loop's self-pipe;
# the write releases the GIL, the loop it just woke takes it, and the sending thread waits
# for it back: once per session per tick, the hand-off the scheduler's phases exist to
# avoid. Inside ``one_wakeup()`` the buffers to wake are collected and woken at its end,
# in one call per event loop.
_deferred = threading.local()
_atomic_end = AsyncMessageBuffer.atomic_end


def _deferring_atomic_end(self: AsyncMessageBuffer) -> None:
    pending: dict[int, AsyncMessageBuffer] | None = getattr(_deferred, "buffers", None)
    if pending is None:
        _atomic_end(self)
        return
    with self.buffer_lock:
        self.atomic_counter -= 1
        if self.atomic_counter == 0:
            pending[id(self)] = self


AsyncMessageBuffer.atomic_end = _deferring_atomic_end  # type: ignore[method-assign]


def gone(client: Any) -> bool:
    """The client's connection has closed: viser marks its buffer done before it calls the
    disconnect handlers, and a frame queued meanwhile would never be sent (viser warns)."""
    return bool(client._websock_connection.get_message_buffer().done)


def _wake(buffers: Iterable[AsyncMessageBuffer]) -> None:
    for b in buffers:
        b.message_event.set()


@contextlib.contextmanager
def one_wakeup() -> Iterator[None]:
    """Within this (on one thread), ``atomic()`` blocks that end wake viser's loop once, here."""
    outer = getattr(_deferred, "buffers", None)
    if outer is not None:  # nested: the outer block wakes them
        yield
        return
    pending: dict[int, AsyncMessageBuffer] = {}
    _deferred.buffers = pending
    try:
        yield
    finally:
        _deferred.buffers = None
        by_loop: dict[asyncio.AbstractEventLoop, list[AsyncMessageBuffer]] = {}
        for b in pending.values():
            by_loop.setdefault(b.event_loop, []).append(b)
        for loop, buffers in by_loop.items():
            try:
                loop.call_soon_threadsafe(_wake, buffers)
            except RuntimeError:  # the loop is closed (teardown): nothing to wake, as viser's
                pass


# One entry of a client's buffer per frame, not one per message. viser's ``push`` computes a
# message's redundancy and entity keys and updates four indices under the buffer's lock, and
# the window loop undoes it all again: per message, for the ~5-15 messages of every frame of
# every session. Inside ``batched(client)`` what is queued for that client is collected, in
# order, into one ``FrameBatch`` pushed at the end; a window lays its messages out as if they
# had been pushed one by one. The wire keeps the order in which messages were queued, across
# threads too: a GUI callback's message for that client, queued while a frame is collected,
# first pushes what the frame has so far. viser's culling (a newer message replaces an unsent
# older one with the same redundancy key, so a client that falls behind gets only the newest;
# a removal drops the updates of its entity) is kept: a batch whose predecessor is still the
# last, unsent entry of the buffer is merged into it by the same rules.
class FrameBatch(InfraMessage):
    """One frame's messages to one client, one entry of its buffer (not a viser message type:
    its name is never on the wire, only the messages it holds)."""

    def __init__(self) -> None:
        self.messages: list[M.Message] = []
        self.taken = False  # set (under the buffer's lock) when a window has taken it
        self.key = f"footlab-frame-{next(_batch_ids)}"

    def redundancy_key(self) -> str:
        return self.key  # never culled as a whole: merged (``_push_batch``)

    def merge(self, later: list[M.Message]) -> None:
        """Add ``later``'s messages as viser's ``push`` would add them one by one: each
        replaces an older one with its redundancy key, and a removal drops the older updates
        of its entity."""
        kept: dict[str, M.Message] = {}
        for m in (*self.messages, *later):
            if m.lifecycle_phase == "remove" and m.entity_type is not None and m.entity_id_field:
                gone = (m.entity_type, getattr(m, m.entity_id_field))
                for k in [k for k, o in kept.items() if o.lifecycle_phase and o.entity_state_key() == gone]:
                    del kept[k]
            key = m.redundancy_key()
            kept.pop(key, None)  # the newer goes where viser's push would put it: last
            kept[key] = m
        self.messages = list(kept.values())


_batch_ids = itertools.count()
_batching = threading.local()  # .connection: the one this thread collects a frame for
_queue_message = _infra.WebsockMessageHandler.queue_message


def _batching_queue_message(self: _infra.WebsockMessageHandler, message: InfraMessage) -> None:
    lock = self.__dict__.get("_footlab_lock")
    if lock is None:
        _queue_message(self, message)
        return
    with lock:
        batch: FrameBatch | None = self.__dict__.get("_footlab_batch")
        if batch is not None and getattr(_batching, "connection", None) is self and not self._record_handles:
            batch.messages.append(message)
            return
        # Another thread's message, or one viser records: the frame so far goes first.
        if batch is not None and batch.messages:
            self._footlab_batch = FrameBatch()  # type: ignore[attr-defined]
            _push_batch(self.get_message_buffer(), batch)
        _queue_message(self, message)


_infra.WebsockMessageHandler.queue_message = _batching_queue_message  # type: ignore[method-assign]


@contextlib.contextmanager
def batched(client: Any) -> Iterator[None]:
    """Within this (on one thread), the messages queued for ``client`` go to its buffer as one
    ``FrameBatch``, pushed at the end (or, what was collected so far, when another thread
    queues a message for ``client`` meanwhile)."""
    connection = client._websock_connection
    buffer = connection.get_message_buffer()
    if buffer.persistent_messages or getattr(_batching, "connection", None) is not None:
        yield  # a broadcast buffer keeps its messages for the next client: left to viser
        return
    lock = connection.__dict__.setdefault("_footlab_lock", threading.Lock())
    with lock:
        collecting = connection.__dict__.get("_footlab_batch") is None  # else another thread is
        if collecting:
            connection._footlab_batch = FrameBatch()
    if not collecting:
        yield
        return
    _batching.connection = connection
    try:
        yield
    finally:
        _batching.connection = None
        with lock:
            batch = connection.__dict__.pop("_footlab_batch")
            if batch.messages:
                _push_batch(buffer, batch)


def _push_batch(buffer: AsyncMessageBuffer, batch: FrameBatch) -> None:
    with buffer.buffer_lock:
        tail = buffer.message_from_id.get(buffer.message_counter - 1)
        if type(tail) is FrameBatch and not tail.taken:  # the client has not caught up yet
            tail.merge(batch.messages)
            buffer.footlab_merged += 1  # type: ignore[attr-defined]
            return
    buffer.push(batch)


def merged(client: Any) -> int:
    """How many frames were merged into one still waiting for ``client``'s window: frames
    drawn that its browser never saw as such (viser's loop, or the network, fell behind)."""
    return client._websock_connection.get_message_buffer().footlab_merged


def _unbatched(outgoing: Sequence[InfraMessage]) -> Iterator[M.Message]:
    for m in outgoing:
        if type(m) is FrameBatch:
            yield from m.messages
        else:
            yield m  # type: ignore[misc]


# A window's messages are encoded by msgspec in one call, not walked in Python first. viser's
# producer builds each message's serialisable dict (walking its type hints, and every value
# of a dict) and then msgpacks the dicts; the walk was most of the event loop's work per
# window. Here a message whose fields already hold what the walk would make of them (str,
# bool, float, tuples of floats, and dicts of plain values, arrays and containers of those:
# a frame's poses, visibilities, texts, plots and arrows) goes to msgspec as a dict of its
# fields, and msgspec calls ``_Window.hook`` for what it cannot encode itself: an array
# becomes the placeholder of its appended buffer, a numpy scalar its Python value, and any
# other message is walked by viser when the encoder reaches it, so the buffers keep viser's
# order and the bytes are viser's (``tests/test_lab_wire.py``).
_SCALARS = (str, bool, float)  # a field of one of these types goes as it is, if it holds one
_SHALLOW = frozenset({str, bool, float, int, type(None), np.ndarray, tuple, list, dict})


class _Walked:
    """A message left to viser's walk, done when the encoder reaches it."""

    __slots__ = ("message",)

    def __init__(self, message: M.Message) -> None:
        self.message = message


def _check(hint: object) -> Callable[[Any], bool] | None:
    """Whether a field of type ``hint`` holds what viser's walk would leave as it is; None
    for a type the walk may convert (ints, typed arrays, nested messages)."""
    if hint in _SCALARS:
        return lambda v: type(v) is hint
    args = get_args(hint)
    if get_origin(hint) is tuple and args and all(a is float or a is ... for a in args):
        return lambda v: type(v) is tuple and {float}.issuperset(map(type, v))
    if get_origin(hint) is dict and args == (str, Any):
        # The values one level down (nested ones are msgspec's and the hook's: a dataclass
        # nested in a container would go by its fields, not viser's vars(); none is sent).
        return lambda v: type(v) is dict and _SHALLOW.issuperset(map(type, v.values()))
    return None


_fields: dict[type, tuple[tuple[str, Callable[[Any], bool]], ...] | None] = {}


def _wire_form(message: M.Message) -> dict[str, Any] | _Walked:
    """What msgspec encodes for ``message``: its wire fields and type, or a ``_Walked``."""
    cls = type(message)
    if cls not in _fields:
        hints = get_type_hints_cached(cls)
        checks = tuple((n, _check(hints[n])) for n in wire_field_names(cls))
        _fields[cls] = None if any(c is None for _, c in checks) else checks  # type: ignore[assignment]
    fields = _fields[cls]
    if fields is None:
        return _Walked(message)
    out = {}
    for n, ok in fields:
        v = getattr(message, n)
        if not ok(v):
            return _Walked(message)
        out[n] = v
    out["type"] = cls.__name__
    return out


# zstd's level -1, not viser's 1: below 1 zstd leaves the literals as they are instead of
# Huffman-coding them, and building the Huffman tables was most of the compression's work
# for a frame's few hundred bytes (a plot round's text compresses a little less; README,
# "Lab capacity"). viser's client decompresses any level.
ZSTD_LEVEL = -1


class _Window:
    """One thread's msgspec encoder, the binary buffers of the window it encodes, and its zstd
    compressor (``_compressor``)."""

    def __init__(self) -> None:
        self.buffers: list[memoryview] = []
        self.encoder = msgspec.msgpack.Encoder(enc_hook=self.hook)
        self.zstd = zstandard.ZstdCompressor(level=ZSTD_LEVEL)

    def hook(self, v: Any) -> Any:
        # As viser's walk: an array (a subclass such as np.matrix too) copied only when not
        # contiguous; numpy scalars float() before .item(), since a longdouble's .item() is
        # a longdouble again (msgspec would call this hook forever).
        if isinstance(v, np.ndarray):
            self.buffers.append(v.data if v.flags.c_contiguous else v.copy().data)
            return {"__binary_index": len(self.buffers) - 1, "dtype": v.dtype.str}
        if type(v) is _Walked:
            return v.message.as_serializable_dict(self.buffers)
        if isinstance(v, np.floating):
            return float(v)
        if isinstance(v, np.integer):
            return int(v)
        if isinstance(v, np.bool_):
            return bool(v)
        if isinstance(v, np.generic):
            return v.item()
        raise TypeError(f"cannot serialise a {type(v).__name__}")

    def messages(self, outgoing: Sequence[InfraMessage]) -> tuple[msgspec.Raw, list[memoryview]]:
        """The messages of ``outgoing`` as msgpack, and their binary buffers."""
        self.buffers = buffers = []
        try:
            return msgspec.Raw(self.encoder.encode([_wire_form(m) for m in _unbatched(outgoing)])), buffers
        finally:
            self.buffers = []


_windows = threading.local()


def _window() -> _Window:
    w = getattr(_windows, "window", None)
    if w is None:
        w = _windows.window = _Window()
    return w


def _encode(outgoing: Sequence[InfraMessage], zstd: zstandard.ZstdCompressor) -> bytes:
    """A window on the wire, as viser's producer lays it out (see its docstring)."""
    messages, binary_buffers = _window().messages(outgoing)
    inner = msgspec.msgpack.encode(
        {
            "messages": messages,
            "timestampSec": time.perf_counter(),
            "binaryBufferLengths": tuple(b.nbytes for b in binary_buffers),
        }
    )
    compressed = zstd.compress(inner)
    parts: list[bytes | memoryview] = [
        len(inner).to_bytes(8, "little"),
        len(compressed).to_bytes(8, "little"),
        compressed,
    ]
    _infra._append_aligned_buffers(parts, binary_buffers, 16 + len(compressed))
    return b"".join(parts)


def window_messages(frame: bytes) -> list[dict]:
    """The messages of one window as a client reads them (``_encode``'s layout: two lengths,
    the zstd-compressed msgpack, the raw buffers): what the tests' and benchmarks' headless
    tabs decode."""
    size, packed = (int.from_bytes(frame[i : i + 8], "little") for i in (0, 8))
    inner = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + packed], max_output_size=size)
    return msgspec.msgpack.decode(inner)["messages"]  # type: ignore[no-any-return]


# One encoding per window, whatever the number of viewers. viser's ``_message_producer``
# serialises, msgpacks and zstd-compresses each window for each connection, though every
# viewer of a watch that keeps up gets the same window of the same broadcast messages: at
# 100 viewers that was most of a watch's cost. This producer is viser's, but the bytes of a
# broadcast window are kept (for the last few windows, by the messages' identity) and sent
# again to the next connection whose window holds the same messages. Its timestamp is then
# that of its first encoding: viser's client paces playback by the differences between
# windows' timestamps (still a frame's apart), and one sent late reads as late, as it is.
SHARED_WINDOWS = 8
_viser_producer = _infra._message_producer


def window_bytes(
    buffer: AsyncMessageBuffer, outgoing: Sequence[M.Message], zstd: zstandard.ZstdCompressor
) -> bytes:
    """``outgoing`` encoded, or the bytes already made for another connection's same window."""
    if not buffer.persistent_messages:  # a client's own buffer has one reader
        return _encode(outgoing, zstd)
    kept: dict[tuple[int, ...], tuple[tuple[M.Message, ...], bytes]] = buffer.__dict__.setdefault(
        "_footlab_windows", {}
    )
    key = tuple(map(id, outgoing))
    hit = kept.get(key)
    if hit is not None and all(a is b for a, b in zip(hit[0], outgoing)):  # not an id reused
        return hit[1]
    data = _encode(outgoing, zstd)
    kept[key] = (tuple(outgoing), data)
    if len(kept) > SHARED_WINDOWS:
        del kept[next(iter(kept))]
    return data


def windows(
    buffer: AsyncMessageBuffer, client_id: int, backlog_done_message: M.Message | None = None
) -> AsyncGenerator[list[M.Message], None]:
    """viser's ``buffer.window_generator`` without its pauses: the same windows (a
    connection's backlog, then its end-of-replay marker, then what is pushed; never inside
    an ``atomic()`` block; at most ``max_window_size`` messages; the consumption cursor kept
    for the garbage collector of a broadcast buffer), each yielded as soon as its messages
    are in. viser's waits 1/60 s after a window and again after each wake-up, to gather the
    messages pushed one by one; the lab's frames arrive whole in one ``atomic()`` block, so
    that pause only delayed each frame, by up to a frame, and its timers and waits were a
    good part of the event loop's work per window. Messages pushed one by one, outside an
    ``atomic()`` block (a GUI callback's), may now go a window each; viser's ``flush()``
    has nothing left to cut short. The backlog's end is taken now, as viser's."""
    return _window_loop(buffer, client_id, buffer.message_counter - 1, backlog_done_message)


async def _window_loop(
    buffer: AsyncMessageBuffer, client_id: int, backlog_last_id: int, marker: M.Message | None
) -> AsyncGenerator[list[M.Message], None]:
    last = -1
    buffer.generator_cursors[client_id] = last
    try:
        while not buffer.done:
            window: list[M.Message] = []
            newest = buffer.message_counter - 1
            if marker is not None:  # the marker goes right after the backlog
                newest = min(newest, backlog_last_id)
            while last < newest and len(window) < buffer.max_window_size and buffer.atomic_counter == 0:
                last += 1
                if buffer.persistent_messages:
                    message = buffer.message_from_id.get(last)
                else:
                    with buffer.buffer_lock:
                        message = buffer.pop_message_locked(last)
                        if type(message) is FrameBatch:
                            message.taken = True  # no later frame is merged into it now
                if message is not None and message.excluded_self_client != client_id:
                    window.append(message)
            buffer.generator_cursors[client_id] = last
            if marker is not None and last >= backlog_last_id and buffer.atomic_counter == 0:
                window.append(marker)
                marker = None
            if window:
                yield window
            elif buffer.atomic_counter or last >= buffer.message_counter - 1:
                # Nothing to send yet: a push or the end of an atomic() block sets the event,
                # always on this loop (LoopSideEvent), so none is missed between wait and clear.
                await buffer.message_event.wait()
                buffer.message_event.clear()
    finally:
        buffer.generator_cursors.pop(client_id, None)  # a departed client holds no GC floor


def _compressor() -> zstandard.ZstdCompressor:
    """The zstd compressor, one per thread, not one per connection: every producer of an
    event loop runs on its thread, one at a time, and one compressor's state stays in the
    core's caches where a hundred connections' states would evict each other."""
    return _window().zstd


async def _shared_producer(
    websocket: Any, buffer: AsyncMessageBuffer, client_id: int, backlog_done_message: M.Message | None = None
) -> None:
    window_generator = windows(buffer, client_id, backlog_done_message)
    zstd = _compressor()
    try:
        while not buffer.done:
            try:
                outgoing = await window_generator.__anext__()
            except StopAsyncIteration:
                break
            data = window_bytes(buffer, outgoing, zstd)
            if not write_frame(websocket, data):
                await websocket.send(data)
    finally:
        await window_generator.aclose()  # as viser's: its cursor goes now


def write_frame(websocket: object, data: bytes) -> bool:
    """Write ``data`` as one binary frame straight to a websockets server connection's socket,
    when that is all ``websocket.send`` would do: the connection open, no extension, no
    fragmented message under way, nothing queued (so no flow control to wait for). False:
    not done, send it the usual way. websockets' ``send`` checks and builds the frame through
    its sans-I/O protocol and an async context: several times the cost of the write."""
    if not isinstance(websocket, ServerConnection):
        return False
    protocol, transport = websocket.protocol, websocket.transport
    if (
        protocol.state is not State.OPEN
        or protocol.side is not Side.SERVER
        or protocol.extensions
        or websocket.send_in_progress is not None
        or transport.is_closing()
        or transport.get_write_buffer_size()
    ):
        return False
    transport.write(frame_head(0x2, len(data)) + data)  # one write: one send() on the socket
    return True


_infra._message_producer = _shared_producer

_DTYPES = (np.float16, np.float32, np.float64)
_POSE = {"position": M.SetPositionMessage, "wxyz": M.SetOrientationMessage}


_casts: dict[tuple[type, str], Callable[[Any], Any] | None] = {}


# A plot's data go as float32, not viser's float64. The plots' arrays are most of a
# session's bytes (every plot update sends each series whole), and a class shares one
# network. float32 holds 7 significant digits: a CoP to a µm, and the sim time to a
# millisecond for days. viser's client reads "<f4" into a Float32Array, which uPlot takes
# as it takes a Float64Array.
PLOT_DTYPE = np.float32


def _caster(h, prop: str) -> Callable[[Any], Any] | None:
    """The cast viser's setter applies to ``prop`` of ``h``'s kind, worked out once per kind
    (viser compares the type hint with numpy's array aliases on every assignment, which
    costs more than the assignment), or None when ``prop`` is not a plain props field.
    The one exception is a plot's data, sent as ``PLOT_DTYPE``."""
    key = (type(h), prop)
    if key not in _casts:
        hint = getattr(h, "_prop_hints", {}).get(prop)
        dtype = next((d for d in _DTYPES if hint == npt.NDArray[d]), None)
        inner = getattr(hint, "__args__", ())
        if hint is None or (hint == npt.NDArray[np.uint8] and "color" in prop):
            _casts[key] = None  # colours are converted by viser's own rule
        elif dtype is not None:
            _casts[key] = lambda v, d=dtype: np.array(v, dtype=d)  # a copy: the caller may reuse v
        elif getattr(hint, "__origin__", None) is tuple and len(inner) == 2 and inner[1] is ...:
            d = next((d for d in _DTYPES if inner[0] == npt.NDArray[d]), None)
            if key == (GuiUplotHandle, "data"):
                d = PLOT_DTYPE
            _casts[key] = None if d is None else (lambda v, d=d: tuple(np.array(x, dtype=d) for x in v))
        else:
            _casts[key] = lambda v: np.array(v) if isinstance(v, np.ndarray) else v
    return _casts[key]


def apply(ops: Iterable[tuple[object, str, object]]) -> None:
    """Assign every ``(handle, property, value)`` in ``ops``, in order."""
    for handle, prop, value in ops:
        _apply(handle, prop, value)


def _apply(h, prop: str, value) -> None:
    impl = getattr(h, "_impl", None)
    if impl is None or getattr(impl, "removed", False):
        setattr(h, prop, value)  # viser's own message for a handle that is gone
        return
    if isinstance(h, SceneNodeHandle):
        message = _POSE.get(prop)
        if message is not None:
            v = tuple(float(x) for x in value)
            getattr(impl, prop)[:] = v
            impl.api._queue_scene_message(message(impl.name, v))
            return
        if prop == "visible":
            if bool(value) != impl.visible:
                impl.visible = bool(value)
                impl.api._queue_scene_message(M.SetSceneNodeVisibilityMessage(impl.name, bool(value)))
            return
    elif isinstance(h, GuiMarkdownHandle) and prop == "content" and "![" not in value:
        h._content = value  # no image to inline: the text is its own markdown
        prop = "_markdown"
    cast = _caster(h, prop)
    if cast is None:
        setattr(h, prop, value)
        return
    v = cast(value)
    setattr(impl.props, prop, v)
    h._queue_update(prop, v)
    h._on_prop_assigned(prop)
