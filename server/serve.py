"""``footlab serve``: the processes behind the one public port, and how uvicorn runs them.

- ``--lab-workers`` lab worker processes (default: one per core) hold the live sessions
  (``server.labworker``); this process starts them, restarts one that dies, stops them.
- ``--api-workers`` API processes (default: one per core) run the FastAPI app on the public
  port: REST, the landing page and the /lab/ proxy, which places each new browser on the
  least loaded lab worker. With one, the app runs in this process; with more, uvicorn's
  supervisor starts them (``app_from_env``) and they find the lab workers through the
  environment (``FOOTLAB_SERVE``).

Hardening of the HTTP server itself (what probing it as an attacker found):
- a request must arrive whole within ``REQUEST_TIMEOUT`` s of its first byte (or of the
  connection), else the connection is closed: uvicorn has no such timeout, and idle
  half-sent requests held their sockets forever;
- connections beyond ``limit_concurrency`` (below the process's file-descriptor limit,
  which is raised to its hard limit) are answered 503 instead of running out of
  descriptors, when asyncio's accept loop logged an error per attempt;
- a log message repeated more than ``LOG_BURST`` times in ``LOG_WINDOW`` s is summarised
  instead of written each time, so no attack can grow the log without bound;
- a browser's WebSocket message is at most ``MAX_MESSAGE`` bytes (close 1009).
"""

from __future__ import annotations

import gc
import ipaddress
import json
import logging
import os
import resource
import socket
import time
from dataclasses import asdict, dataclass, field, replace

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

from footlab.server.labcluster import LabConfig
from footlab.server.labworker import Endpoint
from footlab.server.proxy import MAX_MESSAGE
from footlab.server.relay import LabWebSocketProtocol
from footlab.sim.checks import FootlabError

REQUEST_TIMEOUT = 10.0  # s for a request's headers and body to arrive
LOG_WINDOW, LOG_BURST = 10.0, 20  # at most this many copies of one message per window
ENV = "FOOTLAB_SERVE"


@dataclass(frozen=True)
class ServeSettings:
    """Everything ``footlab serve`` was told (what the API processes read from ``FOOTLAB_SERVE``)."""

    host: str = "127.0.0.1"
    port: int = 8000
    lab_workers: int = 1
    api_workers: int = 1
    max_sessions: int = 16  # in total
    max_viewers: int = 500  # read-only viewers per lab worker
    allowed_origins: tuple[str, ...] = ()
    endpoints: tuple[Endpoint, ...] = field(default=())  # the lab workers, once started

    def __post_init__(self) -> None:
        for name in ("lab_workers", "api_workers"):
            v = getattr(self, name)
            if not isinstance(v, int) or not 1 <= v <= 64:
                raise FootlabError(f"{name.replace('_', ' ')} must be an integer from 1 to 64; got {v!r}")

    def to_env(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_env(cls) -> ServeSettings:
        raw = json.loads(os.environ[ENV])
        raw["endpoints"] = tuple(Endpoint(**e) for e in raw["endpoints"])
        raw["allowed_origins"] = tuple(raw["allowed_origins"])
        return cls(**raw)


_BUSY_BODY = b'{"detail": "the server is at its connection limit; try again shortly"}'
BUSY = (
    b"HTTP/1.1 503 Service Unavailable\r\ncontent-type: application/json\r\nretry-after: 5\r\n"
    b"content-length: %d\r\nconnection: close\r\n\r\n%s" % (len(_BUSY_BODY), _BUSY_BODY)
)


class RequestTimeoutProtocol(HttpToolsProtocol):
    """uvicorn's httptools protocol, plus a deadline for each request to arrive whole."""

    def connection_made(self, transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._deadline = None
        limit = self.config.limit_concurrency
        if limit is not None and len(self.connections) > limit:
            # Full: answer now, while a descriptor is still free, rather than let the
            # connections grow until accept() fails (asyncio then logs and retries blindly).
            self._refused = True
            transport.write(BUSY)
            transport.write_eof()  # the answer, then FIN; what the client sends is dropped
            self.loop.call_later(2.0, transport.close)
            return
        self._deadline = self.loop.call_later(REQUEST_TIMEOUT, self._too_slow)

    _refused = False

    def data_received(self, data: bytes) -> None:
        if not self._refused:
            super().data_received(data)

    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._disarm()
        self._deadline = self.loop.call_later(REQUEST_TIMEOUT, self._too_slow)

    def on_message_complete(self) -> None:
        self._disarm()
        super().on_message_complete()

    def handle_websocket_upgrade(self) -> None:
        self._disarm()
        # websockets' handshake crashes on a non-ASCII header value (its rejection message
        # cannot be encoded) and the connection is dropped without an answer: refuse it here.
        if any(any(b > 0x7F for b in value) for _, value in self.headers):
            self.send_400_response("Invalid WebSocket handshake: a header value is not ASCII.")
            return
        super().handle_websocket_upgrade()

    def connection_lost(self, exc) -> None:
        self._disarm()
        super().connection_lost(exc)

    def _disarm(self) -> None:
        deadline = getattr(self, "_deadline", None)
        if deadline is not None:
            deadline.cancel()
            self._deadline = None

    def _too_slow(self) -> None:
        self._deadline = None
        if self.cycle is None or not self.cycle.response_started:  # nothing is being answered
            if not self.transport.is_closing():
                self.transport.close()


class Repeats(logging.Filter):
    """Let through at most ``LOG_BURST`` records of one message per ``LOG_WINDOW`` s; the
    next record after a quiet window says how many were held back."""

    def __init__(self) -> None:
        super().__init__()
        self._seen: dict[tuple[str, str], list[float]] = {}  # key -> [window start, count]

    def filter(self, record: logging.LogRecord) -> bool:
        key = (record.name, str(record.msg)[:200])
        now = time.monotonic()
        start, count = self._seen.get(key, (now, 0))
        if now - start > LOG_WINDOW:
            if count > LOG_BURST:
                record.msg = f"{record.msg} [and {count - LOG_BURST} more like it in {now - start:.0f} s]"
            start, count = now, 0
        self._seen[key] = [start, count + 1]
        if len(self._seen) > 10_000:  # a flood of distinct messages must not grow this without bound
            self._seen.clear()
        return count < LOG_BURST


def quiet_repeats() -> None:
    """Install ``Repeats`` on every handler of the root logger and uvicorn's loggers."""
    f = Repeats()
    for name in ("", "uvicorn", "uvicorn.error", "uvicorn.access", "asyncio", "footlab"):
        for h in logging.getLogger(name).handlers:
            h.addFilter(f)
    logging.getLogger().addFilter(f)
    logging.getLogger("asyncio").addFilter(f)


def open_files_limit() -> int:
    """Raise this process's file-descriptor limit to its hard limit; return it."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard != resource.RLIM_INFINITY and soft < hard:
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
            soft = hard
        except (ValueError, OSError):
            pass
    return soft


def uvicorn_options(settings: ServeSettings) -> dict:
    """What uvicorn.run gets besides the app, the same for one API process or several."""
    fds = open_files_limit()
    # Each connection holds a socket (a lab WebSocket two: the browser's and the worker's);
    # keep a margin for files, the lab workers' control connections and the log.
    limit = max(16, min(4096, (fds - 64) // 2))
    return dict(
        host=settings.host,
        port=settings.port,
        # asyncio's loop, not uvloop (the lab workers' loop): out of descriptors, libuv accepts
        # and drops each new connection, where asyncio leaves it queued until one is free and
        # it is then answered (503 while full; tests/test_serve_hardening.py).
        loop="asyncio",
        http=RequestTimeoutProtocol,
        ws=LabWebSocketProtocol,  # lends the browser's socket to the lab's relay (server.relay)
        # WebSocket pings every 2 s, 3 s to answer: a lab tab whose network vanished (no close
        # frame) is dropped, and its session freed, within 5 s. No permessage-deflate: viser
        # zstd-compresses its messages' structure itself and the rest is float arrays.
        ws_ping_interval=2.0,
        ws_ping_timeout=3.0,
        ws_per_message_deflate=False,
        ws_max_size=MAX_MESSAGE,
        limit_concurrency=limit,
        timeout_keep_alive=5,
    )


def listen_socket(host: str, port: int) -> socket.socket:
    """The app's socket, bound first thing (uvicorn would bind only after the app's startup,
    seconds of kernel builds and lab workers later): a port in use is an error at once that
    names it, and a port found free (``--port 0``: any) is held from then on (one API
    process: it serves on this socket; several: uvicorn binds the port again as they start)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET  # as uvicorn reads --host
    # IPPROTO_TCP named, as uvicorn does: asyncio sets TCP_NODELAY only on such sockets' connections
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as e:
        sock.close()
        raise FootlabError(
            f"cannot listen on {host}:{port}: {e.strerror or e}; is another server there? give another --port"
        ) from None
    return sock


CONTAINER_MARKS = ("/.dockerenv", "/run/.containerenv")  # Docker's and Podman's: in a container


def every_interface(host: str) -> bool:
    """Whether ``--host`` listens on every network interface (``0.0.0.0``, ``::``, ``""``)."""
    try:
        return host == "" or ipaddress.ip_address(host).is_unspecified
    except ValueError:  # a name
        return False


def network_address() -> str | None:
    """This machine's IPv4 address on its network, as other machines there reach it: the
    source address of its route to outside (a UDP socket connected: no packet is sent, and
    no name looked up, which could wait seconds for a DNS server). None without a route,
    and in a container, where it would be the container's, not the host's that browsers
    reach (the port you published says where)."""
    if any(os.path.exists(mark) for mark in CONTAINER_MARKS):
        return None
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.connect(("192.0.2.1", 9))  # TEST-NET-1: any address reached by the default route
            address = probe.getsockname()[0]
    except OSError:  # no route: no network, or one this machine is not routed on
        return None
    return None if address.startswith("127.") or address == "0.0.0.0" else address


def served_urls(host: str, port: int) -> list[str]:
    """The URLs ``footlab serve`` can be opened at: ``host``'s, or for a wildcard host
    (every interface) this machine's own and then its network address, the one to give a
    class (``http://0.0.0.0:8000/`` opens nowhere else)."""
    if not every_interface(host):
        return [f"http://{f'[{host}]' if ':' in host else host}:{port}/"]
    here = "[::1]" if ":" in host else "127.0.0.1"
    address = network_address()
    return [f"http://{here}:{port}/", *([f"http://{address}:{port}/"] if address else [])]


def _freeze() -> None:
    # What is loaded now (numpy, scipy, MuJoCo, FastAPI, the app) lives as long as the process.
    # Frozen, the garbage collector no longer walks it on every full pass: those passes took
    # tens of ms under load and stalled every request in flight (the p99 of benchmarks/load.py).
    gc.collect()
    gc.freeze()


def app_from_env():
    """The app of one of several API processes (uvicorn's factory, run in each of them)."""
    from footlab.server.app import create_app
    from footlab.sim.design import prepare

    settings = ServeSettings.from_env()
    quiet_repeats()
    # The two-foot kernels from numba's disk cache (the supervisor built them): loaded here,
    # before this process listens, not by its first design request (holding its GIL).
    prepare([2])
    app = create_app(
        lab=LabConfig(
            endpoints=settings.endpoints, max_sessions=settings.max_sessions, max_viewers=settings.max_viewers
        ),
        allowed_origins=list(settings.allowed_origins) or None,
    )
    _freeze()
    return app


def run(settings: ServeSettings, lab_port: int = 0, sock: socket.socket | None = None) -> None:
    """Start the lab workers and serve the app until interrupted, on ``sock`` if given (from
    ``listen_socket``), else on the settings' host and port."""
    import uvicorn

    from footlab.server.app import create_app
    from footlab.server.labworker import LabWorkers

    quiet_repeats()
    options = uvicorn_options(settings)
    if settings.api_workers == 1:
        app = create_app(
            lab=LabConfig(
                workers=settings.lab_workers,
                max_sessions=settings.max_sessions,
                max_viewers=settings.max_viewers,
                port=lab_port,
            ),
            allowed_origins=list(settings.allowed_origins) or None,
        )
        _freeze()
        uvicorn.Server(uvicorn.Config(app, **options)).run(sockets=None if sock is None else [sock])
        return
    workers = LabWorkers(
        settings.lab_workers, settings.max_sessions, viser_port=lab_port, max_viewers=settings.max_viewers
    )
    try:
        os.environ[ENV] = replace(settings, endpoints=tuple(workers.endpoints)).to_env()
        if sock is not None:
            # uvicorn binds the port again at once for its processes, with its own socket.
            # (Not handed to it as ``fd``: uvicorn labels such a socket AF_UNIX, and asyncio then
            # leaves Nagle on for every connection, delaying each answer; README, "Command line".)
            options["port"] = sock.getsockname()[1]  # the one found for --port 0
            sock.close()
        uvicorn.run(
            "footlab.server.serve:app_from_env", factory=True, workers=settings.api_workers, **options
        )
    finally:
        workers.stop()
