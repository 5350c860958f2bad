"""Lab workers: the processes that hold the live sessions, and their supervisor.

One GIL per process holds one process to about one core, so ``footlab serve`` runs the lab
in ``--lab-workers`` processes (default: one per core). Each ``LabNode`` has its own viser
server on a loopback port, its own scheduler thread and action thread, and a small control
API on another loopback port that the app's proxy calls (``server.labcluster``):

- ``GET /status``: the worker's sessions, cap, reservations, viewers and measured CPU load;
- ``POST /watch/<session id>``: a viewer's place on that session's watch server (its port
  and a token; 404 if the session is not here, 409 when the worker has its viewers);
- ``POST /reserve``: a token for one place (409 when full), which the proxy's WebSocket to
  the viser server then presents (``/s/<token>``); ``POST /release?token=``: give it back
  if that WebSocket ended before it opened a session.

Every call carries the token the supervisor made for this run (``X-Footlab-Token``): the
ports are on loopback, and nothing else on the machine should reserve places or read the
sessions. ``LabWorkers`` starts the worker processes, restarts one that dies or is killed
(on the same control port, which it holds between runs, so the proxy finds it again), and
stops them all. In tests a ``LabNode`` also runs inside the app's own process
(``LabConfig(workers=0)``).
"""

from __future__ import annotations

import argparse
import asyncio
import ctypes
import gc
import json
import logging
import os
import secrets
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

from footlab.server.lab import Lab
from footlab.server.scheduler import CapacityError
from footlab.server.watch import ViewersFull
from footlab.sim.checks import FootlabError

log = logging.getLogger("footlab.lab")

TOKEN_HEADER = "X-Footlab-Token"
TRIM_EVERY = 1.0  # s between checks for closed sessions whose memory can be given back


@dataclass(frozen=True)
class WorkerConfig:
    """One lab worker: its index, its share of the caps and its loopback ports."""

    index: int = 0
    max_sessions: int = 16
    max_viewers: int = 500  # viewers of this worker's sessions, together
    control_port: int = 0  # 0: a free one
    viser_port: int = 0  # 0: a free one (the status reports the port bound)
    token: str = ""  # shared secret of the control API; "": a new one

    def __post_init__(self) -> None:
        for name in ("control_port", "viser_port"):
            v = getattr(self, name)
            if not isinstance(v, int) or not 0 <= v <= 65535:
                raise FootlabError(f"{name} must be from 0 to 65535; got {v!r}")
        if not isinstance(self.max_sessions, int) or self.max_sessions < 1:
            raise FootlabError(f"max sessions must be an integer >= 1; got {self.max_sessions!r}")


class ControlServer(ThreadingHTTPServer):
    """The control API's HTTP server, one thread per request. Its accept queue holds a
    lecture hall's burst: each viewer opening a watch link is one ``POST /watch/<id>`` from
    the app, all at once. socketserver's default queue of 5 dropped the rest of the
    connections, and those arrived after the app's 2 s ``CONTROL_TIMEOUT`` (the SYN is sent
    again after 1 s, then 3 s). The app then took the worker for gone and told the viewer
    the session had ended."""

    request_queue_size = 1024  # the kernel caps it at net.core.somaxconn
    daemon_threads = True
    allow_reuse_port = True  # binds beside its supervisor's hold on the port (``hold_port``)


class LabNode:
    """A ``Lab`` and its control API, in this process (threads)."""

    def __init__(self, config: WorkerConfig) -> None:
        self.config = config
        self.token = config.token or secrets.token_urlsafe(16)
        self.lab = Lab(
            config.max_sessions, port=config.viser_port, index=config.index, max_viewers=config.max_viewers
        )
        self._load = Load()
        self.http = ControlServer(("127.0.0.1", config.control_port), self._handler())
        self._thread = threading.Thread(target=self.http.serve_forever, name="lab-control", daemon=True)
        self._thread.start()
        threading.Thread(target=self._trim, name="lab-trim", daemon=True).start()

    def _trim(self) -> None:
        """After sessions close, give their freed memory back to the system (glibc keeps
        freed heap memory for reuse, so RSS grew with every session opened and closed)."""
        seen = self.lab.registry.closed
        while True:
            time.sleep(TRIM_EVERY)
            self.lab.stop_idle_watches()
            if self.lab.registry.closed != seen:
                seen = self.lab.registry.closed
                gc.collect()  # a closed session's cycles (its view's callbacks) go now, not at some later pass
                release_memory()

    @property
    def control_url(self) -> str:
        return f"http://127.0.0.1:{self.http.server_address[1]}"

    def status(self) -> dict:
        reg = self.lab.registry.info()
        viewers = self.lab.viewers()
        for s in reg["sessions"]:
            s["worker"] = self.config.index
            s["watch_url"] = f"/lab/watch/{s['id']}/"
            s["viewers"] = viewers.get(s["id"], 0)
        return {
            "worker": self.config.index,
            "pid": os.getpid(),
            "boot": self.lab.boot,
            "viser_port": self.lab.port,
            "load": self._load.value(),
            "viewers": self.lab.watches.count(),
            "max_viewers": self.config.max_viewers,
            "event_loop": _loop_kind(self.lab.server._websock_server._background_event_loop),
            # CPU s so far: the scheduler's stages, viser's event-loop thread (serialising and
            # sending frames), the whole process (benchmarks/sessions.py takes differences)
            "cpu": {
                **{k: round(v, 4) for k, v in self.lab.registry.costs.seconds.items()},
                "viser": round(thread_cpu(self.lab.server._websock_server._server_thread), 4),
                "process": round(time.process_time(), 4),
            },
            **reg,
        }

    def reserve(self) -> str:
        return self.lab.registry.reserve()

    def stop(self) -> None:
        self.http.shutdown()
        self.http.server_close()
        self.lab.stop()

    def _handler(self) -> type[BaseHTTPRequestHandler]:
        node = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"  # keep-alive: the proxy's client reuses connections

            def _send(self, code: int, body: dict) -> None:
                data = json.dumps(body).encode()
                self.send_response(code)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def _authorised(self) -> bool:
                if secrets.compare_digest(self.headers.get(TOKEN_HEADER, ""), node.token):
                    return True
                self._send(403, {"detail": "missing or wrong control token"})
                return False

            def do_GET(self) -> None:  # noqa: N802 (http.server's naming)
                if not self._authorised():
                    return
                if self.path == "/status":
                    self._send(200, node.status())
                else:
                    self._send(404, {"detail": f"no such control route: {self.path[:80]!r}"})

            def do_POST(self) -> None:  # noqa: N802
                if not self._authorised():
                    return
                path, _, token = self.path.partition("?token=")
                if path == "/reserve":
                    try:
                        self._send(200, {"token": node.reserve(), "viser_port": node.lab.port})
                    except CapacityError as e:
                        self._send(409, {"detail": str(e)})
                elif path == "/release":
                    self._send(200, {"released": node.lab.registry.release(token)})
                elif path.startswith("/watch/"):
                    try:
                        port, viewer = node.lab.watch(path[len("/watch/") :])
                        self._send(200, {"port": port, "token": viewer})
                    except ViewersFull as e:
                        self._send(409, {"detail": str(e)})
                    except FootlabError as e:
                        self._send(404, {"detail": str(e)})
                else:
                    self._send(404, {"detail": f"no such control route: {self.path[:80]!r}"})

            def log_message(self, *args) -> None:  # quiet: the proxy polls /status often
                pass

        return Handler


def _loop_kind(loop: object) -> str:
    """ "uvloop" or "asyncio": whose event loop ``loop`` is."""
    return type(loop).__module__.partition(".")[0]


def thread_cpu(thread: threading.Thread | None) -> float:
    """CPU seconds of another thread of this process (Linux /proc; 0 if unknown)."""
    tid = getattr(thread, "native_id", None)
    try:
        with open(f"/proc/self/task/{tid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return 0.0


def release_memory() -> None:
    """glibc's malloc_trim: return free heap pages to the system (no-op elsewhere)."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def big_blocks_by_mmap() -> None:
    """glibc serves blocks of 128 KiB and more by mmap, which returns them to the system when
    freed; by default it raises that threshold after the first such free and serves a
    session's buffers (MuJoCo's model and data, the step buffers, the plot rings: MiBs) from
    the heap, where they fragment it. Fixed here, RSS stays flat over sessions opened and
    closed (benchmarks/soak.py)."""
    try:
        ctypes.CDLL("libc.so.6").mallopt(-3, 128 * 1024)  # M_MMAP_THRESHOLD
    except (OSError, AttributeError):
        pass


class Load:
    """This process's CPU use (cores) over the last ~2 s, sampled by a thread once a second."""

    def __init__(self) -> None:
        self._last = (time.monotonic(), time.process_time())
        self._value = 0.0
        threading.Thread(target=self._run, name="lab-load", daemon=True).start()

    def value(self) -> float:
        return round(self._value, 3)

    def _run(self) -> None:
        while True:
            time.sleep(1.0)
            now = (time.monotonic(), time.process_time())
            dt = now[0] - self._last[0]
            if dt > 0:
                self._value = 0.5 * self._value + 0.5 * (now[1] - self._last[1]) / dt
            self._last = now


# -- the worker process ----------------------------------------------------------------------


def python(*args: str) -> list[str]:
    """The command that runs this interpreter on ``args`` with ``-P``: the current directory
    not first on ``sys.path``. ``-m`` and ``-c`` put it there, so a ``mujoco.py`` or
    ``numpy.py`` of the lecturer's own, in the directory ``footlab serve`` was started from,
    replaced the real module in the children only: every lab worker exited at its start."""
    return [sys.executable, "-P", *args]


def die_with_parent(parent: int = 0) -> None:
    """Ask Linux to SIGTERM this process when the thread that started it ends (with its
    process, even one killed outright); ``parent``: exit now if that process is gone already."""
    if sys.platform.startswith("linux"):  # elsewhere no prctl (and ctypes.CDLL(None) raises on Windows)
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if parent and os.getppid() != parent:
        sys.exit(0)


def fast_event_loop() -> None:
    """Event loops made after this are uvloop's (where it is installed): viser's server makes
    its own, on its thread, and every frame of every session crosses it (README, "Lab
    capacity")."""
    try:
        import uvloop
    except ImportError:
        return
    asyncio.set_event_loop_policy(uvloop.EventLoopPolicy())


def warm_up() -> None:
    """Load what a first session would wait for: the designer's kernels (from numba's disk
    cache: the supervisor built them) and the biped's compiled standing steps."""
    from footlab.sim.design import prepare
    from footlab.sim.mujoco_sim import BipedSim

    prepare([2])
    BipedSim(controller=[[0.0] * 4] * 2).step(1)


def settle() -> None:
    """The worker's interpreter settings, once its server is up (``benchmarks/worker.py``
    uses them too). A GIL switch every 1 ms instead of 5: the scheduler thread gets the GIL
    back quickly when viser's event loop or a GUI action holds it, so the physics keeps its
    beat. What exists now is frozen: the collector never walks it again."""
    sys.setswitchinterval(0.001)
    gc.collect()
    gc.freeze()


def main(argv: list[str] | None = None) -> int:
    """``python -m footlab.server.labworker --config JSON``: run one lab worker until SIGTERM."""
    ap = argparse.ArgumentParser(prog="footlab-labworker")
    ap.add_argument("--config", required=True, help="WorkerConfig as JSON")
    ap.add_argument("--parent", type=int, default=0, help="pid of the supervisor")
    args = ap.parse_args(argv)
    die_with_parent()
    big_blocks_by_mmap()
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s: footlab lab worker: %(message)s")
    config = WorkerConfig(**json.loads(args.config))
    warm_up()
    fast_event_loop()
    node = LabNode(config)
    settle()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    while not stop.wait(1.0):
        if args.parent and os.getppid() != args.parent:  # the supervisor is gone
            break
    node.stop()
    return 0


# -- the supervisor ----------------------------------------------------------------------------


def hold_port() -> tuple[int, socket.socket | None]:
    """A loopback port held for a worker's control API: bound with ``SO_REUSEPORT``, never
    listening. The worker binds it beside this hold; between its runs a connection is
    refused (the app sees a dead worker at once) and no other process takes the port. A
    port only picked here and bound by the worker seconds later, after its warm-up, was
    once taken meanwhile (in CI, by another process), and the worker could not start. Without
    ``SO_REUSEPORT`` (Windows) the hold is let go at once: the port is only picked."""
    s = socket.socket()
    reuse = hasattr(socket, "SO_REUSEPORT")
    if reuse:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    if not reuse:
        s.close()
    return port, s if reuse else None


def split(total: int, parts: int) -> list[int]:
    """``total`` places over ``parts`` workers, as evenly as possible (their sum is ``total``)."""
    return [total // parts + (i < total % parts) for i in range(parts)]


@dataclass(frozen=True)
class Endpoint:
    """How the app reaches one worker's control API."""

    index: int
    url: str
    token: str


class LabWorkers:
    """``n`` lab worker processes, watched and restarted; ``endpoints`` for the app."""

    def __init__(
        self,
        n: int,
        max_sessions: int,
        viser_port: int = 0,
        max_viewers: int = 500,
        ready_timeout: float = 60.0,
    ) -> None:
        if n < 1:
            raise FootlabError(f"lab workers must be >= 1; got {n}")
        if max_sessions < n:
            raise FootlabError(f"max sessions ({max_sessions}) must be at least the lab workers ({n})")
        self._held = [hold_port() for _ in range(n)]
        self.configs = [
            WorkerConfig(
                index=i,
                max_sessions=cap,
                control_port=self._held[i][0],
                viser_port=viser_port + i if viser_port else 0,
                max_viewers=max_viewers,
                token=secrets.token_urlsafe(16),
            )
            for i, cap in enumerate(split(max_sessions, n))
        ]
        self.procs: list[subprocess.Popen | None] = [None] * n
        self.restarts = [0] * n
        self._stop = threading.Event()
        self._lock = threading.Lock()
        for i in range(n):
            self._spawn(i)
        self.wait_ready(ready_timeout)
        self._monitor = threading.Thread(target=self._watch, name="lab-workers", daemon=True)
        self._monitor.start()

    @property
    def endpoints(self) -> list[Endpoint]:
        return [Endpoint(c.index, f"http://127.0.0.1:{c.control_port}", c.token) for c in self.configs]

    def pids(self) -> list[int | None]:
        return [p.pid if p is not None else None for p in self.procs]

    def _spawn(self, i: int) -> None:
        cmd = python(
            "-m",
            "footlab.server.labworker",
            "--config",
            json.dumps(asdict(self.configs[i])),
            "--parent",
            str(os.getpid()),
        )
        with self._lock:
            self.procs[i] = subprocess.Popen(cmd, stdin=subprocess.DEVNULL)

    def wait_ready(self, timeout: float) -> None:
        """Until every worker answers its control API (or raise ``FootlabError``)."""
        import urllib.request

        end = time.monotonic() + timeout
        for c in self.configs:
            req = urllib.request.Request(
                f"http://127.0.0.1:{c.control_port}/status", headers={TOKEN_HEADER: c.token}
            )
            while True:
                try:
                    with urllib.request.urlopen(req, timeout=2) as r:
                        if r.status == 200:
                            break
                except OSError:
                    pass
                proc = self.procs[c.index]
                if proc is not None and proc.poll() is not None:
                    raise FootlabError(f"lab worker {c.index} exited with status {proc.returncode} at start")
                if time.monotonic() > end:
                    raise FootlabError(f"lab worker {c.index} did not start within {timeout:g} s")
                time.sleep(0.1)

    def _watch(self) -> None:
        started = [time.monotonic()] * len(self.configs)
        backoff = [0.0] * len(self.configs)
        while not self._stop.wait(0.25):
            for i, proc in enumerate(self.procs):
                if proc is None or proc.poll() is None or self._stop.is_set():
                    continue
                log.warning(
                    "lab worker %d (pid %d) exited with status %s; restarting it",
                    i,
                    proc.pid,
                    proc.returncode,
                )
                # A worker that keeps dying right after its start is retried ever more slowly.
                ran = time.monotonic() - started[i]
                backoff[i] = 0.0 if ran > 30.0 else min(30.0, max(0.5, 2 * backoff[i]))
                if self._stop.wait(backoff[i]):
                    return
                self.restarts[i] += 1
                self._spawn(i)
                started[i] = time.monotonic()

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        with self._lock:
            procs = [p for p in self.procs if p is not None]
        for p in procs:
            if p.poll() is None:
                p.terminate()
        end = time.monotonic() + timeout
        for p in procs:
            try:
                p.wait(max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for _, held in self._held:
            if held is not None:
                held.close()


if __name__ == "__main__":
    sys.exit(main())
