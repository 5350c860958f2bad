"""The FastAPI application: routes, error handling, body-size limit, landing page.

``create_app(lab=...)`` builds an app from its configuration (``footlab serve`` and the
tests each make their own); its ``lifespan`` owns the long-lived services (the live lab).
"""

from __future__ import annotations

import asyncio
import logging
import os
import time
from contextlib import asynccontextmanager
from importlib.resources import files

import httpx
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from footlab.server.api import replaying, router
from footlab.server.labcluster import LabCluster, LabConfig
from footlab.server.labcluster import router as lab_router
from footlab.server.proxy import router as proxy_router
from footlab.server.reproduction import router as report_router
from footlab.server.schemas import (
    MAX_BATCH,
    MAX_POINTS,
    MAX_TABLE,
    MAX_TABLE_BODY,
    MUJOCO_MAX_SECONDS,
    TOO_LARGE,
    validation_message,
)
from footlab.sim.checks import FootlabError
from footlab.sim.linear_sim import MAX_STEPS

MAX_BODY = 1 << 20  # bytes per request body (1 MiB)
STATIC = files("footlab.static")
log = logging.getLogger("footlab")

DESCRIPTION = f"""
Gain design and simulation for *Coordinating Feet in Bipedal Balance*: a single-link
inverted pendulum on two ankles, each with its own torque integrator.

Limits: request body {MAX_BODY // 1024} KiB (HTTP 413 beyond; `/api/design/table`:
{MAX_TABLE_BODY >> 20} MiB and {MAX_TABLE} rows); `/api/design/batch` at most {MAX_BATCH} items
(HTTP 413 beyond); `/api/simulate` at most {MAX_STEPS} time steps on the linear engine and
{MUJOCO_MAX_SECONDS:g} s on the MuJoCo engine, and `max_points` ≤ {MAX_POINTS} samples per series
(default 1000).

Errors are JSON `{{"detail": "<message naming the problem>"}}`: 422 for invalid input or a
design with no stabilising solution, 413 for size limits. Numbers that are not finite
(a diverging custom gain) are returned as `null`.
"""


class BodyLimit:
    """ASGI middleware: refuse request bodies over ``max_bytes`` with a 413.

    Checks Content-Length up front and also counts the bytes actually received, so a
    chunked upload without (or lying about) Content-Length is cut off too. The body is
    buffered (it is at most ``max_bytes``) and replayed to the app.
    """

    def __init__(self, app, max_bytes: int = MAX_BODY, routes: dict[str, int] | None = None):
        # routes: paths with a limit of their own (POST /api/design/table's columns)
        self.app, self.max_bytes, self.routes = app, max_bytes, routes or {}

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        limit = self.routes.get(scope["path"], self.max_bytes)
        length = dict(scope["headers"]).get(b"content-length")
        if length is not None and not length.isdigit():
            return await JSONResponse({"detail": "invalid Content-Length header"}, 400)(scope, receive, send)
        if length is not None and int(length) > limit:
            return await self._too_large(limit, scope, receive, send)
        chunks, size = [], 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunks.append(message.get("body", b""))
            size += len(chunks[-1])
            if size > limit:
                return await self._too_large(limit, scope, receive, send)
            if not message.get("more_body", False):
                break
        await self.app(scope, replaying(b"".join(chunks), receive), send)

    async def _too_large(self, limit, scope, receive, send):
        detail = f"request body too large: the limit is {limit} bytes ({limit // 1024} KiB)"
        await JSONResponse({"detail": detail}, status_code=413)(scope, receive, send)


class ServerTiming:
    """ASGI middleware: a ``Server-Timing: app;dur=<ms>`` header on every HTTP response,
    the time spent in the app (what benchmarks/design.py reports, free of client overhead)."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        t0 = time.perf_counter()

        async def timed(message):
            if message["type"] == "http.response.start":
                ms = (time.perf_counter() - t0) * 1e3
                message["headers"] = [
                    *message.get("headers", []),
                    (b"server-timing", f"app;dur={ms:.2f}".encode()),
                ]
            await send(message)

        await self.app(scope, receive, timed)


class Assets(StaticFiles):
    """The static package's page assets only: its ``__init__.py`` and caches are not for the web."""

    SUFFIXES = (".html", ".js", ".css", ".svg")  # as the package data in pyproject.toml

    def lookup_path(self, path: str):
        return super().lookup_path(path) if path.endswith(self.SUFFIXES) else ("", None)


@asynccontextmanager
async def lifespan(app: FastAPI):
    # Long-lived services start here and stop after yield: one HTTP client for the proxy and
    # the lab's control calls, and the lab (in this process, or worker processes it watches).
    app.state.http = httpx.AsyncClient(limits=httpx.Limits(max_connections=200, max_keepalive_connections=50))
    app.state.lab, stop = await asyncio.to_thread(start_lab, app.state.lab_config, app.state.http)
    try:
        yield
    finally:
        app.state.lab = None
        if stop is not None:
            await asyncio.to_thread(stop)
        await app.state.http.aclose()


def start_lab(config: LabConfig, client: httpx.AsyncClient):
    """(the app's ``LabCluster``, a function that stops what was started here) for ``config``."""
    from footlab.server.labworker import Endpoint, LabNode, LabWorkers, WorkerConfig

    if not config.enabled:
        return None, None
    if config.endpoints:  # workers run by footlab serve for several API processes
        return LabCluster(list(config.endpoints), client), None
    if config.workers == 0:  # one lab in this process (threads): what the tests use
        node = LabNode(
            WorkerConfig(
                max_sessions=config.max_sessions, viser_port=config.port, max_viewers=config.max_viewers
            )
        )
        return LabCluster([Endpoint(0, node.control_url, node.token)], client), node.stop
    workers = LabWorkers(
        config.workers, config.max_sessions, viser_port=config.port, max_viewers=config.max_viewers
    )
    return LabCluster(workers.endpoints, client), workers.stop


def origins_from_env() -> list[str]:
    """Origins allowed to call the API from other sites' pages: none unless the operator
    lists them, comma-separated, in FOOTLAB_CORS_ORIGINS."""
    return [o.strip() for o in os.environ.get("FOOTLAB_CORS_ORIGINS", "").split(",") if o.strip()]


def create_app(
    lab: LabConfig | None = None,
    cors_origins: list[str] | None = None,
    allowed_origins: list[str] | None = None,
) -> FastAPI:
    """The app. ``lab`` configures the live lab (default ``LabConfig()``; ``enabled=False``
    for none); ``cors_origins`` (default: FOOTLAB_CORS_ORIGINS) opens CORS to those origins
    only; ``allowed_origins`` (default: the same list) are the other sites whose pages may
    open the lab's WebSocket (its own origin always may)."""
    # docs_url=None: /docs is served below from the vendored Swagger UI, not from a CDN.
    app = FastAPI(
        title="footlab",
        version="0.1.0",
        description=DESCRIPTION,
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
    )
    app.state.unexpected_errors = 0
    app.state.lab_config = lab or LabConfig()
    app.state.allowed_origins = set(origins_from_env() if allowed_origins is None else allowed_origins)
    app.include_router(router)
    app.include_router(report_router)  # GET /api/reproduce, /reproduction/ (the latest report)
    app.include_router(lab_router)  # GET /api/lab/sessions
    app.include_router(proxy_router)  # /lab/: the viser lab, proxied (HTTP + WebSocket)
    app.add_middleware(BodyLimit, routes={"/api/design/table": MAX_TABLE_BODY})
    origins = origins_from_env() if cors_origins is None else cors_origins
    if origins:  # closed by default: no CORS headers at all
        app.add_middleware(
            CORSMiddleware,
            allow_origins=origins,
            allow_methods=["GET", "POST"],
            allow_headers=["content-type"],
        )
    app.add_middleware(ServerTiming)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError):
        too_large = any(e["type"] == TOO_LARGE for e in exc.errors())
        return JSONResponse(
            {"detail": validation_message(exc.errors())}, status_code=413 if too_large else 422
        )

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        # FastAPI answers a body it cannot decode with 400 "error parsing the body": that is
        # invalid input like any other (422), said plainly.
        if exc.status_code == 400 and request.url.path.startswith("/api/"):
            return JSONResponse({"detail": "request body is not valid JSON (UTF-8 text expected)"}, 422)
        return JSONResponse({"detail": exc.detail}, exc.status_code, headers=getattr(exc, "headers", None))

    @app.exception_handler(FootlabError)
    async def _footlab(request: Request, exc: FootlabError):
        return JSONResponse({"detail": str(exc)}, status_code=422)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception):
        # A bug, not bad input: log it in full, count it (tests assert it stays 0), and
        # answer JSON without the traceback.
        app.state.unexpected_errors += 1
        log.error("unhandled error on %s %s", request.method, request.url.path, exc_info=exc)
        detail = f"internal error ({type(exc).__name__}); this is a bug in footlab, please report it"
        return JSONResponse({"detail": detail}, status_code=500)

    @app.get("/healthz", tags=["meta"])
    async def healthz() -> dict:  # on the event loop: a sync route would wait for a pool thread
        return {"status": "ok"}

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(str(STATIC / "index.html"), media_type="text/html")

    @app.get("/docs", include_in_schema=False)
    def docs():
        return get_swagger_ui_html(
            openapi_url=app.openapi_url,
            title="footlab API",
            swagger_js_url="/static/vendor/swagger-ui/swagger-ui-bundle.js",
            swagger_css_url="/static/vendor/swagger-ui/swagger-ui.css",
            swagger_favicon_url="/static/favicon.svg",
        )

    app.mount("/static", Assets(directory=str(STATIC)), name="static")
    return app
