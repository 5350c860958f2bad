"""Every input of the reliability issue, replayed against one ``footlab serve``.

Starts ``footlab serve`` (``--max-sessions 4``, its default workers unless told) in a fresh
working directory and sends each input that once stalled, crashed or leaked, one after the
other, while a process of its own asks ``/healthz`` every 50 ms. It prints, per input, what the server
answered and how long it took, then the totals the issue's goals are about: 5xx responses,
``/healthz`` latency (p50, p99, max) while the inputs ran, the growth of the server's log,
files left in its working directory, the processes' resident memory and descriptors before
and after, and whether the server still answers normally (Eq. 9's gains, a lab session)
afterwards. Exits 1 on any 5xx, a dead server or a failed final check.

    python benchmarks/attack.py [--api-workers N] [--lab-workers N]
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import msgspec
import sessions  # the headless tab's helpers and the server's process figures
import websockets

HEALTH_EVERY = 0.05  # s between two /healthz probes
results: list[tuple[str, str, float]] = []  # (input, what the server did, seconds)
fives: list[str] = []  # every 5xx seen
PROBES: list[tuple[float, float]] = []  # (time.monotonic() at the answer, /healthz latency ms)


def note(what: str, did: str, seconds: float) -> None:
    now = time.monotonic()
    during = [ms for t, ms in PROBES if now - seconds <= t <= now]
    worst = f"{max(during):6.0f}" if during else "     -"
    results.append((what, did, seconds))
    print(f"  {what:<56} {did:<42} {seconds:6.2f} s {worst} ms", flush=True)


def codes(rs: list[httpx.Response], what: str) -> str:
    for r in rs:
        if r.status_code >= 500:
            fives.append(f"{what}: {r.status_code} {r.text[:120]!r}")
    got: dict[int, int] = {}
    for r in rs:
        got[r.status_code] = got.get(r.status_code, 0) + 1
    return ", ".join(f"{n} x {c}" for c, n in sorted(got.items()))


PROBE = """
import sys, time, httpx
base, every = sys.argv[1], float(sys.argv[2])
with httpx.Client(base_url=base, timeout=10) as c:
    while True:
        t = time.monotonic()
        try:
            ok = c.get("/healthz").status_code == 200
        except httpx.HTTPError:
            ok = False
        print(time.monotonic(), (time.monotonic() - t) if ok else 10.0, int(ok), flush=True)
        time.sleep(every)
"""


class Health(threading.Thread):
    """Asks /healthz every HEALTH_EVERY s from a process of its own (in this one, the GIL it
    shares with the inputs' client would be part of the latency); keeps each latency (a
    failure counts as 10 s)."""

    def __init__(self, base: str) -> None:
        super().__init__(daemon=True)
        self.base, self.times, self.failures = base, [], 0
        self.proc = subprocess.Popen(
            [sys.executable, "-c", PROBE, base, str(HEALTH_EVERY)], stdout=subprocess.PIPE, text=True
        )

    def run(self) -> None:
        for line in self.proc.stdout:
            at, latency, ok = line.split()
            self.times.append(float(latency))
            PROBES.append((float(at), float(latency) * 1e3))
            self.failures += ok == "0"

    def finish(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=10)
        self.join()


def processes(base: str, api_pid: int) -> list[int]:
    return [api_pid, *sessions.worker_pids(base)]


def fds(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


async def ws_close(
    url: str, proto: str, send: list[bytes] = (), headers: dict | None = None, wait: float = 15
):
    """Open the lab's WebSocket, send ``send`` after the hello, return the close code (or
    the HTTP status that refused the handshake) and the seconds it took."""
    t = time.perf_counter()
    try:
        async with websockets.connect(
            url, subprotocols=[proto], additional_headers=headers or {}, max_size=None, open_timeout=15
        ) as ws:
            await ws.send(sessions.HELLO)
            for m in send:
                await ws.send(m)
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(wait):
                    async for _ in ws:
                        pass
            if ws.close_code is None:
                return f"session open after {wait:g} s", time.perf_counter() - t
            return f"closed by the server: {ws.close_code}", time.perf_counter() - t
    except websockets.ConnectionClosed as e:
        return f"closed by the server: {e.rcvd.code if e.rcvd else None}", time.perf_counter() - t
    except websockets.InvalidStatus as e:
        code = e.response.status_code
        if code >= 500:
            fives.append(f"WebSocket handshake {code}")
        return f"HTTP {code}", time.perf_counter() - t
    except (OSError, websockets.WebSocketException) as e:
        return f"{type(e).__name__}", time.perf_counter() - t


async def widget(url: str, proto: str, label: str) -> str:
    """The uuid of the lab GUI widget labelled ``label`` (from a session's first messages)."""
    async with websockets.connect(url, subprotocols=[proto], max_size=None) as ws:
        await ws.send(sessions.HELLO)
        async for m in ws:
            if isinstance(m, bytes):
                for msg in sessions.window_messages(m):
                    if (msg.get("props") or {}).get("label") == label:
                        return msg["uuid"]
    raise RuntimeError(f"no widget {label!r}")


def update(uuid: str, value) -> bytes:
    return msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}})


async def attacks(base: str, proto: str) -> None:
    ws_url = base.replace("http://", "ws://") + "/lab"
    host, port = base.removeprefix("http://").split(":")
    async with httpx.AsyncClient(base_url=base, timeout=60) as c:
        # -- stalls -------------------------------------------------------------------------
        t = time.perf_counter()
        first = await c.get("/api/reproduce")
        pages = await asyncio.gather(*(c.get("/reproduction/") for _ in range(45)))
        note(
            "GET /api/reproduce + 45 x GET /reproduction/",
            codes([first, *pages], "reproduce"),
            time.perf_counter() - t,
        )

        pushes = [{"t": i * 0.002, "duration": 0.001, "force": 1} for i in range(25_000)]
        body = {"engine": "linear", "duration": 200, "pushes": pushes}
        t = time.perf_counter()
        rs = await asyncio.gather(*(c.post("/api/simulate", json=body) for _ in range(3)))
        note(
            "3 x /api/simulate, 200 s with 25,000 pushes (989 KB)",
            codes(rs, "pushes"),
            time.perf_counter() - t,
        )

        # -- descriptors: half-open requests, silent WebSockets -----------------------------
        t = time.perf_counter()
        socks = []
        for _ in range(200):
            s = socket.create_connection((host, int(port)))
            s.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n")  # never finished
            socks.append(s)
        silent = [await websockets.connect(ws_url, subprotocols=[proto]) for _ in range(50)]
        await asyncio.sleep(12)
        closed = sum(1 for s in socks if _closed(s))
        quiet = sum(1 for w in silent if w.close_code is not None)
        for s in socks:
            s.close()
        for w in silent:
            await w.close()
        note(
            "200 half-open requests, 50 silent WebSockets, 12 s",
            f"{closed}/200 and {quiet}/50 closed",
            time.perf_counter() - t,
        )

        # -- 5xx and errors -------------------------------------------------------------------
        t = time.perf_counter()
        bad = [f"/lab/a%{c:02x}b" for c in [*range(0x00, 0x20), 0x7F] if c != 0x0A]
        rs = [await c.get(p) for p in bad]
        note(
            "GET /lab/a%00b ... a%1fb, a%7fb (32 paths)",
            codes(rs, "control characters"),
            time.perf_counter() - t,
        )

        async def page() -> httpx.Response:  # read as sent (gzip): inflating 200 pages here
            async with c.stream("GET", "/lab/") as r:  # would take the server's cores
                async for _ in r.aiter_raw():
                    pass
                return r

        t = time.perf_counter()
        rs = await asyncio.gather(*(page() for _ in range(200)))
        note("200 concurrent GET /lab/", codes(rs, "lab pages"), time.perf_counter() - t)

        q = await widget(ws_url, proto, "log10 Q θ")
        for value in (1e308, 9223372036854775807, float("nan"), "x" * 1000):
            got, dt = await ws_close(ws_url, proto, [update(q, value)], wait=1.5)
            note(f"log10 Q slider = {str(value)[:20]!r}", got, dt)

        t = time.perf_counter()
        rs = [
            await c.post("/api/design", json={"params": {"inertia": 1e-310}}),
            await c.post("/api/design", json={"params": {"ml": 1e308}}),
            await c.post("/api/design", json={"Q": [[1e308] * 4] * 4}),
        ]
        note(
            "/api/design with inertia 1e-310, ml 1e308, Q 1e308",
            codes(rs, "extreme design"),
            time.perf_counter() - t,
        )

        t = time.perf_counter()
        hello = (
            b"GET /lab HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
            b"Sec-WebSocket-Protocol: viser-v1\xc3\xa9\r\n\r\n"
        )
        with socket.create_connection((host, int(port)), timeout=10) as s:
            s.sendall(hello)
            status = s.recv(200).split(b"\r\n", 1)[0].decode("latin-1")
        if " 5" in status[:13]:
            fives.append(f"non-ASCII header: {status}")
        note(
            "Sec-WebSocket-Protocol with a non-ASCII character",
            status or "no answer",
            time.perf_counter() - t,
        )

        # -- log flooding ---------------------------------------------------------------------
        case = await widget(ws_url, proto, "Controller case")
        got, dt = await ws_close(ws_url, proto, [update(q, "x" * (10 << 20))] * 3, wait=2)
        note("3 x a 10 MiB string as a slider value", got, dt)
        got, dt = await ws_close(ws_url, proto, [update(case, "y" * 60_000)], wait=1.5)
        note("an unknown case of 60,000 characters", got, dt)
        custom = await widget(ws_url, proto, "Custom K (8 numbers)")
        use = await widget(ws_url, proto, "Use custom K")
        got, dt = await ws_close(
            ws_url, proto, [update(custom, "-1e4 0 0 0 -1e4 0 0 0"), update(use, True)], wait=6
        )
        note("a diverging custom K, watched for 6 s", got, dt)

        # -- policy -----------------------------------------------------------------------------
        got, dt = await ws_close(ws_url, proto, headers={"Origin": "http://evil.example"}, wait=1)
        note("lab WebSocket with Origin: http://evil.example", got, dt)
        for _ in range(100):  # the earlier tabs' sessions end first
            if not (await c.get("/api/lab/sessions")).json()["count"]:
                break
            await asyncio.sleep(0.1)
        t = time.perf_counter()
        many = await asyncio.gather(*(ws_close(ws_url, proto, wait=3) for _ in range(8)))
        tally: dict[str, int] = {}
        for g, _ in many:
            tally[g] = tally.get(g, 0) + 1
        note(
            "8 simultaneous tabs on --max-sessions 4",
            ", ".join(f"{n} x {g}" for g, n in tally.items()),
            time.perf_counter() - t,
        )


def _closed(s: socket.socket) -> bool:
    s.settimeout(0.5)
    try:
        return s.recv(1) == b""  # the server closed it (or answered: then it is not open either)
    except TimeoutError:
        return False
    except OSError:
        return True


def main() -> int:
    import argparse

    import viser

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--api-workers", type=int, help="footlab serve --api-workers (default: its default)")
    ap.add_argument("--lab-workers", type=int, help="footlab serve --lab-workers (default: its default)")
    args = ap.parse_args()
    proto = f"viser-v{viser.__version__}"
    work = Path(tempfile.mkdtemp(prefix="footlab-attack-"))
    port = sessions.free_port()
    log = work / "server.log"
    env = {**os.environ, "FOOTLAB_REPORT_DIR": str(work / "reproduction")}
    cmd = [*sessions.SERVE, "--port", str(port)]
    cmd += ["--max-sessions", "4"]
    for flag, n in (("--api-workers", args.api_workers), ("--lab-workers", args.lab_workers)):
        cmd += [flag, str(n)] if n else []
    with log.open("wb") as sink:
        proc = subprocess.Popen(cmd, cwd=work, env=env, stdout=sink, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    try:
        for _ in range(600):
            with contextlib.suppress(OSError):
                sessions.get(base + "/api/lab/sessions")
                break
            time.sleep(0.1)
        time.sleep(2)
        pids = processes(base, proc.pid)
        before = {p: (sessions.rss_mib(p), fds(p)) for p in pids}
        log0 = log.stat().st_size
        health = Health(base)
        health.start()
        print(f"footlab serve on {base} (cwd {work})\n")
        print(f"  {'input':<56} {'what the server did':<42} {'took':>8} {'/healthz max':>12}")
        asyncio.run(attacks(base, proto))
        health.finish()
        time.sleep(6)  # sessions closed, fds given back
        after = {p: (sessions.rss_mib(p), fds(p)) for p in processes(base, proc.pid) if p in before}
        ms = sorted(t * 1e3 for t in health.times)
        p99 = ms[min(len(ms) - 1, int(0.99 * len(ms)))]
        print(f"\n5xx responses: {len(fives)}" + "".join(f"\n  {f}" for f in fives))
        print(
            f"/healthz while the inputs ran: {len(ms)} probes, p50 {statistics.median(ms):.1f} ms, "
            f"p99 {p99:.1f} ms, max {ms[-1]:.1f} ms, {health.failures} failed"
        )
        print(f"server log: +{(log.stat().st_size - log0) / 1024:.1f} KiB over the inputs")
        left = sorted(p.name for p in work.iterdir() if p.name not in ("server.log", "reproduction"))
        print(f"files left in the working directory: {left or 'none'}")
        for p, (r0, f0) in before.items():
            if p in after:
                r1, f1 = after[p]
                print(f"  pid {p}: RSS {r0:.0f} -> {r1:.0f} MiB, descriptors {f0} -> {f1}")
        d = httpx.post(base + "/api/design", json={"case": "coupled"}, timeout=30).json()
        p_gain = d["structure"]["P"]
        opened, _ = asyncio.run(ws_close(base.replace("http://", "ws://") + "/lab", proto, wait=2))
        ok = abs(p_gain - 468.48) < 0.01 and opened.startswith("session open")
        print(f"afterwards: POST /api/design P = {p_gain:.2f} (Eq. 9: 468.48); a lab tab: {opened}")
        alive = proc.poll() is None
        return 0 if alive and not fives and ok and health.failures == 0 else 1
    finally:
        proc.terminate()
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(20)


if __name__ == "__main__":
    sys.exit(main())
