"""Load on a running footlab server over loopback: concurrent POST /api/design clients.

    python benchmarks/load.py [--url http://127.0.0.1:PORT] [--clients 32] [--seconds 20]

Without --url it starts `footlab serve` on a free loopback port itself and stops it after.
Prints throughput, p50/p99 latency and errors (goal: zero errors, p99 < 50 ms at 32 clients).
Request loops are bounded in time and stop by themselves; only loopback is ever contacted.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import socket
import statistics
import subprocess
import sys
import time

import httpx

BODIES = [
    {"case": "coupled"},
    {"case": "sum", "Q_diag": [1, 1, 10]},
    {"case": "coupled", "Q_diag": [1, 1, 5, 5], "params": {"ts": 0.002}},
    {"case": "difference"},
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def server(url: str | None):
    if url:
        yield url
        return
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "serve", "--host", "127.0.0.1", "--port", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(f"{url}/healthz", timeout=1).status_code == 200:
                    break
            time.sleep(0.2)
        else:
            raise SystemExit("server did not start within 30 s")
        yield url
    finally:
        proc.terminate()
        proc.wait(timeout=10)


async def client(
    http: httpx.AsyncClient, url: str, stop: float, lat: list, app_ms: list, errors: list, k: int
) -> None:
    i = k
    while time.monotonic() < stop:
        body = BODIES[i % len(BODIES)]
        i += 1
        t = time.perf_counter()
        try:
            r = await http.post(f"{url}/api/design", json=body)
            ok = r.status_code == 200
            app_ms.append(float(r.headers.get("server-timing", "dur=nan").split("dur=")[1]))
        except httpx.HTTPError as e:
            ok, r = False, e
        lat.append(time.perf_counter() - t)
        if not ok:
            errors.append(str(getattr(r, "status_code", r)))


async def drive(url: str, clients: int, seconds: float) -> tuple[list, list, list, float]:
    lat: list[float] = []
    app_ms: list[float] = []
    errors: list[str] = []
    limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)
    async with httpx.AsyncClient(limits=limits, timeout=10) as http:
        await http.post(f"{url}/api/design", json=BODIES[0])  # warm-up
        t0 = time.monotonic()
        await asyncio.gather(
            *(client(http, url, t0 + seconds, lat, app_ms, errors, k) for k in range(clients))
        )
        return lat, app_ms, errors, time.monotonic() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--url", help="a running server (default: start one on loopback)")
    ap.add_argument("--clients", type=int, default=32)
    ap.add_argument("--seconds", type=float, default=20.0)
    a = ap.parse_args()
    if a.url and not a.url.startswith(("http://127.", "http://localhost", "http://[::1]")):
        raise SystemExit("load is only ever sent to loopback addresses")
    with server(a.url) as url:
        lat, app_ms, errors, wall = asyncio.run(drive(url, a.clients, a.seconds))
    lat_ms = sorted(x * 1e3 for x in lat)
    p99 = lat_ms[min(len(lat_ms) - 1, int(0.99 * len(lat_ms)))]
    print(f"POST /api/design, {a.clients} concurrent clients, {wall:.1f} s on {url}")
    print(f"  requests   : {len(lat)}  ({len(lat) / wall:,.0f} req/s)")
    print(f"  latency    : p50 {statistics.median(lat_ms):.1f} ms, p99 {p99:.1f} ms  (goal p99 < 50 ms)")
    app_ms.sort()
    print(
        f"  in the app : p50 {statistics.median(app_ms):.2f} ms, p99 {app_ms[int(0.99 * (len(app_ms) - 1))]:.2f} ms (Server-Timing)"
    )
    print(f"  errors     : {len(errors)}" + (f"  e.g. {errors[:3]}" if errors else "") + "  (goal 0)")


if __name__ == "__main__":
    main()
