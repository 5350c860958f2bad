"""``footlab serve``'s HTTP server as an attacker meets it: half-sent requests time out,
connections beyond the limit get a clean 503 instead of exhausting file descriptors, a
malformed WebSocket handshake is a 400 instead of a dropped connection and a traceback, and
a flood of one log message is summarised instead of written each time."""

from __future__ import annotations

import logging
import resource
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from live_server import free_port, live_server

import footlab.server.serve as serve
from footlab.server.app import create_app
from footlab.server.labcluster import LabConfig


def raw(port: int, data: bytes, wait: float = 5.0) -> bytes:
    """What the server answers to ``data`` on a fresh connection, until it closes or ``wait`` s."""
    with socket.create_connection(("127.0.0.1", port), timeout=wait) as s:
        s.sendall(data)
        out = b""
        try:
            while chunk := s.recv(65536):
                out += chunk
        except TimeoutError:
            pass
        return out


@pytest.fixture()
def hardened(monkeypatch):
    monkeypatch.setattr(serve, "REQUEST_TIMEOUT", 1.0)
    app = create_app(lab=LabConfig(enabled=False))
    opts = {**serve.uvicorn_options(serve.ServeSettings()), "limit_concurrency": 20}
    for k in ("host", "port"):
        opts.pop(k)
    with live_server(app, **opts) as base:
        yield base, int(base.rsplit(":", 1)[1])


def test_a_half_sent_request_is_closed_after_the_request_timeout(hardened):
    base, port = hardened
    t = time.monotonic()
    got = raw(port, b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Slow: ", wait=10)
    assert got == b"" and 0.9 < time.monotonic() - t < 5, "closed without an answer, after ~1 s"
    with httpx.Client() as c:  # whole requests on a kept-alive connection are not affected
        assert [c.get(base + "/healthz").status_code for _ in range(3)] == [200, 200, 200]


def test_connections_beyond_the_limit_get_a_503_and_the_server_recovers(hardened):
    base, port = hardened
    idle = [socket.create_connection(("127.0.0.1", port)) for _ in range(25)]
    try:
        time.sleep(0.2)
        got = raw(port, b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        assert got.startswith(b"HTTP/1.1 503") and b"connection limit" in got, got[:200]
    finally:
        for s in idle:
            s.close()
    time.sleep(0.3)
    assert httpx.get(base + "/healthz").status_code == 200


def test_a_non_ascii_websocket_header_is_a_400(hardened, caplog):
    _, port = hardened
    hello = (
        b"GET /lab HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
        b"Sec-WebSocket-Protocol: viser-v1\xc3\xa9\r\n\r\n"
    )
    with caplog.at_level(logging.ERROR):
        got = raw(port, hello)
    assert got.startswith(b"HTTP/1.1 400") and b"not ASCII" in got, got[:200]
    assert not [r for r in caplog.records if "Fatal error" in r.getMessage()]


def test_a_flood_of_one_message_is_summarised():
    log = logging.getLogger("footlab.test.flood")
    records: list[logging.LogRecord] = []
    handler = logging.Handler()
    handler.emit = records.append
    handler.addFilter(serve.Repeats())
    log.addHandler(handler)
    log.propagate = False
    try:
        for i in range(10_000):
            log.warning("socket.accept() out of system resource: %s", i)
        assert len(records) == serve.LOG_BURST
        first = serve.Repeats()
        t0 = time.monotonic()
        rec = logging.LogRecord("x", logging.WARNING, "", 0, "same", (), None)
        for _ in range(50):
            first.filter(rec)
        first._seen[("x", "same")][0] = t0 - serve.LOG_WINDOW - 1  # the window is over
        assert first.filter(rec) and "30 more like it" in rec.msg
    finally:
        log.removeHandler(handler)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="file-descriptor limits as on Linux")
def test_out_of_descriptors_the_server_answers_503_and_the_log_stays_small(tmp_path):
    """The issue's probe: under `ulimit -n 200`, 195 half-sent requests. Before: /healthz
    timed out and asyncio logged 'Too many open files' 194,372 times in 25 s."""
    port = free_port()
    log = tmp_path / "serve.log"

    def limit():
        resource.setrlimit(resource.RLIMIT_NOFILE, (200, 200))

    cmd = [sys.executable, "-m", "footlab.server.cli", "serve", "--port", str(port)]
    cmd += ["--lab-workers", "1", "--api-workers", "1", "--max-sessions", "2"]
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, preexec_fn=limit, cwd=tmp_path)
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end:
            try:
                if httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.2)
        else:
            pytest.fail(f"footlab serve did not start: {log.read_text()[-2000:]}")
        held = []
        for _ in range(195):
            s = socket.socket()
            s.connect(("127.0.0.1", port))
            s.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n")
            held.append(s)
        codes = []
        for _ in range(5):
            try:
                codes.append(httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=3).status_code)
            except httpx.HTTPError as e:
                codes.append(type(e).__name__)
            time.sleep(0.5)
        print("probes while 195 half-sent requests are held:", codes)
        assert set(codes) <= {200, 503}, f"every probe answered (200 or a clean 503): {codes}"
        for s in held:
            s.close()
        time.sleep(1.0)
        assert httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=3).status_code == 200
        size = log.stat().st_size
        assert size < 200_000, f"the log grew to {size} bytes"
        assert list(Path(tmp_path).iterdir()) == [log], "nothing else written to the working directory"
    finally:
        proc.terminate()
        proc.wait(20)
