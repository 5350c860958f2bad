"""deploy/nginx.conf for real: nginx in front of two `footlab serve` replicas on loopback.

Skipped (with the reason) where nginx is not installed; .ci/run installs Debian's nginx.
Clients come from different loopback addresses (127.0.0.0/8 is all this machine), so the
sticky-by-address upstream spreads them over both replicas while each stays on one.
"""

from __future__ import annotations

import contextlib
import shutil
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from live_server import free_port

ROOT = Path(__file__).resolve().parent.parent
NGINX = shutil.which("nginx") or next((p for p in ("/usr/sbin/nginx",) if Path(p).exists()), None)
pytestmark = pytest.mark.skipif(NGINX is None, reason="nginx is not installed (apt-get install nginx-light)")


STACK_PORTS: list[int] = []  # the replicas' own ports, for asking each how many sessions it holds


SERVE = [sys.executable, "-m", "footlab.server.cli", "serve", "--host", "127.0.0.1"]


def wait_http(url: str, timeout: float = 90.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with contextlib.suppress(httpx.HTTPError):
            if httpx.get(url, timeout=1).status_code == 200:
                return
        time.sleep(0.2)
    raise AssertionError(f"{url} did not answer within {timeout} s")


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    prefix = tmp_path_factory.mktemp("nginx")
    (prefix / "tmp").mkdir()
    ports = [free_port() for _ in range(3)]
    STACK_PORTS[:] = ports[1:]
    logs = [prefix / f"replica{i}.log" for i in (1, 2)]
    sinks = [log.open("w") for log in logs]
    replicas = [
        subprocess.Popen(
            # one lab and one API process per replica: the replicas are what this test spreads over
            [*SERVE, "--port", str(p), "--lab-workers", "1", "--api-workers", "1"],
            stdout=sink,
            stderr=subprocess.STDOUT,
        )
        for p, sink in zip(ports[1:], sinks, strict=True)
    ]
    conf = (ROOT / "deploy" / "nginx.conf").read_text()
    conf = conf.replace("@PREFIX@", str(prefix)).replace("@LISTEN@", f"127.0.0.1:{ports[0]}")
    conf = conf.replace("@REPLICAS@", " ".join(f"server 127.0.0.1:{p};" for p in ports[1:]))
    (prefix / "nginx.conf").write_text(conf)
    nginx = subprocess.Popen(
        [NGINX, "-p", str(prefix), "-c", str(prefix / "nginx.conf"), "-g", "daemon off;"]
    )
    try:
        for p in ports[1:]:
            wait_http(f"http://127.0.0.1:{p}/healthz")
        wait_http(f"http://127.0.0.1:{ports[0]}/healthz")
        yield f"http://127.0.0.1:{ports[0]}", logs
    finally:
        nginx.terminate()
        for r in replicas:
            r.terminate()
        for proc in (nginx, *replicas):
            proc.wait(timeout=10)
        for sink in sinks:
            sink.close()


def served(log: Path) -> int:
    return log.read_text().count('"POST /api/design HTTP/1.1" 200')


def test_rest_through_nginx_is_sticky_and_uses_both_replicas(stack):
    url, logs = stack
    per_client = {}
    for k in range(2, 12):  # ten clients, 127.0.0.2 .. 127.0.0.11
        transport = httpx.HTTPTransport(local_address=f"127.0.0.{k}")
        with httpx.Client(transport=transport, timeout=10) as c:
            before = [served(log) for log in logs]
            for _ in range(3):
                r = c.post(f"{url}/api/design", json={"case": "coupled"})
                assert r.status_code == 200 and round(r.json()["K"][0][0]) == 468
            time.sleep(0.2)  # let the replicas flush their access logs
            after = [served(log) for log in logs]
        per_client[k] = [a - b for a, b in zip(after, before, strict=True)]
    assert all(sorted(d) == [0, 3] for d in per_client.values()), (
        f"a client moved between replicas: {per_client}"
    )
    used = {d.index(3) for d in per_client.values()}
    assert used == {0, 1}, f"only replica(s) {used} served ten clients: {per_client}"


def test_limits_and_errors_pass_through_nginx(stack):
    url, _ = stack
    assert httpx.post(f"{url}/api/design", json={"Q": [[1]]}).status_code == 422
    r = httpx.post(
        f"{url}/api/design", content=b"x" * (2 << 20), headers={"content-type": "application/json"}
    )
    assert r.status_code == 413


def test_lab_websockets_through_nginx_stick_to_one_replica_each(stack):
    # The WebSocket upgrade (with viser's subprotocol) passes through nginx, and clients'
    # lab sessions are spread over both replicas by their addresses.
    import asyncio

    import viser
    import websockets
    from lab_client import hello

    url, _ = stack
    replicas = list(STACK_PORTS)
    proto = f"viser-v{viser.__version__}"

    async def open_lab(k: int):
        ws = await websockets.connect(
            url.replace("http://", "ws://") + "/lab",
            subprotocols=[proto],
            max_size=None,
            max_queue=None,
            local_addr=(f"127.0.0.{k}", 0),
        )
        await ws.send(hello())
        await asyncio.wait_for(ws.recv(), 15)  # the scene starts to arrive: a session is live
        return ws

    async def scenario():
        # Which address lands where depends on the replicas' (free, so random) ports in the
        # consistent-hash ring: six fixed addresses all hashed to one replica in ~3% of runs.
        # So open sessions from new addresses until both replicas hold some (12 at most).
        socks, counts = [], [0] * len(replicas)
        try:
            for k in range(2, 14):
                socks.append(await open_lab(k))
                if len(socks) >= 6:
                    counts = await asyncio.to_thread(_session_counts, replicas, len(socks))
                    if min(counts) >= 1:
                        break
        finally:
            for ws in socks:
                await ws.close()
        return len(socks), counts

    opened, counts = asyncio.run(scenario())
    assert sum(counts) == opened and min(counts) >= 1, f"lab sessions per replica: {counts}"


def _session_counts(ports: list[int], want: int, timeout: float = 10.0) -> list[int]:
    deadline = time.monotonic() + timeout
    while True:
        counts = [
            httpx.get(f"http://127.0.0.1:{p}/api/lab/sessions", timeout=2).json()["count"] for p in ports
        ]
        if sum(counts) == want or time.monotonic() > deadline:
            return counts
        time.sleep(0.2)
