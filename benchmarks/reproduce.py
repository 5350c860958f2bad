"""Latency of the other routes while the server makes the report in the background.

    python benchmarks/reproduce.py [--clients 8] [--idle 5]

Starts a server (uvicorn, the app without the lab) on a free loopback port with an empty
report directory; measures GET /healthz, /api/cases and /reproduction/ from ``--clients``
concurrent clients for ``--idle`` s (the baseline), then while the first GET /api/reproduce
has the report made (``footlab reproduce`` in a child process), until it answers 200.
Prints p50 / p99 / max per route and phase, and the ratio of the p99s. Goal (issue 14):
every route under 100 ms while the report is made.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time

import httpx

ROUTES = ("/healthz", "/api/cases", "/reproduction/")
SERVER = (
    "import sys, uvicorn; from footlab.server.app import create_app; from footlab.server.labcluster import LabConfig; "
    "uvicorn.run(create_app(lab=LabConfig(enabled=False)), host='127.0.0.1', port=int(sys.argv[1]), "
    "log_level='warning')"
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sample(url: str, clients: int, until, routes=ROUTES) -> dict[str, list[float]]:
    """Latencies (s) per route from ``clients`` threads, each cycling through ``routes``, until ``until()``."""
    out: dict[str, list[float]] = {r: [] for r in ROUTES}
    lock = threading.Lock()

    def client(k: int) -> None:
        with httpx.Client(base_url=url, timeout=60) as c:
            i = k
            while not until():
                route = routes[i % len(routes)]
                t0 = time.perf_counter()
                c.get(route)
                dt = time.perf_counter() - t0
                with lock:
                    out[route].append(dt)
                i += 1
                time.sleep(0.01)

    threads = [threading.Thread(target=client, args=(k,)) for k in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return out


def stats(ts: list[float]) -> tuple[float, float, float]:
    ts = sorted(ts)
    return statistics.median(ts), ts[min(len(ts) - 1, int(0.99 * len(ts)))], ts[-1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, default=8)
    ap.add_argument("--idle", type=float, default=5.0, help="s of baseline before the report starts")
    args = ap.parse_args()
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as out:
        env = {**os.environ, "FOOTLAB_REPORT_DIR": out}
        server = subprocess.Popen([sys.executable, "-c", SERVER, str(port)], env=env)
        try:
            for _ in range(300):
                try:
                    httpx.get(url + "/healthz", timeout=1)
                    break
                except httpx.TransportError:
                    time.sleep(0.1)
            # /reproduction/ would start the report: the baseline leaves it out.
            end = time.monotonic() + args.idle
            idle = sample(url, args.clients, lambda: time.monotonic() > end, ROUTES[:2])
            t0 = time.monotonic()
            first = httpx.get(url + "/api/reproduce", timeout=60)
            first_s = time.monotonic() - t0
            ready = threading.Event()

            def poll() -> None:
                while httpx.get(url + "/api/reproduce", timeout=60).status_code == 202:
                    time.sleep(0.5)
                ready.set()

            threading.Thread(target=poll, daemon=True).start()
            busy = sample(url, args.clients, ready.is_set)
            made_s = time.monotonic() - t0
        finally:
            server.terminate()
            server.wait(10)
    print(
        f"first GET /api/reproduce: {first.status_code} in {first_s * 1e3:.0f} ms; report made in {made_s:.1f} s"
    )
    print(f"{'route':16} {'phase':7} {'n':>6} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8}")
    for route in ROUTES:
        for phase, data in (("idle", idle), ("making", busy)):
            if data[route]:
                p50, p99, mx = stats(data[route])
                print(
                    f"{route:16} {phase:7} {len(data[route]):6d} {p50 * 1e3:8.1f} {p99 * 1e3:8.1f} {mx * 1e3:8.1f}"
                )
        if idle[route] and busy[route]:
            print(f"{'':16} p99 while making / idle: {stats(busy[route])[1] / stats(idle[route])[1]:.2f}")


if __name__ == "__main__":
    main()
