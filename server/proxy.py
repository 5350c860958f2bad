"""A small reverse proxy: the app's /lab/ (HTTP and WebSocket) to the viser server on loopback.

viser is not ASGI: it serves its client page and its WebSocket on a port of its own. So
that a deployment has one public port, the app forwards

- ``GET /lab/<path>`` to ``http://127.0.0.1:<lab port>/<path>``, passing the body through
  undecoded (viser gzips its 800 KB page), and
- the WebSocket at ``/lab`` (the viser client connects to its page's URL without the
  trailing slash) to ``ws://127.0.0.1:<lab port>/``, passing the subprotocol the browser
  offers (``viser-v<version>``: viser refuses a connection without it) and the one the
  server selects, every binary and text frame both ways, and the close code and reason
  (viser's version-mismatch close, 1002, reaches the browser).

A visitor beyond the session cap gets a clear 503 page instead of the client, and the
WebSocket path refuses with close code 1013 ("try again later") and the same message.
The upstream is found through ``app.state.lab`` (a ``server.lab.Lab`` with ``port`` and
``registry``), set by the app's lifespan; without it the lab answers 503.
"""

from __future__ import annotations

import html
import logging

import anyio
import httpx
import websockets
from fastapi import APIRouter, Request, WebSocket
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response
from starlette.websockets import WebSocketDisconnect

log = logging.getLogger("footlab.proxy")

PREFIX = "/lab"
PASS_REQUEST = (
    "accept",
    "accept-encoding",
    "accept-language",
    "user-agent",
    "if-none-match",
    "if-modified-since",
)
PASS_RESPONSE = ("content-type", "content-encoding", "cache-control", "etag", "last-modified")
TIMEOUT = 10.0  # s for the upstream to answer
CLOSE_TIMEOUT = 2.0  # s for the upstream's closing handshake; then the connection is dropped
TRY_AGAIN_LATER = 1013  # WebSocket close code: the service is overloaded
CLOSE_REASON_LIMIT = 120  # bytes: a close frame's reason must fit in 123


def _lab(app):
    return getattr(app.state, "lab", None)


def full_page(message: str) -> str:
    return (
        "<!doctype html><html lang='en'><head><meta charset='utf-8'><title>footlab lab: full</title>"
        "<meta http-equiv='refresh' content='30'></head><body style='font: 16px system-ui; margin: 3rem'>"
        f"<h1>The lab is full</h1><p>{html.escape(message)}</p>"
        "<p>This page retries every 30 s. Meanwhile the <a href='/'>landing page</a> and the "
        "<a href='/docs'>REST API</a> work.</p></body></html>"
    )


router = APIRouter(include_in_schema=False)


@router.get(PREFIX)
def lab_root() -> RedirectResponse:
    return RedirectResponse(f"{PREFIX}/", status_code=307)


@router.api_route(PREFIX + "/{path:path}", methods=["GET", "HEAD"])
async def lab_http(request: Request, path: str) -> Response:
    lab = _lab(request.app)
    if lab is None:
        return JSONResponse({"detail": "the lab is not running on this server"}, status_code=503)
    if path in ("", "index.html") and lab.registry.full:
        return HTMLResponse(full_page(lab.registry.full_message()), status_code=503)
    url = f"http://127.0.0.1:{lab.port}/{path}"
    headers = {k: v for k, v in request.headers.items() if k.lower() in PASS_REQUEST}
    try:
        async with httpx.AsyncClient(timeout=TIMEOUT) as client:
            # viser's server speaks GET only (websockets' HTTP parser); HEAD is a GET without the body.
            req = client.build_request("GET", url, params=request.query_params, headers=headers)
            r = await client.send(req, stream=True)
            try:
                body = b"".join([chunk async for chunk in r.aiter_raw()])  # raw: keep the gzip
            finally:
                await r.aclose()
    except httpx.HTTPError as e:
        log.warning("lab proxy: upstream %s failed: %s", url, e)
        return JSONResponse({"detail": "the lab server did not answer; try again"}, status_code=502)
    out = {k: v for k, v in r.headers.items() if k.lower() in PASS_RESPONSE}
    return Response(body if request.method == "GET" else b"", status_code=r.status_code, headers=out)


def _close_code(code: int | None) -> int:
    """A code we may send in a close frame (1005/1006/1015 are reserved for 'none received')."""
    if code is None or code in (1005, 1006, 1015) or not (1000 <= code <= 4999):
        return 1000
    return code


@router.websocket(PREFIX)
@router.websocket(PREFIX + "/")
async def lab_ws(websocket: WebSocket) -> None:
    lab = _lab(websocket.app)
    if lab is None:
        await _refuse(websocket, 1011, "the lab is not running on this server")
        return
    if lab.registry.full:
        await _refuse(websocket, TRY_AGAIN_LATER, lab.registry.full_message())
        return
    offered = list(websocket.scope.get("subprotocols") or [])
    try:
        upstream = await websockets.connect(
            f"ws://127.0.0.1:{lab.port}/",
            subprotocols=offered or None,
            max_size=None,  # viser sends its whole scene at once
            max_queue=None,  # never stop reading: the closing handshake must not wait behind frames
            compression=None,
            open_timeout=TIMEOUT,
            ping_interval=None,  # loopback; the browser side is watched by uvicorn's pings
        )
    except (OSError, websockets.InvalidHandshake, TimeoutError) as e:
        log.warning("lab proxy: cannot reach the lab websocket: %s", e)
        await _refuse(websocket, 1011, "the lab server did not answer")
        return
    await websocket.accept(subprotocol=upstream.subprotocol)
    await pipe(websocket, upstream)


async def _refuse(websocket: WebSocket, code: int, reason: str) -> None:
    """Accept, then close with ``code`` and ``reason``: a client sees why (a refusal before
    accepting is a bare HTTP 403)."""
    offered = websocket.scope.get("subprotocols") or []
    await websocket.accept(subprotocol=offered[0] if offered else None)
    await websocket.close(code=code, reason=reason.encode()[:CLOSE_REASON_LIMIT].decode(errors="ignore"))


async def pipe(websocket: WebSocket, upstream) -> None:
    """Forward frames both ways until either side closes; then close the other side with
    the same code and reason. The upstream is closed even if the app is cancelled."""
    lost = (websockets.ConnectionClosed, WebSocketDisconnect, RuntimeError, OSError)

    async with anyio.create_task_group() as tg:

        async def browser_to_lab() -> None:
            try:
                while True:
                    msg = await websocket.receive()
                    if msg["type"] == "websocket.disconnect":
                        return
                    data = msg.get("bytes")
                    await upstream.send(data if data is not None else msg.get("text", ""))
            except lost:
                pass
            finally:
                tg.cancel_scope.cancel()

        async def lab_to_browser() -> None:
            try:
                async for data in upstream:
                    if isinstance(data, bytes):
                        await websocket.send_bytes(data)
                    else:
                        await websocket.send_text(data)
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
    if upstream_closed:
        try:
            reason = (upstream.close_reason or "")[:CLOSE_REASON_LIMIT]
            await websocket.close(code=_close_code(upstream.close_code), reason=reason)
        except lost:  # the browser left meanwhile
            pass
