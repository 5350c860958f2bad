"""Capacity of the live lab: N concurrent sessions, each in real time? And where the CPU goes.

Starts ``footlab serve`` (one API process, ``--lab-workers W``) for each W in ``--workers``
and opens N headless lab tabs: real WebSocket clients of the viser protocol through the
/lab proxy, each sending the viewer's camera hello and then reading (and discarding) every
scene, GUI and plot update as a browser would receive it. With ``--mix`` (default) half of
the tabs switch their case to ``independent`` the way a browser does (a GUI update of the
"Controller case" dropdown): the costliest scene, whose feet rock and whose biped falls and
is reset; the other half stay on ``coupled``.

    python benchmarks/sessions.py                           # W = 1 and 2, counts 20..48
    python benchmarks/sessions.py --workers 2 --counts 40,44 --seconds 10
    python benchmarks/sessions.py --url http://127.0.0.1:8000 --counts 1,10   # a running server

Per N it reports, from GET /api/lab/sessions sampled once a second, the lowest and median
real-time factor and scene rate over every session and sample, the messages and bytes the
tabs received, the CPU of the server's processes (CPU cores) and of the tabs themselves (tabs:
this process, on the same cores as the server), and the most frames a second any session had
merged into one still waiting for its browser (merged/s: drawn, never seen as such). A count
is held when every session kept a real-time factor >= 0.97 and a scene rate >= 30 Hz in
every sample, less its merged frames a second. It also prints
where a session-second of CPU goes (physics, frame assembly, scene diffing, plots and
readouts, queueing the updates, viser's event loop serialising and sending them, the rest of
the worker process, and the API process relaying the WebSocket), and the physics-only
ceiling: the sessions whose physics alone (a session ticked as the scheduler does, no
viewer) would fill the machine's cores, and the ratio of the sessions held to it. That
ceiling is measured two ways: one session with the other cores idle, and with every core filled
(a process per core ticking ``PER_CORE`` sessions in turn, whose caches they share); both
before and after the sweeps, the ratios using the higher of each (the conservative one).
Not a test: the figures depend on the machine.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import multiprocessing
import os
import socket
import statistics
import subprocess
import sys
import time
import urllib.request

# This script's folder holds benchmarks/mujoco.py, which would shadow the mujoco package.
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]

import msgspec  # noqa: E402
import websockets  # noqa: E402

from footlab.server.wire import window_messages  # noqa: E402

HELLO = msgspec.msgpack.encode(
    {
        "type": "ViewerCameraMessage",
        "wxyz": [1.0, 0.0, 0.0, 0.0],
        "position": [1.1, -1.5, 0.75],
        "fov": 1.0,
        "near": 0.01,
        "far": 100.0,
        "image_height": 720,
        "image_width": 1280,
        "look_at": [0.0, 0.0, 0.35],
        "up_direction": [0.0, 0.0, 1.0],
    }
)
STAGES = ("physics", "frame", "draw", "plots", "send", "viser")
RESET_EVERY = 8.0  # s: case independent lifts its toes at ~3.4 s and falls at ~6.5 s


def get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=10) as r:
        return json.load(r)


def status_kib(pid: int, key: str) -> int:
    """A kB field of a process's /proc status (Linux), e.g. VmRSS or VmHWM."""
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"no {key} for pid {pid}")


def rss_mib(pid: int) -> float:
    """Resident memory of a process, MiB."""
    return status_kib(pid, "VmRSS") / 1024


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process, s (Linux /proc)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Client:
    """One headless browser tab: counts what it receives; ``case`` set as a browser would;
    ``every``: buttons it clicks periodically (label -> s), e.g. *Push forward* so the biped
    keeps moving, or *Reset* so case independent keeps rocking and falling (the lab stops a
    session at a fall that would repeat, until its student resets it)."""

    def __init__(self, url: str, proto: str, case: str | None = None, every: dict[str, float] | None = None):
        if every is None:
            every = {"Reset": RESET_EVERY} if case == "independent" else {}
        self.url, self.proto, self.case, self.every = url, proto, case, every
        self.messages = self.bytes = 0
        self.case_set = case is None
        self._buttons: dict[str, str] = {}  # label -> uuid

    async def run(self, stop: asyncio.Event) -> None:
        async with websockets.connect(
            self.url, subprotocols=[self.proto], max_size=None, max_queue=None
        ) as ws:
            # Reading starts before the hello is sent, as in a browser.
            reader = asyncio.create_task(self._read(ws))
            await ws.send(HELLO)
            clickers = [
                asyncio.create_task(self._click(ws, label, dt, stop)) for label, dt in self.every.items()
            ]
            await stop.wait()
            for task in (reader, *clickers):
                task.cancel()

    async def _click(self, ws, label: str, period: float, stop: asyncio.Event) -> None:
        while not stop.is_set():
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), period)
            uuid = self._buttons.get(label)
            if uuid and not stop.is_set():
                click = {"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": True}}
                await ws.send(msgspec.msgpack.encode(click))

    async def _read(self, ws) -> None:
        async for m in ws:
            self.messages += 1
            self.bytes += len(m)
            if (not self.case_set or len(self._buttons) < len(self.every)) and isinstance(m, bytes):
                for msg in window_messages(m):
                    label = (msg.get("props") or {}).get("label")
                    if msg.get("type") == "GuiButtonMessage" and label in self.every:
                        self._buttons[label] = msg["uuid"]
                    if (
                        not self.case_set
                        and msg.get("type") == "GuiDropdownMessage"
                        and label == "Controller case"
                    ):
                        update = {
                            "type": "GuiUpdateMessage",
                            "uuid": msg["uuid"],
                            "updates": {"value": self.case},
                        }
                        await ws.send(msgspec.msgpack.encode(update))
                        self.case_set = True


def worker_pids(base: str) -> list[int]:
    return [w["pid"] for w in get(base + "/api/lab/sessions")["workers"] if w.get("running")]


def worker_cpu(base: str) -> dict[str, float]:
    """The workers' CPU counters, summed: each stage, viser's threads, whole processes."""
    out: dict[str, float] = {}
    for w in get(base + "/api/lab/sessions")["workers"]:
        for k, v in (w.get("cpu") or {}).items():
            out[k] = out.get(k, 0.0) + v
    return out


class NotOpened(RuntimeError):
    """The server could not open every session of a count: that count is not held."""


async def measure(base: str, n: int, seconds: float, proto: str, api_pid: int | None, mix: bool) -> dict:
    ws_url = base.replace("http://", "ws://") + "/lab"
    stop = asyncio.Event()
    clients = [Client(ws_url, proto, "independent" if mix and i % 2 else None) for i in range(n)]
    tasks = [asyncio.create_task(c.run(stop)) for c in clients]
    t0 = time.monotonic()
    while (await asyncio.to_thread(get, base + "/api/lab/sessions"))["count"] < n or not all(
        c.case_set for c in clients
    ):
        if time.monotonic() - t0 > 90:
            stop.set()
            await asyncio.gather(*tasks, return_exceptions=True)
            raise NotOpened(f"only {get(base + '/api/lab/sessions')['count']} of {n} sessions opened in 90 s")
        await asyncio.sleep(0.2)
    opened = time.monotonic() - t0
    await asyncio.sleep(3.5)  # the rates are over the last 3 s
    pids = [p for p in [api_pid, *worker_pids(base)] if p]
    m0 = [c.messages for c in clients]
    b0 = sum(c.bytes for c in clients)
    c0 = {p: cpu_seconds(p) for p in pids}
    w0, t_start, tabs0 = worker_cpu(base), time.monotonic(), time.process_time()
    samples = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        await asyncio.sleep(1.0)
        samples.append(await asyncio.to_thread(get, base + "/api/lab/sessions"))
    wall = time.monotonic() - t_start
    w1 = worker_cpu(base)
    cpu = {p: (cpu_seconds(p) - c0[p]) / wall for p in pids}
    tabs_cores = (time.process_time() - tabs0) / wall  # this process: the headless tabs, on the same cores
    msg_rate = [(c.messages - m) / wall for c, m in zip(clients, m0, strict=True)]
    kbps = (sum(c.bytes for c in clients) - b0) / wall / 1024
    stop.set()
    await asyncio.gather(*tasks, return_exceptions=True)
    rows = [s for snap in samples for s in snap["sessions"]]
    rtf = [s["real_time_factor"] for s in rows if s["real_time_factor"] is not None]
    rate = [s["scene_rate"] for s in rows if s["scene_rate"] is not None]
    worst: dict[str, tuple[float, float]] = {}
    for s in rows:
        if s["paused"]:  # stopped at a fall until the tab resets it: not lagging, not measured
            continue
        r, h = s["real_time_factor"] or 0.0, s["scene_rate"] or 0.0
        old = worst.get(s["id"], (9.0, 999.0))
        worst[s["id"]] = (min(old[0], r), min(old[1], h))
    # Frames drawn but merged into one still waiting for its browser (viser's loop, or the
    # network, behind): the browser never saw them, so they do not count towards its 30 Hz.
    # Per session, over the window.
    seen: dict[str, list[dict]] = {}
    for s in rows:
        seen.setdefault(s["id"], []).append(s)
    merged = {
        i: (v[-1]["frames_merged"] - v[0]["frames_merged"]) / (v[-1]["age"] - v[0]["age"])
        for i, v in seen.items()
        if len(v) > 1 and v[-1]["age"] > v[0]["age"] and "frames_merged" in v[0]
    }
    ok = (
        sum(1 for i, (r, h) in worst.items() if r >= 0.97 and h - merged.get(i, 0.0) >= 30)
        if len(worst) == n
        else 0
    )
    # ms of CPU per session-second, by stage
    per = 1e3 / (wall * n)
    breakdown = {k: (w1.get(k, 0.0) - w0.get(k, 0.0)) * per for k in STAGES}
    accounted = sum(breakdown.values())
    breakdown["worker other"] = (w1.get("process", 0.0) - w0.get("process", 0.0)) * per - accounted
    breakdown["proxy"] = cpu.get(api_pid, 0.0) * 1e3 / n if api_pid else float("nan")
    return {
        "n": n,
        "open_s": opened,
        "rtf_min": min(rtf),
        "rtf_median": statistics.median(rtf),
        "scene_hz_min": min(rate),
        "scene_hz_median": statistics.median(rate),
        "merged_per_s_max": max(merged.values(), default=float("nan")),
        "client_msgs_per_s": statistics.median(msg_rate),
        "kib_per_s_total": kbps,
        "cpu_cores": sum(cpu.values()),
        "tabs_cores": tabs_cores,
        "real_time_sessions": ok,
        "breakdown_ms": breakdown,
    }


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ticked(sessions: list, seconds: float = RESET_EVERY) -> float:
    """CPU seconds per session per sim second of ``sessions`` (after a second of stance)
    ticked in turn as the scheduler ticks them: 32 ticks a second, a frame each, no viewer;
    case independent reset every ``RESET_EVERY`` s, as the tabs press Reset."""
    for s in sessions:
        s.advance(1000)
    ticks = int(seconds * 32)
    t = time.process_time()
    for i in range(ticks):
        for s in sessions:
            if s.case == "independent" and i % int(RESET_EVERY * 32) == 0:
                s.reset()
            s.advance(31)
            s.frame()
    return (time.process_time() - t) / (ticks * 31 * sessions[0].sim.ts * len(sessions))


def physics_cost(mix: bool = True, seconds: float = RESET_EVERY, repeats: int = 3) -> float:
    """CPU seconds one session's physics and sampling take per sim second (``_ticked``),
    over the benchmark's mix. Each case is the median of ``repeats`` runs of one Reset
    cycle: a single run moves with the machine's load, and the ceiling with it."""
    from footlab.server.session import LabSession

    cases = ("coupled", "independent") if mix else ("coupled",)
    return statistics.mean(
        statistics.median(_ticked([LabSession("bench", case=case)], seconds) for _ in range(repeats))
        for case in cases
    )


PER_CORE = 28  # sessions per core for the filled figure: a worker's share at 56 on 2 workers


def _round_robin(n: int, mix: bool = True) -> float:
    """``_ticked`` for ``n`` sessions, half of them independent with ``mix``."""
    from footlab.server.session import LabSession

    return _ticked(
        [LabSession("bench", case="independent" if mix and i % 2 else "coupled") for i in range(n)]
    )


def filled_physics_cost(cores: int, mix: bool = True, per_core: int = PER_CORE) -> float:
    """The physics-only cost with the cores filled with physics: one process per core at
    once, each ticking ``per_core`` sessions in turn. Sessions sharing a core evict each
    other's data from its caches, and cores busy at once share the machine, as in the
    workers; ``physics_cost`` (one session, the other cores idle) has neither."""
    with multiprocessing.get_context("spawn").Pool(cores) as pool:
        return statistics.mean(pool.starmap(_round_robin, [(per_core, mix)] * cores))


def physics_ceilings(cores: int, mix: bool) -> tuple[float, float]:
    """(one-session ceiling, filled ceiling) in sessions, measured now and printed."""
    cost, filled = physics_cost(mix), filled_physics_cost(cores, mix)
    print(
        f"physics only: {cost * 1e3:.1f} ms CPU per sim second per session ({'half independent' if mix else 'coupled'}); "
        f"{cores} cores hold {cores / cost:.0f} sessions' physics (the ceiling); with every core filled "
        f"({cores} processes of {PER_CORE} sessions ticked in turn): {filled * 1e3:.1f} ms, {cores / filled:.0f}",
        flush=True,
    )
    return cores / cost, cores / filled


def _best(before: tuple[float, float], after: tuple[float, float]) -> tuple[float, float]:
    """The higher of each ceiling measured before and after the sweeps: the machine's speed
    moves within a run, and the faster measure gives the lower, conservative ratio."""
    ceiling, filled = max(before[0], after[0]), max(before[1], after[1])
    print(f"ceilings, the higher of before and after: {ceiling:.0f} sessions, {filled:.0f} filled")
    return ceiling, filled


def sweep(
    base: str, counts: list[int], seconds: float, pid: int | None, mix: bool = False, quiet: bool = False
) -> list[dict]:
    """``measure`` at each count in turn, printing a row each; the tabs of one count are
    closed, and their sessions given 10 s to end, before the next opens."""
    import viser

    proto = f"viser-v{viser.__version__}"
    head = (
        f"{'N':>4} {'RTF min':>8} {'RTF med':>8} {'scene Hz min':>12} {'med':>6} "
        f"{'merged/s':>8} {'msgs/s/client':>13} {'KiB/s':>8} {'CPU cores':>9} {'tabs':>5} {'held':>7}"
    )
    print(head)
    results = []
    for n in counts:
        try:
            r = asyncio.run(measure(base, n, seconds, proto, pid, mix))
        except NotOpened as e:  # overloaded: the larger counts would not open either
            print(f"{n:>4} {e}: not held; larger counts skipped", flush=True)
            results.append({"n": n, "real_time_sessions": 0})
            break
        print(
            f"{n:>4} {r['rtf_min']:>8.3f} {r['rtf_median']:>8.3f} {r['scene_hz_min']:>12.1f} "
            f"{r['scene_hz_median']:>6.1f} {r['merged_per_s_max']:>8.2f} {r['client_msgs_per_s']:>13.1f} {r['kib_per_s_total']:>8.0f} "
            f"{r['cpu_cores']:>9.2f} {r['tabs_cores']:>5.2f} {r['real_time_sessions']:>3}/{n}",
            flush=True,
        )
        if not quiet:
            b = r["breakdown_ms"]
            print(
                "      ms CPU per session-second: " + ", ".join(f"{k} {v:.1f}" for k, v in b.items()),
                flush=True,
            )
        results.append(r)
        t = time.monotonic()
        while get(base + "/api/lab/sessions")["count"] and time.monotonic() - t < 10:
            time.sleep(0.2)
    return results


SERVE = [sys.executable, "-P", "-m", "footlab.server.cli", "serve"]  # -P: not this folder's mujoco.py


def serve(workers: int, cap: int):
    """(base URL, the server process) of ``footlab serve`` with ``workers`` lab workers."""
    port = free_port()
    cmd = [*SERVE, "--port", str(port)]
    cmd += ["--lab-workers", str(workers), "--api-workers", "1", "--max-sessions", str(max(cap, workers))]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"
    for _ in range(600):
        try:
            get(base + "/api/lab/sessions")
            return base, proc
        except OSError:
            if proc.poll() is not None:
                raise SystemExit(
                    f"footlab serve exited with status {proc.returncode}: run {' '.join(cmd)}"
                ) from None
            time.sleep(0.1)
    proc.terminate()
    raise SystemExit("footlab serve did not start within 60 s")


async def presenter(base: str, n: int, seconds: float, proto: str) -> dict:
    """One student's moving session (coupled, pushed every 0.4 s) and ``n`` viewers of its
    watch link: the session's real-time factor and scene rate, each viewer's update rate and
    the bytes it receives (what a lecture hall's network carries per viewer)."""
    t0 = time.monotonic()  # the previous run's session ends first (else its watch link is taken)
    while (await asyncio.to_thread(get, base + "/api/lab/sessions"))["count"] and time.monotonic() - t0 < 15:
        await asyncio.sleep(0.2)
    stop = asyncio.Event()
    student = Client(base.replace("http://", "ws://") + "/lab", proto, every={"Push forward": 0.4})
    tasks = [asyncio.create_task(student.run(stop))]
    t0 = time.monotonic()
    while not (rows := (await asyncio.to_thread(get, base + "/api/lab/sessions"))["sessions"]):
        if time.monotonic() - t0 > 30:
            raise RuntimeError("the student's session did not open")
        await asyncio.sleep(0.2)
    watch = base.replace("http://", "ws://") + rows[0]["watch_url"].rstrip("/")
    viewers = [Client(watch, proto) for _ in range(n)]
    tasks += [asyncio.create_task(v.run(stop)) for v in viewers]
    t0 = time.monotonic()
    while (await asyncio.to_thread(get, base + "/api/lab/sessions"))["sessions"][0]["viewers"] < n:
        if time.monotonic() - t0 > 60:
            got = (await asyncio.to_thread(get, base + "/api/lab/sessions"))["sessions"][0]["viewers"]
            raise RuntimeError(f"only {got} of {n} viewers attached in 60 s")
        await asyncio.sleep(0.3)
    await asyncio.sleep(3.5)
    m0, b0 = [v.messages for v in viewers], [v.bytes for v in viewers]
    w0 = time.monotonic()
    samples = []
    while time.monotonic() - w0 < seconds:
        await asyncio.sleep(1.0)
        samples.append((await asyncio.to_thread(get, base + "/api/lab/sessions"))["sessions"][0])
    wall = time.monotonic() - w0
    rates = sorted((v.messages - m) / wall for v, m in zip(viewers, m0, strict=True))
    kib = sorted((v.bytes - b) / wall / 1024 for v, b in zip(viewers, b0, strict=True))
    stop.set()
    await asyncio.gather(*tasks, return_exceptions=True)
    return {
        "viewers": n,
        "rtf_min": min(s["real_time_factor"] or 0.0 for s in samples),
        "scene_hz_min": min(s["scene_rate"] or 0.0 for s in samples),
        "viewer_hz_min": rates[0],
        "viewer_hz_median": rates[len(rates) // 2],
        "viewer_kib_s_median": kib[len(kib) // 2],
    }


def held(results: list[dict]) -> int:
    """The largest count of which every session ran in real time, with every smaller count
    tried held too (0 if none): near the limit a count may hold after a smaller one did not,
    with the machine's second, and the figure is the one that held all the way up."""
    out = 0
    for r in sorted(results, key=lambda r: r["n"]):
        if r["real_time_sessions"] != r["n"]:
            break
        out = r["n"]
    return out


def largest(results: list[dict]) -> int:
    """The largest count of which every session ran in real time, whatever the smaller ones did."""
    return max((r["n"] for r in results if r["real_time_sessions"] == r["n"]), default=0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--url", help="a running footlab serve (default: start one per --workers)")
    ap.add_argument("--pid", type=int, help="its API process id, for the proxy's CPU figure")
    ap.add_argument("--workers", default="1,2", help="lab worker counts to compare (default: 1,2)")
    ap.add_argument("--counts", default="20,28,36,40,44,48", help="session counts to try")
    ap.add_argument("--seconds", type=float, default=8.0, help="measurement window per count")
    ap.add_argument("--no-mix", action="store_true", help="every tab on coupled (default: half independent)")
    ap.add_argument(
        "--viewers",
        help="instead: one moving session watched by each of these counts of viewers, e.g. 100,200 "
        "(goals: the session >= 0.97x real time, viewers >= 20 Hz at 100 and >= 10 Hz at 200)",
    )
    args = ap.parse_args()
    counts = [int(c) for c in args.counts.split(",")]
    mix = not args.no_mix
    if args.viewers:
        import viser

        proto = f"viser-v{viser.__version__}"
        base, proc = (args.url, None) if args.url else serve(1, 2)
        try:
            print(
                f"{'viewers':>8} {'session RTF min':>16} {'scene Hz min':>13} {'viewer Hz min':>14} {'median':>7}"
                f" {'KiB/s each':>11} {'Mbit/s all':>11}"
            )
            for n in [int(x) for x in args.viewers.split(",")]:
                r = asyncio.run(presenter(base, n, args.seconds, proto))
                print(
                    f"{n:>8} {r['rtf_min']:>16.3f} {r['scene_hz_min']:>13.1f} {r['viewer_hz_min']:>14.1f} "
                    f"{r['viewer_hz_median']:>7.1f} {r['viewer_kib_s_median']:>11.1f} "
                    f"{r['viewer_kib_s_median'] * n * 8 * 1024 / 1e6:>11.1f}",
                    flush=True,
                )
                time.sleep(2)
        finally:
            if proc is not None:
                proc.terminate()
                proc.wait(20)
        return 0
    cores = len(os.sched_getaffinity(0))
    ceilings = physics_ceilings(cores, mix)
    if args.url:
        print(f"server {args.url}; window {args.seconds:g} s per count")
        h = held(sweep(args.url, counts, args.seconds, args.pid, mix))
        ceiling, filled = _best(ceilings, physics_ceilings(cores, mix))
        print(
            f"held {h} sessions in real time: {h / ceiling:.2f} of the physics-only ceiling ({h / filled:.2f} filled)"
        )
        return 0
    summary = []
    for w in [int(x) for x in args.workers.split(",")]:
        base, proc = serve(w, max(counts))
        try:
            print(f"\n--lab-workers {w}: server {base}; window {args.seconds:g} s per count")
            results = sweep(base, counts, args.seconds, proc.pid, mix)
            summary.append((w, held(results), largest(results)))
        finally:
            proc.terminate()
            proc.wait(20)
    ceiling, filled = _best(ceilings, physics_ceilings(cores, mix))
    print(
        "\nlab workers  sessions held in real time  of the physics-only ceiling  (filled)  (goal: >= 40, >= 0.6)"
        "\n             (every smaller count held too; in brackets the largest count held)"
    )
    for w, h, top in summary:
        print(
            f"{w:>11}  {f'{h} ({top})':>26}  {f'{h / ceiling:.2f} ({top / ceiling:.2f})':>26}"
            f"  {f'{h / filled:.2f} ({top / filled:.2f})':>8}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
