"""Load on a running footlab server over loopback: concurrent POST /api/design clients,
then N concurrent live lab sessions.

    python benchmarks/load.py [--url http://127.0.0.1:PORT] [--clients 32] [--seconds 20]
                              [--mode both|varied|distinct] [--runs 1] [--server-pid PID]
                              [--sessions 16,20,24,28]

Without --url it starts `footlab serve` on a free loopback port itself and stops it after.
Each client is closed loop: one keep-alive HTTP/1.1 connection, the next request sent when the
previous answer has arrived. Two kinds of bodies, each run for --seconds:

- varied: the four bodies of BODIES, cycled (the figures the README has always quoted);
- distinct: every request has its own random Q_diag (and so its own gains), so no cache in
  the server could fake the result.

Prints per mode throughput, p50/p99 latency as the client sees it and in the app (the
Server-Timing header), errors (non-200 answers and socket errors) and who used the cores:
this generator (time.process_time), the server process (/proc/<pid>/stat) and the whole
machine (/proc/stat, with the time the hypervisor stole). Goal: zero errors, p99 < 50 ms at
32 clients.

The generator is lean on purpose, since it shares the machine's cores with the server: raw
asyncio streams, request bytes built without json, responses parsed only as far as the status
line, Content-Length and Server-Timing. Request loops are bounded in time and stop by
themselves; only loopback is ever contacted.

The peer (on by default, --no-peer skips it): benchmarks/peer.py, a plain FastAPI app calling
control.dlqr per request (what a user would write instead), started here under uvicorn on
another free loopback port with one BLAS thread (its LAPACK calls are on 12 x 12 matrices;
more threads only spin) and driven by the same generator with the same bodies, each of
its runs right after footlab's run of the same mode. The ratio of throughputs is printed
per mode (goal >= 5x, issue 13), and the ratio of server CPU per request, which holds
better when other jobs take cores (footlab's event loop is one thread; the peer's dlqr calls
spread over its thread pool and get a larger share of a contended machine).

Then, for each count in --sessions, it opens that many headless lab tabs (real WebSocket
clients of the viser protocol through /lab, from benchmarks/sessions.py), and prints how
many sessions ran in real time (real-time factor >= 0.97, scenes >= 30 Hz) and the count at
which the live sims drop below real time: the first count where a session lags at the end of
the window or the median session lags over it (goal: >= 20 on 2 cores). --sessions "" skips it.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import random
import statistics
import subprocess
import sys
import time
import urllib.request
from dataclasses import dataclass, field
from urllib.parse import urlsplit

# benchmarks/sessions.py: lab tabs, free_port, cpu_seconds. It drops this folder from
# sys.path, so benchmarks/mujoco.py cannot shadow the mujoco package.
import sessions

BODIES = [
    {"case": "coupled"},
    {"case": "sum", "Q_diag": [1, 1, 10]},
    {"case": "coupled", "Q_diag": [1, 1, 5, 5], "params": {"ts": 0.002}},
    {"case": "difference"},
]
STATES = {"coupled": 4, "sum": 3, "difference": 3}  # length of each body's Q_diag (GET /api/cases)
TIMEOUT = 10.0  # s for one answer; longer is an error


def loopback(url: str) -> bool:
    host = urlsplit(url).hostname or ""
    return host in ("localhost", "::1") or host.startswith("127.")


CLK_TCK = os.sysconf("SC_CLK_TCK")


def wait_healthy(url: str, proc: subprocess.Popen, path: str = "/healthz") -> None:
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"the server at {url} exited with status {proc.returncode}")
        with contextlib.suppress(OSError):
            with urllib.request.urlopen(f"{url}{path}", timeout=1) as r:
                if r.status == 200:
                    return
        time.sleep(0.2)
    raise SystemExit(f"the server at {url} did not start within 30 s")


@contextlib.contextmanager
def peer():
    """Yield (url, pid) of benchmarks/peer.py under uvicorn on a free loopback port."""
    port = sessions.free_port()
    here = os.path.dirname(os.path.abspath(__file__))
    proc = subprocess.Popen(
        [sys.executable, "-m", "uvicorn", "--app-dir", here, "peer:app", "--host", "127.0.0.1"]
        + ["--port", str(port), "--log-level", "warning"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "OPENBLAS_NUM_THREADS": "1"},
    )
    url = f"http://127.0.0.1:{port}"
    try:
        wait_healthy(url, proc, "/openapi.json")
        yield url, proc.pid
    finally:
        proc.terminate()
        proc.wait(timeout=10)


@contextlib.contextmanager
def server(
    url: str | None, max_sessions: int, api_workers: int | None = None, lab_workers: int | None = None
):
    """Yield (url, pid or None): the given server, or one started here on a free loopback port
    (``footlab serve``'s defaults for its process counts unless given)."""
    if url:
        yield url, None
        return
    port = sessions.free_port()
    counts = [f"--{k}" for k, v in (("api-workers", api_workers), ("lab-workers", lab_workers)) if v]
    values = [str(v) for v in (api_workers, lab_workers) if v]
    proc = subprocess.Popen(
        [*sessions.SERVE, "--host", "127.0.0.1", "--port", str(port)]
        + ["--max-sessions", str(max(max_sessions, 2))]
        + [x for pair in zip(counts, values, strict=True) for x in pair],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        wait_healthy(url, proc)
        yield url, proc.pid
    finally:
        proc.terminate()
        proc.wait(timeout=10)


# --- who used the cores ---------------------------------------------------------------------


def listening_pid(port: int) -> int | None:
    """The pid of the process listening on loopback TCP ``port`` (Linux /proc; None if unseen)."""
    inodes = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with contextlib.suppress(OSError), open(table) as f:
            for line in f.readlines()[1:]:
                cols = line.split()
                if cols[3] == "0A" and int(cols[1].rsplit(":", 1)[1], 16) == port:  # 0A: LISTEN
                    inodes.add(f"socket:[{cols[9]}]")
    for pid in filter(str.isdigit, os.listdir("/proc")):
        with contextlib.suppress(OSError):
            for fd in os.listdir(f"/proc/{pid}/fd"):
                with contextlib.suppress(OSError):
                    if os.readlink(f"/proc/{pid}/fd/{fd}") in inodes:
                        return int(pid)
    return None


def process_cpu(pid: int | None) -> float:
    """CPU seconds (user + system, all threads) of ``pid`` and every process under it (footlab
    serve's API and lab workers) so far; nan if unknown."""
    if pid is None:
        return float("nan")
    parents: dict[int, int] = {}
    for p in filter(str.isdigit, os.listdir("/proc")):
        with contextlib.suppress(OSError, IndexError, ValueError):
            with open(f"/proc/{p}/stat") as f:
                parents[int(p)] = int(f.read().rsplit(")", 1)[1].split()[1])
    tree, grew = {pid}, True
    while grew:
        more = {p for p, pp in parents.items() if pp in tree} - tree
        tree |= more
        grew = bool(more)
    total = 0.0
    for p in tree:
        with contextlib.suppress(OSError):
            total += sessions.cpu_seconds(p)
    return total if pid in parents else float("nan")


def machine_cpu() -> tuple[float, float]:
    """(busy, stolen) CPU seconds of the whole machine so far, from /proc/stat."""
    with open("/proc/stat") as f:
        t = [int(x) for x in f.readline().split()[1:]]
    # user nice system idle iowait irq softirq steal guest guest_nice (guest is inside user)
    busy = t[0] + t[1] + t[2] + t[5] + t[6]
    return busy / CLK_TCK, t[7] / CLK_TCK


# --- requests -------------------------------------------------------------------------------


def request_bytes(host: str, body: bytes) -> bytes:
    return (
        f"POST /api/design HTTP/1.1\r\nHost: {host}\r\nContent-Type: application/json\r\n"
        f"Content-Length: {len(body)}\r\n\r\n"
    ).encode() + body


def varied_requests(host: str, k: int):
    """The BODIES, cycled, each pre-encoded once (client ``k`` starts at body k)."""
    encoded = [request_bytes(host, json.dumps(b, separators=(",", ":")).encode()) for b in BODIES]
    i = k
    while True:
        yield encoded[i % len(encoded)]
        i += 1


def distinct_requests(host: str, k: int):
    """Like BODIES, but every request with its own Q_diag, log-uniform in [0.1, 100] per entry."""
    rng = random.Random(k)
    i = k
    while True:
        b = BODIES[i % len(BODIES)]
        i += 1
        q = ",".join(repr(10 ** rng.uniform(-1.0, 2.0)) for _ in range(STATES[b["case"]]))
        params = ',"params":{"ts":0.002}' if "params" in b else ""
        yield request_bytes(host, f'{{"case":"{b["case"]}","Q_diag":[{q}]{params}}}'.encode())


MODES = {
    "varied": ("varied", "the 4 BODIES, cycled", varied_requests),
    "distinct": ("distinct", "random Q_diag per request", distinct_requests),
}


@dataclass
class Tally:
    lat: list[float] = field(default_factory=list)  # s, every request (errors included)
    app_ms: list[float] = field(default_factory=list)  # Server-Timing of the 200 answers
    errors: list[str] = field(default_factory=list)
    bodies: set[int] = field(default_factory=set)  # hashes of the bodies sent


async def exchange(reader, writer, req: bytes) -> tuple[int, bytes, bool]:
    """Send one request, read its answer: (status, lower-cased head, server closes)."""
    writer.write(req)
    head = (await reader.readuntil(b"\r\n\r\n")).lower()
    status = int(head[9:12])
    i = head.find(b"\r\ncontent-length:")
    if i >= 0:
        await reader.readexactly(int(head[i + 17 : head.index(b"\r\n", i + 2)]))
    elif b"\r\ntransfer-encoding: chunked" in head:
        while size := int((await reader.readuntil(b"\r\n")).split(b";")[0], 16):
            await reader.readexactly(size + 2)
        await reader.readuntil(b"\r\n")  # no trailers from uvicorn: the empty line
    else:
        raise ValueError("answer without Content-Length")
    return status, head, b"\r\nconnection: close" in head


def server_ms(head: bytes) -> float:
    i = head.find(b"app;dur=")
    return float(head[i + 8 : head.index(b"\r\n", i)]) if i >= 0 else float("nan")


async def client(host: str, port: int, requests, stop: float, tally: Tally | None) -> None:
    """Closed loop until ``stop`` (time.monotonic): one request in flight at a time."""
    reader = writer = None
    while time.monotonic() < stop:
        req = next(requests)
        t = time.perf_counter()
        broken = True  # the connection is unusable after a socket error or a timeout
        try:
            async with asyncio.timeout(TIMEOUT):
                if writer is None:
                    reader, writer = await asyncio.open_connection(host, port)
                status, head, closes = await exchange(reader, writer, req)
            error, broken = (None if status == 200 else f"HTTP {status}"), closes
        except TimeoutError:  # before OSError, of which it is a subclass
            error = f"no answer within {TIMEOUT:g} s"
        except (OSError, EOFError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, ValueError) as e:
            error = f"{type(e).__name__}: {e}"
        if tally is not None:  # None: warm-up, not recorded
            tally.lat.append(time.perf_counter() - t)
            tally.bodies.add(hash(req))
            if error:
                tally.errors.append(error)
            else:
                tally.app_ms.append(server_ms(head))
        if broken:
            if writer is not None:
                writer.close()
                reader = writer = None
            if error:
                await asyncio.sleep(0.01)  # no tight loop of failing reconnects
    if writer is not None:
        writer.close()
        with contextlib.suppress(OSError):
            await writer.wait_closed()


def pct(sorted_xs: list[float], q: float) -> float:
    """Nearest-rank percentile of a sorted list (nan if empty)."""
    if not sorted_xs:
        return float("nan")
    return sorted_xs[max(0, min(len(sorted_xs) - 1, int(q * len(sorted_xs) + 0.999999) - 1))]


async def drive(url: str, mode: str, clients: int, seconds: float, warmup: float, pid: int | None) -> dict:
    u = urlsplit(url)
    host, port = u.hostname, u.port or 80
    make = MODES[mode][2]
    streams = [make(f"{host}:{port}", k) for k in range(clients)]
    t0 = time.monotonic()
    await asyncio.gather(*(client(host, port, s, t0 + warmup, None) for s in streams))
    tally = Tally()
    cpu0, srv0, (busy0, steal0) = time.process_time(), process_cpu(pid), machine_cpu()
    t0 = time.monotonic()
    await asyncio.gather(*(client(host, port, s, t0 + seconds, tally) for s in streams))
    wall = time.monotonic() - t0
    cpu1, srv1, (busy1, steal1) = time.process_time(), process_cpu(pid), machine_cpu()
    lat_ms = sorted(x * 1e3 for x in tally.lat)
    app_ms = sorted(tally.app_ms)
    return {
        "mode": mode,
        "requests": len(lat_ms),
        "distinct_bodies": len(tally.bodies),
        "wall_s": wall,
        "rps": len(lat_ms) / wall,
        "p50_ms": pct(lat_ms, 0.50),
        "p99_ms": pct(lat_ms, 0.99),
        "max_ms": lat_ms[-1] if lat_ms else float("nan"),
        "app_p50_ms": pct(app_ms, 0.50),
        "app_p99_ms": pct(app_ms, 0.99),
        "errors": len(tally.errors),
        "error_examples": sorted(set(tally.errors))[:3],
        # CPU in cores (CPU seconds per second of the run)
        "cpu_generator": (cpu1 - cpu0) / wall,
        "cpu_server": (srv1 - srv0) / wall,
        "cpu_machine": (busy1 - busy0) / wall,
        "cpu_stolen": (steal1 - steal0) / wall,
        "server_cpu_ms_per_request": (srv1 - srv0) / max(len(lat_ms), 1) * 1e3,
    }


def report(r: dict) -> str:
    name, what, _ = MODES[r["mode"]]
    errors = f"{r['errors']}" + (f"  e.g. {r['error_examples']}" if r["errors"] else "")
    return "\n".join(
        [
            f"  {name} bodies ({what}; {r['distinct_bodies']} distinct):",
            f"    requests   : {r['requests']}  ({r['rps']:,.0f} req/s)",
            f"    latency    : p50 {r['p50_ms']:.1f} ms, p99 {r['p99_ms']:.1f} ms, max {r['max_ms']:.1f} ms"
            "  (goal p99 < 50 ms)",
            f"    in the app : p50 {r['app_p50_ms']:.2f} ms, p99 {r['app_p99_ms']:.2f} ms (Server-Timing)",
            f"    errors     : {errors}  (goal 0)",
            f"    CPU, cores : server {r['cpu_server']:.2f} ({r['server_cpu_ms_per_request']:.2f} ms/request),"
            f" this generator {r['cpu_generator']:.2f}, whole machine {r['cpu_machine']:.2f}"
            f" of {os.cpu_count()}, stolen by the host {r['cpu_stolen']:.2f}",
        ]
    )


async def with_lab(url: str, n: int, clients: int, seconds: float, warmup: float, pid: int | None) -> dict:
    """``drive`` (varied bodies) while ``n`` headless lab tabs run, half on case independent."""
    import viser

    ws_url = url.replace("http://", "ws://") + "/lab"
    proto = f"viser-v{viser.__version__}"
    stop = asyncio.Event()
    tabs = [sessions.Client(ws_url, proto, "independent" if i % 2 else None) for i in range(n)]
    tasks = [asyncio.create_task(t.run(stop)) for t in tabs]
    t0 = time.monotonic()
    while (await asyncio.to_thread(sessions.get, url + "/api/lab/sessions"))["count"] < n or not all(
        t.case_set for t in tabs
    ):
        if time.monotonic() - t0 > 90:
            raise SystemExit(f"the lab did not open {n} sessions in 90 s")
        await asyncio.sleep(0.2)
    await asyncio.sleep(3.5)
    r = await drive(url, "varied", clients, seconds, warmup, pid)
    snap = await asyncio.to_thread(sessions.get, url + "/api/lab/sessions")
    stop.set()
    await asyncio.gather(*tasks, return_exceptions=True)
    rows = snap["sessions"]
    r["mode"] = f"varied, with {n} lab sessions"
    r["lab_rtf_min"] = min((s["real_time_factor"] or 0.0) for s in rows)
    r["lab_hz_min"] = min((s["scene_rate"] or 0.0) for s in rows)
    return r


def lab_sessions(url: str, counts: list[int], seconds: float, pid: int | None) -> None:
    """benchmarks/sessions.py's sweep over the counts, and where real time is lost."""
    print(f"live lab sessions, {seconds:g} s window per count")
    results = sessions.sweep(url, counts, seconds, pid)
    # Below real time: a session lagging at the end, or the median session lagging.
    below = next(
        (
            r["n"]
            for r in results
            if r["real_time_sessions"] < r["n"] or r["rtf_median"] < 0.97 or r["scene_hz_median"] < 30
        ),
        None,
    )
    print(
        "live sims drop below real time at "
        + (f"{below} sessions" if below else f"none of the counts tried (all real time up to {max(counts)})")
        + "  (goal: >= 20 in real time)"
    )


MEDIAN_KEYS = ("rps", "p50_ms", "p99_ms", "app_p50_ms", "app_p99_ms", "errors", "cpu_server", "cpu_generator")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--url", help="a running server (default: start one on loopback)")
    ap.add_argument("--clients", type=int, default=32)
    ap.add_argument("--seconds", type=float, default=20.0, help="per mode and run (default: 20)")
    ap.add_argument("--mode", choices=("both", *MODES), default="both", help="which bodies (default: both)")
    ap.add_argument("--runs", type=int, default=1, help="repeat each mode; medians are printed (default: 1)")
    ap.add_argument("--warmup", type=float, default=1.0, help="s of unrecorded load before each run")
    ap.add_argument("--server-pid", type=int, help="pid for the server's CPU (default: found by its port)")
    ap.add_argument("--json", metavar="FILE", help="also write every run's figures to FILE")
    ap.add_argument("--no-peer", action="store_true", help="skip the control.dlqr peer (benchmarks/peer.py)")
    ap.add_argument("--api-workers", type=int, help="footlab serve --api-workers (default: its default)")
    ap.add_argument("--lab-workers", type=int, help="footlab serve --lab-workers (default: its default)")
    ap.add_argument(
        "--with-lab",
        type=int,
        default=0,
        metavar="N",
        help="also run the REST load while N lab sessions run (goal: p99 < 50 ms at 8 clients with 30)",
    )
    ap.add_argument("--lab-clients", type=int, default=8, help="REST clients for --with-lab (default: 8)")
    ap.add_argument("--sessions", default="16,20,24,28", help='lab session counts to try ("" skips)')
    ap.add_argument("--session-seconds", type=float, default=6.0, help="measurement window per count")
    a = ap.parse_args()
    counts = [int(c) for c in a.sessions.split(",") if c.strip()]
    if a.url and not loopback(a.url):
        raise SystemExit("load is only ever sent to loopback addresses")
    if a.url and not a.url.startswith("http://"):
        raise SystemExit("only plain http:// is spoken here")
    modes = list(MODES) if a.mode == "both" else [a.mode]
    runs: list[dict] = []
    peer_runs: list[dict] = []
    with (
        server(a.url, max([*counts, a.with_lab], default=1), a.api_workers, a.lab_workers) as (url, pid),
        contextlib.nullcontext((None, None)) if a.no_peer else peer() as (peer_url, peer_pid),
    ):
        pid = a.server_pid or pid or listening_pid(urlsplit(url).port or 80)
        print(
            f"POST /api/design, {a.clients} concurrent closed-loop clients (keep-alive HTTP/1.1), "
            f"{a.seconds:g} s per run, on {url} (server pid {pid or 'unknown: pass --server-pid'})"
            + (f"; the control.dlqr peer on {peer_url}" if peer_url else "")
        )
        for n in range(a.runs):
            for mode in modes:
                r = asyncio.run(drive(url, mode, a.clients, a.seconds, a.warmup, pid))
                runs.append(r)
                print(f"run {n + 1}/{a.runs}, {r['wall_s']:.1f} s" if a.runs > 1 else f"{r['wall_s']:.1f} s")
                print(report(r), flush=True)
                if peer_url:
                    q = asyncio.run(drive(peer_url, mode, a.clients, a.seconds, a.warmup, peer_pid))
                    q["peer"] = True
                    peer_runs.append(q)
                    print("  the peer (benchmarks/peer.py: FastAPI + control.dlqr per request):")
                    lines = report(q).splitlines()[1:]  # no header; no Server-Timing in the peer
                    print("\n".join("  " + line for line in lines if "in the app" not in line))
                    print(
                        f"  footlab / peer throughput: {r['rps'] / q['rps']:.1f}x  (goal >= 5x); server CPU per "
                        f"request, peer / footlab: {q['server_cpu_ms_per_request'] / r['server_cpu_ms_per_request']:.1f}x",
                        flush=True,
                    )
        if a.with_lab:
            r = asyncio.run(with_lab(url, a.with_lab, a.lab_clients, a.seconds, a.warmup, pid))
            runs.append(r)
            print(
                f"POST /api/design, {a.lab_clients} clients, while {a.with_lab} lab sessions run "
                f"(half on case independent): p50 {r['p50_ms']:.1f} ms, p99 {r['p99_ms']:.1f} ms "
                f"(goal < 50 ms), {r['rps']:,.0f} req/s, errors {r['errors']}; lab: real-time factor "
                f"min {r['lab_rtf_min']:.3f}, scene Hz min {r['lab_hz_min']:.1f}",
                flush=True,
            )
        if counts:
            lab_sessions(url, counts, a.session_seconds, pid)
    if a.runs > 1:
        print(f"medians over {a.runs} runs:")
        for mode in modes:
            mine = [r for r in runs if r["mode"] == mode]
            theirs = [q for q in peer_runs if q["mode"] == mode]
            med = {k: statistics.median(r[k] for r in mine) for k in MEDIAN_KEYS}
            print(
                f"  {mode:8s}: {med['rps']:,.0f} req/s, p50 {med['p50_ms']:.1f} ms, p99 {med['p99_ms']:.1f} ms,"
                f" in the app p50 {med['app_p50_ms']:.2f} / p99 {med['app_p99_ms']:.2f} ms,"
                f" errors {sum(r['errors'] for r in mine)} in all, CPU server {med['cpu_server']:.2f}"
                f" / generator {med['cpu_generator']:.2f} cores"
            )
            if theirs:
                ratio = statistics.median(r["rps"] / q["rps"] for r, q in zip(mine, theirs))
                cpu = statistics.median(
                    q["server_cpu_ms_per_request"] / r["server_cpu_ms_per_request"]
                    for r, q in zip(mine, theirs)
                )
                print(
                    f"  {'peer':8s}: {statistics.median(q['rps'] for q in theirs):,.0f} req/s, p99 "
                    f"{statistics.median(q['p99_ms'] for q in theirs):.1f} ms, errors "
                    f"{sum(q['errors'] for q in theirs)} in all; footlab / peer {ratio:.1f}x (goal >= 5x), "
                    f"server CPU per request peer / footlab {cpu:.1f}x"
                )
    if a.json:
        with open(a.json, "w") as f:
            json.dump(runs + peer_runs, f, indent=1)


if __name__ == "__main__":
    main()
