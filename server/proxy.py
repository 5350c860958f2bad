"""The app's /lab/: HTTP and WebSocket relayed to the lab workers' viser servers on loopback.

viser is not ASGI: it serves its client page and its WebSocket on a port of its own, and the
lab runs in worker processes (``server.labworker``). So that a deployment has one public
port, the app forwards

- ``GET /lab/<path>`` to any live worker (they all serve the same client page), the body
  passed through undecoded (viser gzips its page) and kept for the next request;
  ``/lab/watch/<id>/<path>`` too;
- the WebSocket at ``/lab`` (viser's client connects to its page's URL without the trailing
  slash): the proxy reserves a place on the least loaded worker (``LabCluster.place``), then
  relays every frame both ways, with the subprotocol the browser offers (``viser-v<version>``:
  viser refuses a connection without it), and the close code and reason (under
  ``footlab serve`` the worker's frames are copied to the browser's socket as they are:
  ``server.relay``);
- the WebSocket at ``/lab/watch/<id>``: a viewer's place on that session's worker, relayed to
  the session's read-only watch server (``server.watch``).

What a visitor sees when something is wrong:
- the lab full: a 503 page for the page itself; a WebSocket that arrives when every place
  is taken is connected to a worker's "full" page (the message stays on screen while viser's
  client retries every second, and a place that frees up is taken by the next retry) and
  closed with 1013 ("try again later");
- a worker that dies or is restarted: its browsers' WebSockets are closed with 1002 and a
  message saying so (the only close code whose reason viser's client shows); the client
  reconnects by itself and is placed on a live worker, with a fresh session;
- a browser message over ``MAX_MESSAGE`` bytes: close 1009 (no GUI message needs more than
  a few KiB); a flood of messages: coalesced per widget and dropped beyond a budget
  (``server.throttle``), so one tab cannot take the worker's time from the others; a WebSocket that sends nothing within ``HELLO_TIMEOUT`` s (viser's client
  sends its camera at once): closed, so idle sockets cannot pile up;
- an ``Origin`` that is not this app's own (or one listed in FOOTLAB_CORS_ORIGINS /
  ``--allowed-origins``): refused (HTTP 403), so another site's page cannot drive a
  visitor's lab (cross-site WebSocket hijacking);
- a control character in a /lab/ path: 400; an upstream that does not answer: 502 naming it.
"""

from __future__ import annotations

import html
import logging
from collections.abc import Awaitable, Callable
from functools import partial
from urllib.parse import urlsplit

import anyio
import httpx
import websockets
from fastapi import APIRouter, Request, WebSocket
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response, StreamingResponse
from starlette.background import BackgroundTask
from starlette.websockets import WebSocketDisconnect

from footlab.server.connections import FULL_PATH, SESSION_PATH, VIEWER_PATH, close_reason, origin_segment
from footlab.server.labcluster import LabCluster, LabFull, NoSuchSession
from footlab.server.relay import RAW, connect
from footlab.server.throttle import Throttle

log = logging.getLogger("footlab.proxy")

PREFIX = "/lab"
WATCH = "watch"  # /lab/watch/<session id>/: a session's read-only view
PASS_REQUEST = (
    "accept",
    "accept-encoding",
    "accept-language",
    "user-agent",
    "if-none-match",
    "if-modified-since",
)
PASS_RESPONSE = (
    "content-type",
    "content-encoding",
    "content-length",
    "cache-control",
    "etag",
    "last-modified",
)
TIMEOUT = 10.0  # s for the upstream to answer
CLOSE_TIMEOUT = 2.0  # s for the upstream's closing handshake; then the connection is dropped
HELLO_TIMEOUT = 10.0  # s a browser's WebSocket may stay silent before its first message
MAX_MESSAGE = 64 * 1024  # bytes a browser message may have
TRY_AGAIN_LATER, TOO_BIG, GOING_AWAY, INTERNAL = 1013, 1009, 1001, 1011
RESTARTED = 1002  # the one close code whose reason viser's client shows (as a notification)
WORKER_GONE = (
    "The lab's worker for this session stopped (it is restarted); reconnecting gives you a fresh session."
)


# The lab's client files (viser's page is large even gzipped) are the same from every worker
# for the life of this process: kept here after the first answer, a page costs one socket
# write instead of a relay through this event loop (benchmarks/attack.py sends 200 at once).
CACHE_FILE, CACHE_TOTAL = 4 << 20, 32 << 20  # bytes per file and in all
_files: dict[tuple[str, str], tuple[dict[str, str], bytes]] = {}  # (path, accept-encoding) -> answer


def _lab(app) -> LabCluster | None:
    return getattr(app.state, "lab", None)


def full_page(message: str) -> str:
    return (
        "<!doctype html><html lang='en'><head><meta charset='utf-8'><title>footlab lab: full</title>"
        "<meta http-equiv='refresh' content='30'></head><body style='font: 16px system-ui; margin: 3rem'>"
        f"<h1>The lab is full</h1><p>{html.escape(message)}</p>"
        "<p>This page retries every 30 s. Meanwhile the <a href='/'>landing page</a> and the "
        "<a href='/docs'>REST API</a> work.</p></body></html>"
    )


def _has_control_characters(text: str) -> bool:
    return any(ord(c) < 0x20 or ord(c) == 0x7F for c in text)


router = APIRouter(include_in_schema=False)


@router.get(PREFIX)
def lab_root() -> RedirectResponse:
    return RedirectResponse(f"{PREFIX}/", status_code=307)


@router.api_route(PREFIX + "/{path:path}", methods=["GET", "HEAD"])
async def lab_http(request: Request, path: str) -> Response:
    if _has_control_characters(path):
        return JSONResponse({"detail": "a /lab/ path may not contain control characters"}, status_code=400)
    lab = _lab(request.app)
    port = None if lab is None else await lab.any_port()
    if lab is None or port is None:
        return JSONResponse({"detail": "the lab is not running on this server"}, status_code=503)
    if path.startswith(WATCH + "/"):  # a watch page: viser's same client page and assets
        path = path[len(WATCH) + 1 :].partition("/")[2]
    elif path in ("", "index.html") and await lab.full():
        return HTMLResponse(full_page(await _full_message(lab)), status_code=503)
    key = (path, request.headers.get("accept-encoding", ""))
    cacheable = request.method == "GET" and not request.query_params
    cacheable = (
        cacheable and "if-none-match" not in request.headers and "if-modified-since" not in request.headers
    )
    if cacheable and key in _files:
        kept, body = _files[key]
        return Response(body, status_code=200, headers=kept)
    headers = {k: v for k, v in request.headers.items() if k.lower() in PASS_REQUEST}
    client: httpx.AsyncClient = request.app.state.http
    try:
        # viser's server speaks GET only (websockets' HTTP parser); HEAD is a GET without the body.
        req = client.build_request(
            "GET",
            f"http://127.0.0.1:{port}/{path}",
            params=request.query_params,
            headers=headers,
            timeout=TIMEOUT,
        )
        r = await client.send(req, stream=True)
    except httpx.InvalidURL as e:
        return JSONResponse({"detail": f"not a valid /lab/ path: {e}"}, status_code=400)
    except httpx.HTTPError as e:
        log.warning("lab proxy: upstream %s failed: %s", req.url, e)
        return JSONResponse(
            {"detail": f"the lab server did not answer ({type(e).__name__}); try again"}, status_code=502
        )
    out = {k: v for k, v in r.headers.items() if k.lower() in PASS_RESPONSE}
    if request.method == "HEAD":
        await r.aclose()
        return Response(b"", status_code=r.status_code, headers=out)
    size = int(r.headers.get("content-length", CACHE_FILE + 1))
    if cacheable and r.status_code == 200 and size <= CACHE_FILE:
        try:
            body = b"".join([chunk async for chunk in r.aiter_raw()])
        except httpx.HTTPError as e:
            return JSONResponse({"detail": f"the lab server broke off ({type(e).__name__}); try again"}, 502)
        finally:
            await r.aclose()
        if sum(len(b) for _, b in _files.values()) + len(body) <= CACHE_TOTAL:
            _files[key] = (out, body)
        return Response(body, status_code=200, headers=out)
    # raw: viser's gzip passes through as it is; the upstream is closed when the body is sent
    return StreamingResponse(
        r.aiter_raw(), status_code=r.status_code, headers=out, background=BackgroundTask(r.aclose)
    )


async def _full_message(lab: LabCluster) -> str:
    from footlab.server.scheduler import full_message

    return full_message(await lab.cap())


def origin_allowed(websocket: WebSocket) -> bool:
    """The page's own origin (the Host it was served from), or one the operator listed."""
    origin = websocket.headers.get("origin")
    if origin is None:  # not a browser (a browser always sends Origin on a WebSocket)
        return True
    if origin in websocket.app.state.allowed_origins:
        return True
    host = websocket.headers.get("host", "")
    return bool(host) and urlsplit(origin).netloc.lower() == host.lower()


def _close_code(code: int | None) -> int:
    """A code we may send in a close frame (1005/1006/1015 are reserved for 'none received')."""
    if code is None or code in (1005, 1006, 1015) or not (1000 <= code <= 4999):
        return 1000
    return code


@router.websocket(PREFIX)
@router.websocket(PREFIX + "/")
async def lab_ws(websocket: WebSocket) -> None:
    if not origin_allowed(websocket):
        log.info("lab proxy: refused a WebSocket from origin %r", websocket.headers.get("origin", "")[:100])
        await websocket.close(code=1008)  # before accept: the browser gets HTTP 403
        return
    lab = _lab(websocket.app)
    if lab is None:
        await _refuse(websocket, INTERNAL, "the lab is not running on this server")
        return
    try:
        placed = await lab.place()
    except LabFull as e:
        port = await lab.any_port() if e.running else None
        if port is None:
            await _refuse(websocket, TRY_AGAIN_LATER, e.message)
            return
        # the worker shows the "full" page, then closes with 1013
        await relay(websocket, f"ws://127.0.0.1:{port}{FULL_PATH}{await lab.cap()}")
        return
    scheme = "https" if websocket.url.scheme == "wss" else "http"
    origin = origin_segment(scheme, websocket.headers.get("host", ""))
    try:
        await relay(websocket, f"ws://127.0.0.1:{placed.viser_port}{SESSION_PATH}{placed.token}/{origin}")
    finally:  # a browser that left (or was refused) before its session opened frees its place
        with anyio.CancelScope(shield=True):
            await lab.release(placed)


@router.websocket(PREFIX + "/" + WATCH + "/{sid}")
@router.websocket(PREFIX + "/" + WATCH + "/{sid}/")
async def watch_ws(websocket: WebSocket, sid: str) -> None:
    """A viewer of session ``sid``: relayed to that session's read-only watch server."""
    if not origin_allowed(websocket):
        await websocket.close(code=1008)
        return
    lab = _lab(websocket.app)
    if lab is None:
        await _refuse(websocket, INTERNAL, "the lab is not running on this server")
        return
    try:
        placed = await lab.watch(sid)
    except NoSuchSession:
        # 1002: the one code whose reason viser's client shows; its page keeps retrying,
        # and a session that has ended stays ended
        await _refuse(websocket, RESTARTED, "The session you are watching has ended.")
        return
    except LabFull as e:
        await _refuse(websocket, TRY_AGAIN_LATER, e.message)
        return
    await relay(websocket, f"ws://127.0.0.1:{placed.viser_port}{VIEWER_PATH}{placed.token}")


async def relay(websocket: WebSocket, url: str) -> None:
    """Connect ``url`` with the browser's subprotocols, accept the browser, pipe both ways.
    Under ``footlab serve`` the worker's frames go to the browser's socket as they are
    (``server.relay``); under another server, through websockets and ASGI."""
    offered = list(websocket.scope.get("subprotocols") or [])
    raw = (websocket.scope.get("extensions") or {}).get(RAW)
    try:
        if raw is not None:
            upstream = await connect(url, offered, TIMEOUT)
        else:
            upstream = await websockets.connect(
                url,
                subprotocols=offered or None,
                max_size=None,  # viser sends its whole scene at once
                max_queue=None,  # never stop reading: the closing handshake must not wait behind frames
                compression=None,
                open_timeout=TIMEOUT,
                ping_interval=None,  # loopback; the browser side is watched by uvicorn's pings
            )
    except (OSError, websockets.InvalidHandshake, websockets.InvalidURI, TimeoutError) as e:
        log.warning("lab proxy: cannot reach the lab websocket: %s", e)
        await _refuse(websocket, INTERNAL, "the lab server did not answer")
        return
    try:
        await websocket.accept(subprotocol=upstream.subprotocol)
    except BaseException:  # the browser left while the worker was reached: drop the worker's side
        upstream.transport.abort()
        raise
    if raw is not None:
        await pipe(websocket, upstream, partial(upstream.forward, raw["transport"]))
        return

    async def frames() -> None:
        async for data in upstream:
            if isinstance(data, bytes):
                await websocket.send_bytes(data)
            else:
                await websocket.send_text(data)

    await pipe(websocket, upstream, frames)


async def _refuse(websocket: WebSocket, code: int, reason: str) -> None:
    """Accept, then close with ``code`` and ``reason``: a client sees why (a refusal before
    accepting is a bare HTTP 403)."""
    offered = websocket.scope.get("subprotocols") or []
    await websocket.accept(subprotocol=offered[0] if offered else None)
    await websocket.close(code=code, reason=close_reason(reason))


async def pipe(websocket: WebSocket, upstream, lab_frames: Callable[[], Awaitable[None]]) -> None:
    """Forward frames both ways (the lab's by ``lab_frames``, until the lab closes) until
    either side closes; then close the other side with the same code and reason (or say why
    the proxy closed it). The upstream is closed even if the app is cancelled."""
    lost = (websockets.ConnectionClosed, WebSocketDisconnect, OSError)
    ours: tuple[int, str] | None = None  # a close the proxy decided on: (code, reason)
    throttle = Throttle(upstream.send)  # GUI and camera updates coalesced, within a budget

    async with anyio.create_task_group() as tg:

        async def browser_to_lab() -> None:
            nonlocal ours
            try:
                first = True
                while True:
                    with anyio.move_on_after(HELLO_TIMEOUT if first else None) as quiet:
                        msg = await websocket.receive()
                    if quiet.cancelled_caught:
                        ours = (GOING_AWAY, "no message from the browser; closed")
                        return
                    first = False
                    if msg["type"] == "websocket.disconnect":
                        return
                    data = msg.get("bytes")
                    if data is None:
                        data = msg.get("text") or ""
                    if len(data) > MAX_MESSAGE:
                        ours = (TOO_BIG, f"message of {len(data)} bytes; the limit is {MAX_MESSAGE}")
                        return
                    await throttle.put(data)
            except lost:
                pass
            finally:
                throttle.close()
                tg.cancel_scope.cancel()

        async def lab_to_browser() -> None:
            try:
                await lab_frames()
            except lost:
                pass
            finally:
                tg.cancel_scope.cancel()

        tg.start_soon(browser_to_lab)
        tg.start_soon(lab_to_browser)

    upstream_closed = upstream.close_code is not None  # else the browser left first
    with anyio.CancelScope(shield=True), anyio.move_on_after(CLOSE_TIMEOUT) as scope:
        await upstream.close()
    if scope.cancelled_caught:
        upstream.transport.abort()
    if ours is not None:
        code, reason = ours
    elif upstream_closed and upstream.close_code in (1006, INTERNAL) and not upstream.close_reason:
        code, reason = RESTARTED, WORKER_GONE  # the worker died: no closing handshake
    elif upstream_closed:
        code, reason = _close_code(upstream.close_code), upstream.close_reason or ""
    else:
        return
    try:
        await websocket.close(code=code, reason=close_reason(reason))
    except (*lost, RuntimeError):  # the browser left meanwhile, or its socket is already closed
        pass
