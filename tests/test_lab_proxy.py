"""The /lab/ reverse proxy: HTTP and WebSocket to a loopback server, subprotocol and close
codes passed through; and the real viser lab behind it (sessions, cap, cleanup)."""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import gc
import gzip
import http
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import httpx
import msgspec
import pytest
import websockets
from live_server import free_port, live_server
from websockets.asyncio.server import serve
from websockets.datastructures import Headers
from websockets.http11 import Response

from footlab.server.app import create_app
from footlab.server.lab import LabConfig

PAGE = b"<!doctype html><title>fake viser</title>" + b"x" * 5000


class Upstream:
    """A stand-in for viser on a free loopback port: a gzipped page over HTTP, and a
    WebSocket that selects a viser-v* subprotocol, echoes frames, and closes with 1002 on
    the text 'close'."""

    def __init__(self):
        self.loop = asyncio.new_event_loop()
        self.ready = threading.Event()
        self.requests: list[str] = []
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        assert self.ready.wait(5)

    def _run(self):
        asyncio.set_event_loop(self.loop)
        try:
            self.loop.run_until_complete(self._main())
        finally:
            self.loop.close()

    async def _main(self):
        def http_(conn, request):
            if request.headers.get("Upgrade") == "websocket":
                return None
            self.requests.append(request.path)
            if request.path.startswith("/missing"):
                return Response(http.HTTPStatus.NOT_FOUND, "NOT FOUND", Headers(), b"nope")
            body = gzip.compress(PAGE)
            h = Headers(
                {"Content-Type": "text/html", "Content-Encoding": "gzip", "Content-Length": str(len(body))}
            )
            return Response(http.HTTPStatus.OK, "OK", h, body)

        async def ws(conn):
            try:
                async for msg in conn:
                    if msg == "close":
                        await conn.close(1002, "Version mismatch. Client: x, Server: y")
                        return
                    await conn.send(msg)
            except websockets.ConnectionClosed:
                pass

        self.stop = asyncio.Event()
        async with serve(
            ws,
            "127.0.0.1",
            0,
            process_request=http_,
            select_subprotocol=lambda _c, offered: next(
                (p for p in offered if p.startswith("viser-v")), None
            ),
        ) as srv:
            self.port = srv.sockets[0].getsockname()[1]
            self.ready.set()
            await self.stop.wait()

    def close(self):
        self.loop.call_soon_threadsafe(self.stop.set)
        self.thread.join(5)


@pytest.fixture(scope="module")
def upstream():
    u = Upstream()
    yield u
    u.close()


class FakeRegistry:
    def __init__(self):
        self.full = False

    def full_message(self):
        return "The lab is full: all 1 sessions are in use."


@pytest.fixture(scope="module")
def proxied(upstream):
    """(base URL, app) of the app under uvicorn with the fake upstream as its lab."""
    app = create_app(lab=LabConfig(enabled=False))  # no viser: the fake upstream stands in
    with live_server(app) as base:
        app.state.lab = SimpleNamespace(port=upstream.port, registry=FakeRegistry())
        yield base, app
        app.state.lab = None


def ws_url(base: str, path: str = "/lab") -> str:
    return base.replace("http://", "ws://") + path


def test_http_is_forwarded_with_its_encoding(proxied, upstream):
    base, _ = proxied
    r = httpx.get(base + "/lab/", headers={"accept-encoding": "gzip"})
    assert r.status_code == 200
    assert r.headers["content-encoding"] == "gzip", "the proxy must pass viser's gzip through, not re-encode"
    assert r.content == PAGE
    assert upstream.requests[-1] == "/"
    r = httpx.get(base + "/lab/missing?x=1")
    assert r.status_code == 404 and upstream.requests[-1] == "/missing?x=1"
    assert httpx.head(base + "/lab/").status_code == 200


def test_lab_without_slash_redirects(proxied):
    r = httpx.get(proxied[0] + "/lab", follow_redirects=False)
    assert r.status_code == 307 and r.headers["location"] == "/lab/"


def test_websocket_passes_subprotocol_and_frames(proxied):
    async def go():
        async with websockets.connect(ws_url(proxied[0]), subprotocols=["viser-v1.1.1"]) as ws:
            assert ws.subprotocol == "viser-v1.1.1", "viser refuses clients whose subprotocol is lost"
            await ws.send(b"\x00\x01binary")
            assert await ws.recv() == b"\x00\x01binary"
            await ws.send("hello")
            assert await ws.recv() == "hello"

    asyncio.run(go())


def test_websocket_close_code_and_reason_reach_the_browser(proxied):
    async def go():
        async with websockets.connect(ws_url(proxied[0], "/lab/"), subprotocols=["viser-v0.0.0"]) as ws:
            await ws.send("close")
            with pytest.raises(websockets.ConnectionClosed) as e:
                await asyncio.wait_for(ws.recv(), 5)
        return e.value.rcvd

    rcvd = asyncio.run(go())
    assert rcvd.code == 1002 and rcvd.reason.startswith("Version mismatch")


def test_full_lab_says_so_over_http_and_websocket(proxied):
    base, app = proxied
    app.state.lab.registry.full = True
    try:
        r = httpx.get(base + "/lab/")
        assert r.status_code == 503 and "The lab is full" in r.text and "all 1 sessions are in use" in r.text

        async def go():
            async with websockets.connect(ws_url(base), subprotocols=["viser-v1.1.1"]) as ws:
                with pytest.raises(websockets.ConnectionClosed) as e:
                    await asyncio.wait_for(ws.recv(), 5)
            return e.value.rcvd

        rcvd = asyncio.run(go())
        assert rcvd.code == 1013 and "full" in rcvd.reason
    finally:
        app.state.lab.registry.full = False


def test_no_lab_and_dead_upstream_fail_fast_with_a_message():
    app = create_app(lab=LabConfig(enabled=False))
    with live_server(app) as base:
        r = httpx.get(base + "/lab/")
        assert r.status_code == 503 and r.json() == {"detail": "the lab is not running on this server"}
        assert httpx.get(base + "/api/lab/sessions").json() == {
            "count": 0,
            "cap": 0,
            "sessions": [],
            "running": False,
        }
        app.state.lab = SimpleNamespace(port=free_port(), registry=FakeRegistry())  # nobody listens there
        t = time.monotonic()
        r = httpx.get(base + "/lab/")
        assert r.status_code == 502 and "did not answer" in r.json()["detail"]

        async def go():
            async with websockets.connect(ws_url(base), subprotocols=["viser-v1.1.1"]) as ws:
                with pytest.raises(websockets.ConnectionClosed) as e:
                    await asyncio.wait_for(ws.recv(), 5)
            return e.value.rcvd

        assert asyncio.run(go()).code == 1011
        assert time.monotonic() - t < 5
        app.state.lab = None


# -- the real viser lab behind the proxy -------------------------------------------------------


def camera_hello() -> bytes:
    """The first message a viser client sends; viser registers a client (and we open its
    session) when it arrives."""
    return msgspec.msgpack.encode(
        {
            "type": "ViewerCameraMessage",
            "wxyz": [1.0, 0.0, 0.0, 0.0],
            "position": [3.0, 0.0, 1.0],
            "fov": 1.0,
            "near": 0.01,
            "far": 100.0,
            "image_height": 480,
            "image_width": 640,
            "look_at": [0.0, 0.0, 0.0],
            "up_direction": [0.0, 0.0, 1.0],
        }
    )


def wait_for(pred, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return pred()


async def viser_client(base: str, proto: str):
    """A minimal viser browser: connect through the proxy, say hello, read the scene."""
    ws = await websockets.connect(
        base.replace("http://", "ws://") + "/lab", subprotocols=[proto], max_size=None, max_queue=None
    )
    await ws.send(camera_hello())
    await asyncio.wait_for(ws.recv(), 10)
    return ws


def test_real_lab_sessions_open_are_capped_and_freed():
    """Through uvicorn (real sockets): a viser client gets a session, the cap holds with a
    message, closing frees the session within 5 s, and the slot serves the next visitor."""
    import viser

    app = create_app(lab=LabConfig(max_sessions=1))
    proto = f"viser-v{viser.__version__}"
    with live_server(app) as base:
        page = httpx.get(base + "/lab/")
        assert page.status_code == 200 and "Viser" in page.text, "the viser client page, through the proxy"
        info = lambda: httpx.get(base + "/api/lab/sessions").json()  # noqa: E731

        async def scenario():
            ws = await viser_client(base, proto)
            assert ws.subprotocol == proto
            assert await asyncio.to_thread(wait_for, lambda: info()["count"] == 1)
            row = info()["sessions"][0]
            assert row["case"] == "coupled" and row["sim_time"] >= 0
            r = httpx.get(base + "/lab/")  # a second visitor: a message, not a hang
            assert r.status_code == 503 and "The lab is full" in r.text
            extra = await websockets.connect(base.replace("http", "ws") + "/lab", subprotocols=[proto])
            with pytest.raises(websockets.ConnectionClosed) as e:
                await asyncio.wait_for(extra.recv(), 5)
            assert e.value.rcvd.code == 1013 and "full" in e.value.rcvd.reason
            await ws.close()
            t = time.monotonic()
            assert await asyncio.to_thread(wait_for, lambda: info()["count"] == 0, 5.0), (
                "a closed tab must free its session within 5 s"
            )
            assert time.monotonic() - t < 5
            ws = await viser_client(base, proto)  # the freed slot serves the next visitor
            assert await asyncio.to_thread(wait_for, lambda: info()["count"] == 1)
            ws.transport.abort()  # a tab that vanishes without a close frame
            assert await asyncio.to_thread(wait_for, lambda: info()["count"] == 0, 5.0)

        asyncio.run(scenario())


def test_connect_disconnect_cycles_leak_no_sessions_views_or_threads():
    """Tabs that open and close (some abruptly, mid-build) leave nothing behind."""
    import viser

    app = create_app(lab=LabConfig(max_sessions=4))
    proto = f"viser-v{viser.__version__}"
    with live_server(app) as base:
        lab = app.state.lab
        url = ws_url(base)

        def idle() -> bool:
            return not lab.registry.full and not len(lab.registry) and not lab._building

        async def cycles(n: int) -> None:
            for i in range(n):
                ws = await websockets.connect(url, subprotocols=[proto], max_size=None, max_queue=None)
                await ws.send(camera_hello())
                if i % 2:
                    await asyncio.wait_for(ws.recv(), 10)  # fully built ...
                    await ws.close()
                else:
                    ws.transport.abort()  # ... or gone while its session is being built
                    await asyncio.sleep(0.3)  # let its connect callback start (it runs on a pool)
                assert await asyncio.to_thread(
                    wait_for, lambda: not lab.registry.full and not len(lab.registry), 5.0
                ), f"cycle {i}: the session outlived its tab by 5 s"

        asyncio.run(cycles(4))  # warm up: viser's thread pool, uvicorn's workers
        assert wait_for(idle, 10)
        rss, threads = [rss_mib()], [threading.active_count()]
        for _ in range(3):  # 150 cycles in thirds: pools and memory may settle, not trend
            asyncio.run(cycles(50))
            assert wait_for(lambda: idle() and not lab.views, 10), (
                f"leaked: {lab.registry.sids()} sessions, {len(lab.views)} views, building {lab._building}"
            )
            gc.collect()
            rss.append(rss_mib())
            threads.append(threading.active_count())
        # Thread pools (viser's, uvicorn's) may grow to their size in the first half; a leak
        # would add a thread per session (50 here), not the odd pool worker.
        assert wait_for(lambda: threading.active_count() <= threads[1] + 2, 5), f"threads grow: {threads}"
        # After the first third, 100 sessions may add at most 40 MiB: 0.4 MiB each, a ninth of
        # what a live session holds (3.6 MiB). Without a leak RSS drifts by ~0.08 MiB per
        # session (over 500: the same before and after numba came in, cause not found) and
        # jumps by up to 17 MiB between thirds.
        assert rss[3] - rss[1] < 40, f"memory grows with sessions opened and closed: RSS {rss} MiB"


def rss_mib() -> float:
    """This process's resident memory (the server runs in it), MiB, after glibc has returned
    its freed heap to the system: without that, RSS wandered by 10-30 MiB per 50 sessions
    (freed but kept by malloc, no more Python objects) and the check below was flaky."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS in /proc/self/status")
