"""The /lab/ proxy in front of the real viser lab (a lab worker inside the app's process,
through uvicorn on real sockets): the client page and the WebSocket relayed, the cap held
atomically with a message, and every way a visitor or an attacker can get it wrong
answered with a clear code instead of a traceback, a hang or a leak."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from pathlib import Path

import httpx
import pytest
import viser
import websockets
from lab_client import hello, wait_for
from live_server import free_port, live_server

import footlab.server.proxy as proxy
from footlab.server import relay
from footlab.server.app import create_app
from footlab.server.labcluster import LabConfig
from footlab.server.labworker import TOKEN_HEADER, Endpoint
from footlab.server.wire import window_messages

PROTO = f"viser-v{viser.__version__}"
CLIENT_PAGE = Path(viser.__file__).parent / "client" / "build" / "index.html"


def ws_url(base: str, path: str = "/lab") -> str:
    return base.replace("http://", "ws://") + path


async def viser_client(base: str, proto: str = PROTO, **kw):
    """A minimal viser browser: connect through the proxy, say hello, read the first update."""
    ws = await websockets.connect(ws_url(base), subprotocols=[proto], max_size=None, max_queue=None, **kw)
    await ws.send(hello())
    await asyncio.wait_for(ws.recv(), 10)
    return ws


def says(frames: list, text: str) -> bool:
    """Whether any message in ``frames`` carries ``text`` (a markdown, a notification)."""
    return any(
        text in json.dumps(m, default=str) for f in frames if isinstance(f, bytes) for m in window_messages(f)
    )


async def closed(ws, timeout: float = 10.0):
    """The close frame ``ws`` receives (reading and dropping whatever comes before it)."""
    with pytest.raises(websockets.ConnectionClosed) as e:
        async with asyncio.timeout(timeout):
            while True:
                await ws.recv()
    return e.value.rcvd


@pytest.fixture(scope="module", params=["raw", "asgi"])
def lab2(request):
    """(base URL, app): the app with an in-process lab of 2 places, under uvicorn: with
    footlab serve's WebSocket protocol (the worker's frames relayed as they are), and with
    uvicorn's own (relayed through ASGI). Every test here runs on both."""
    app = create_app(lab=LabConfig(max_sessions=2), allowed_origins=["http://teacher.example"])
    opts = {} if request.param == "raw" else {"ws": "websockets-sansio"}
    with live_server(app, **opts) as base:
        app.state.relay = request.param
        yield base, app


def sessions(base: str) -> dict:
    return httpx.get(base + "/api/lab/sessions").json()


def worker_status(app, i: int = 0) -> dict:
    """Worker ``i``'s own status, from its control API (as the proxy reads it)."""
    ep = app.state.lab.endpoints[i]
    return httpx.get(ep.url + "/status", headers={TOKEN_HEADER: ep.token}).json()


def test_the_client_page_is_streamed_with_its_gzip(lab2):
    base, _ = lab2
    r = httpx.get(base + "/lab/", headers={"accept-encoding": "gzip"})
    assert r.status_code == 200
    assert r.headers["content-encoding"] == "gzip", "the proxy must pass viser's gzip through, not re-encode"
    assert r.content == CLIENT_PAGE.read_bytes(), "the page must arrive whole, decompressed by the client"
    assert httpx.get(base + "/lab/missing.js").status_code == 404
    assert httpx.head(base + "/lab/").status_code == 200
    r = httpx.get(base + "/lab", follow_redirects=False)
    assert r.status_code == 307 and r.headers["location"] == "/lab/"


def test_the_client_page_is_relayed_once_then_kept(lab2, monkeypatch):
    base, app = lab2
    proxy._files.clear()
    upstream = []
    send = app.state.http.send

    async def counted(req, **kw):
        if req.url.path != "/status":  # the workers' control API goes through this client too
            upstream.append(str(req.url))
        return await send(req, **kw)

    monkeypatch.setattr(app.state.http, "send", counted)
    pages = [httpx.get(base + "/lab/", headers={"accept-encoding": "gzip"}) for _ in range(3)]
    assert [p.status_code for p in pages] == [200] * 3
    assert all(p.content == CLIENT_PAGE.read_bytes() for p in pages)
    assert all(p.headers["content-encoding"] == "gzip" for p in pages)
    assert len(upstream) == 1, upstream  # the second and third from the proxy's copy
    httpx.get(base + "/lab/", headers={"accept-encoding": "identity"})  # another encoding: its own copy
    httpx.get(base + "/lab/?v=2")  # a query: always relayed
    assert httpx.get(base + "/lab/missing.js").status_code == 404
    assert httpx.get(base + "/lab/missing.js").status_code == 404  # a 404 is never kept
    assert len(upstream) == 5, upstream


@pytest.mark.parametrize("path", ["/lab/a%00b", "/lab/a%0db", "/lab/a%1fb", "/lab/a%7fb"])
def test_a_control_character_in_a_lab_path_is_a_400(lab2, path):
    r = httpx.get(lab2[0] + path)
    assert r.status_code == 400 and "control characters" in r.json()["detail"], (r.status_code, r.text)
    # a newline does not even match the route (Starlette's path parameters stop at it)
    assert httpx.get(lab2[0] + "/lab/a%0aSet-Cookie:x").status_code == 404


def test_a_session_opens_runs_and_is_freed_when_its_tab_closes(lab2):
    base, _ = lab2

    async def go():
        ws = await viser_client(base)
        assert ws.subprotocol == PROTO, "viser refuses clients whose subprotocol is lost"
        assert await asyncio.to_thread(wait_for, lambda: sessions(base)["count"] == 1)
        row = sessions(base)["sessions"][0]
        assert row["case"] == "coupled" and row["worker"] == 0
        await ws.close()
        t = time.monotonic()
        assert await asyncio.to_thread(wait_for, lambda: sessions(base)["count"] == 0, 5.0)
        assert time.monotonic() - t < 5, "a closed tab must free its session within 5 s"
        ws = await viser_client(base)  # a tab that vanishes without a close frame
        assert await asyncio.to_thread(wait_for, lambda: sessions(base)["count"] == 1)
        ws.transport.abort()
        assert await asyncio.to_thread(wait_for, lambda: sessions(base)["count"] == 0, 5.0)

    asyncio.run(go())


def test_the_relay_in_use_carries_the_whole_scene(lab2, monkeypatch):
    """Under footlab serve's protocol the frames go through ``relay.Upstream`` (and only
    then); either way the tab gets its GUI and a moving scene."""
    base, app = lab2
    forwards = []
    real = relay.Upstream.forward

    async def counted(self, sink):
        forwards.append(sink)
        await real(self, sink)

    monkeypatch.setattr(relay.Upstream, "forward", counted)

    async def go():
        ws = await viser_client(base)
        got: list = []
        async with asyncio.timeout(10):
            while not (says(got, "Controller case") and says(got, "SetPositionMessage")):
                got.append(await ws.recv())
        await ws.close()

    asyncio.run(go())
    assert len(forwards) == (1 if app.state.relay == "raw" else 0)


def test_a_version_mismatch_close_reaches_the_browser(lab2):
    async def go():
        ws = await websockets.connect(ws_url(lab2[0], "/lab/"), subprotocols=["viser-v0.0.0"])
        try:  # viser may close before this hello goes out
            await ws.send(hello())
        except websockets.ConnectionClosed as e:
            return e.rcvd
        return await closed(ws)

    rcvd = asyncio.run(go())
    assert rcvd.code == 1002 and rcvd.reason.startswith("Version mismatch"), rcvd


def test_the_cap_holds_atomically_with_1013_and_a_message(lab2):
    """Eight tabs at once on a lab of two places: exactly two sessions; the others are told
    on the page and closed with 1013 (before: 4 of 8 stayed open with an in-page message)."""
    base, _ = lab2

    async def one():
        ws = await websockets.connect(ws_url(base), subprotocols=[PROTO], max_size=None, max_queue=None)
        await ws.send(hello())
        got = []
        try:
            async with asyncio.timeout(4.0):
                while True:
                    got.append(await ws.recv())
        except TimeoutError:
            return ws, None, got
        except websockets.ConnectionClosed as e:
            return ws, e.rcvd, got

    async def go():
        results = await asyncio.gather(*(one() for _ in range(8)))
        count = sessions(base)["count"]
        page = httpx.get(base + "/lab/")
        for ws, _, _ in results:
            await ws.close()
        return results, count, page

    results, count, page = asyncio.run(go())
    refused = [r for _, r, _ in results if r is not None]
    assert count == 2 and len(refused) == 6, (count, [r and r.code for _, r, _ in results])
    assert all(r.code == 1013 and "full" in r.reason for r in refused), refused
    assert all(says(got, "The lab is full") for _, r, got in results if r), "the page must say why"
    assert not any(says(got, "The lab is full") for _, r, got in results if r is None)
    assert page.status_code == 503 and "The lab is full" in page.text and "all 2 sessions" in page.text
    assert wait_for(lambda: sessions(base)["count"] == 0, 5.0)


def test_other_sites_cannot_open_the_lab_websocket(lab2):
    base, _ = lab2
    host = base.removeprefix("http://")

    async def handshake(origin: str):
        try:
            ws = await websockets.connect(ws_url(base), subprotocols=[PROTO], origin=origin)
        except websockets.InvalidStatus as e:
            return e.response.status_code
        await ws.close()
        return 101

    assert asyncio.run(handshake("http://evil.example")) == 403, "cross-site WebSocket hijacking"
    assert asyncio.run(handshake(f"http://{host}")) == 101, "the page's own origin"
    assert asyncio.run(handshake("http://teacher.example")) == 101, "an origin the operator allowed"


def test_a_huge_browser_message_closes_that_connection_with_1009(lab2):
    base, _ = lab2

    async def go():
        ws = await viser_client(base)
        await ws.send(b"\x00" * (proxy.MAX_MESSAGE + 1))
        return await closed(ws)

    rcvd = asyncio.run(go())
    assert rcvd.code == 1009 and "limit" in rcvd.reason, rcvd
    assert wait_for(lambda: sessions(base)["count"] == 0, 5.0)
    assert httpx.get(base + "/healthz").status_code == 200


def test_a_silent_websocket_is_closed(lab2, monkeypatch):
    monkeypatch.setattr(proxy, "HELLO_TIMEOUT", 0.5)

    async def go():
        ws = await websockets.connect(ws_url(lab2[0]), subprotocols=[PROTO])
        t = time.monotonic()
        rcvd = await closed(ws, 5.0)
        return rcvd, time.monotonic() - t

    rcvd, waited = asyncio.run(go())
    assert rcvd.code == 1001 and waited < 3.0, (rcvd, waited)


def test_a_direct_connection_to_the_worker_is_refused(lab2):
    """The worker's viser port is on loopback; what bypasses the proxy (its cap, its origin
    check) gets a session neither: close 1008."""
    base, app = lab2
    st = worker_status(app)

    async def go():
        ws = await websockets.connect(f"ws://127.0.0.1:{st['viser_port']}/", subprotocols=[PROTO])
        await ws.send(hello())
        return await closed(ws)

    rcvd = asyncio.run(go())
    assert rcvd.code == 1008 and "/lab/" in rcvd.reason, rcvd
    assert sessions(base)["count"] == 0


def test_no_lab_and_a_dead_worker_fail_fast_with_a_message():
    app = create_app(lab=LabConfig(enabled=False))
    with live_server(app) as base:
        r = httpx.get(base + "/lab/")
        assert r.status_code == 503 and r.json() == {"detail": "the lab is not running on this server"}
        assert sessions(base) == {"count": 0, "cap": 0, "sessions": [], "workers": [], "running": False}
    dead = LabConfig(endpoints=(Endpoint(0, f"http://127.0.0.1:{free_port()}", "x"),))  # nobody listens
    app = create_app(lab=dead)
    with live_server(app) as base:
        t = time.monotonic()
        r = httpx.get(base + "/lab/")
        assert r.status_code == 503 and "not running" in r.json()["detail"]
        assert sessions(base)["workers"] == [{"worker": 0, "running": False}]

        async def go():
            ws = await websockets.connect(ws_url(base), subprotocols=[PROTO])
            return await closed(ws, 5.0)

        rcvd = asyncio.run(go())
        assert rcvd.code == 1013 and "not running" in rcvd.reason
        assert time.monotonic() - t < 10


def test_open_close_cycles_leave_no_sessions_views_or_threads(lab2):
    """Tabs that open and close (some abruptly, mid-build) leave nothing behind. (Memory per
    cycle is measured by benchmarks/soak.py, not here.)"""
    base, app = lab2
    url = ws_url(base)

    async def cycles(n: int) -> None:
        for i in range(n):
            ws = await websockets.connect(url, subprotocols=[PROTO], max_size=None, max_queue=None)
            await ws.send(hello())
            if i % 2:
                await asyncio.wait_for(ws.recv(), 10)  # fully built ...
                await ws.close()
            else:
                ws.transport.abort()  # ... or gone while its session is being built
                await asyncio.sleep(0.3)  # let its connect callback start (it runs on a pool)
            assert await asyncio.to_thread(wait_for, lambda: sessions(base)["count"] == 0, 5.0), (
                f"cycle {i}: the session outlived its tab by 5 s"
            )

    asyncio.run(cycles(4))  # warm up: viser's thread pool, uvicorn's workers
    threads = threading.active_count()
    asyncio.run(cycles(30))
    info = sessions(base)
    assert info["count"] == 0 and info["workers"][0]["count"] == 0
    st = worker_status(app)
    assert st["reserved"] == 0, "a place reserved for a tab that went away must not stay taken"
    # Thread pools (viser's, uvicorn's) may grow to their size; a leak adds one per session.
    assert wait_for(lambda: threading.active_count() <= threads + 4, 5), (threads, threading.active_count())
