"""Capacity of the live lab: N concurrent sessions, each in real time?

Opens N headless lab sessions against a running ``footlab serve`` (or one it starts
itself), each a real WebSocket client of the viser protocol through the /lab proxy (it
sends the viewer's camera hello, then reads and discards every scene, GUI and plot update
as a browser would receive them). Per N it reports, from GET /api/lab/sessions, each
session's real-time factor (sim seconds per wall second) and scene update rate, the
messages each client received per second, and the server process's CPU use.

    python benchmarks/sessions.py                       # starts its own server
    python benchmarks/sessions.py --url http://127.0.0.1:8000 --counts 1,10,20

A session counts as real time when its real-time factor is >= 0.97 and its scene rate
>= 30 Hz (the lab's targets). Not a test: numbers depend on the machine.
"""

from __future__ import annotations

import argparse
import asyncio
import json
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


def get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=10) as r:
        return json.load(r)


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process, s (Linux /proc)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Client:
    """One headless browser tab: counts the WebSocket messages it receives."""

    def __init__(self, url: str, proto: str):
        self.url, self.proto, self.messages, self.bytes = url, proto, 0, 0

    async def run(self, stop: asyncio.Event) -> None:
        async with websockets.connect(
            self.url, subprotocols=[self.proto], max_size=None, max_queue=None
        ) as ws:
            await ws.send(HELLO)
            reader = asyncio.create_task(self._read(ws))
            await stop.wait()
            reader.cancel()

    async def _read(self, ws) -> None:
        async for m in ws:
            self.messages += 1
            self.bytes += len(m)


async def measure(base: str, n: int, seconds: float, proto: str, pid: int | None) -> dict:
    ws_url = base.replace("http://", "ws://") + "/lab"
    stop = asyncio.Event()
    clients = [Client(ws_url, proto) for _ in range(n)]
    tasks = [asyncio.create_task(c.run(stop)) for c in clients]
    t0 = time.monotonic()
    while (await asyncio.to_thread(get, base + "/api/lab/sessions"))["count"] < n:
        if time.monotonic() - t0 > 60:
            raise RuntimeError(
                f"only {get(base + '/api/lab/sessions')['count']} of {n} sessions opened in 60 s"
            )
        await asyncio.sleep(0.2)
    opened = time.monotonic() - t0
    await asyncio.sleep(3.5)  # the rates are over the last 3 s
    m0 = [c.messages for c in clients]
    b0 = sum(c.bytes for c in clients)
    c0, w0 = (cpu_seconds(pid) if pid else None), time.monotonic()
    samples = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        await asyncio.sleep(1.0)
        samples.append(await asyncio.to_thread(get, base + "/api/lab/sessions"))
    wall = time.monotonic() - w0
    cpu = (cpu_seconds(pid) - c0) / wall if pid else None
    msg_rate = [(c.messages - m) / wall for c, m in zip(clients, m0)]
    kbps = (sum(c.bytes for c in clients) - b0) / wall / 1024
    stop.set()
    await asyncio.gather(*tasks, return_exceptions=True)
    rtf = [s["real_time_factor"] for snap in samples for s in snap["sessions"] if s["real_time_factor"]]
    rate = [s["scene_rate"] for snap in samples for s in snap["sessions"] if s["scene_rate"]]
    last = samples[-1]["sessions"]
    ok = sum(1 for s in last if (s["real_time_factor"] or 0) >= 0.97 and (s["scene_rate"] or 0) >= 30)
    return {
        "n": n,
        "open_s": opened,
        "rtf_min": min(rtf),
        "rtf_median": statistics.median(rtf),
        "scene_hz_min": min(rate),
        "scene_hz_median": statistics.median(rate),
        "client_msgs_per_s": statistics.median(msg_rate),
        "kib_per_s_total": kbps,
        "cpu_cores": cpu,
        "real_time_sessions": ok,
    }


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def physics_cost() -> float:
    """CPU seconds one session's physics and sampling take per sim second (no viewer)."""
    from footlab.server.session import LabSession

    s = LabSession("bench")
    s.advance(1000)
    t = time.process_time()
    for _ in range(200):  # 5 s of sim time in the worker's 25 ms ticks
        s.advance(25)
        s.frame()
    return (time.process_time() - t) / 5.0


def sweep(base: str, counts: list[int], seconds: float, pid: int | None) -> list[dict]:
    """``measure`` at each count in turn, printing a row each; the tabs of one count are
    closed, and their sessions given 10 s to end, before the next opens."""
    import viser

    proto = f"viser-v{viser.__version__}"
    head = f"{'N':>4} {'RTF min':>8} {'RTF med':>8} {'scene Hz min':>12} {'med':>6} {'msgs/s/client':>13} {'KiB/s':>8} {'CPU cores':>9} {'real-time':>9}"
    print(head)
    results = []
    for n in counts:
        r = asyncio.run(measure(base, n, seconds, proto, pid))
        cpu = "–" if r["cpu_cores"] is None else f"{r['cpu_cores']:.2f}"
        print(
            f"{n:>4} {r['rtf_min']:>8.3f} {r['rtf_median']:>8.3f} {r['scene_hz_min']:>12.1f} "
            f"{r['scene_hz_median']:>6.1f} {r['client_msgs_per_s']:>13.1f} {r['kib_per_s_total']:>8.0f} "
            f"{cpu:>9} {r['real_time_sessions']:>5}/{n}",
            flush=True,
        )
        results.append(r)
        t = time.monotonic()
        while get(base + "/api/lab/sessions")["count"] and time.monotonic() - t < 10:
            time.sleep(0.2)
    return results


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--url", help="a running footlab serve (default: start one on a free port)")
    ap.add_argument("--pid", type=int, help="its process id, for the CPU figure")
    ap.add_argument("--counts", default="1,5,10,15,20,25", help="session counts to try")
    ap.add_argument("--seconds", type=float, default=6.0, help="measurement window per count")
    args = ap.parse_args()
    counts = [int(c) for c in args.counts.split(",")]
    proc = None
    base, pid = args.url, args.pid
    if base is None:
        port = free_port()
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "footlab.server.cli",
                "serve",
                "--port",
                str(port),
                "--max-sessions",
                str(max(counts)),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        base, pid = f"http://127.0.0.1:{port}", proc.pid
        for _ in range(200):
            try:
                get(base + "/api/lab/sessions")
                break
            except OSError:
                time.sleep(0.1)
    try:
        print(f"one session's physics + sampling + frame: {physics_cost() * 1e3:.1f} ms CPU per sim second")
        print(f"server {base}, {os.cpu_count()} cores; window {args.seconds:g} s per count")
        sweep(base, counts, args.seconds, pid)
    finally:
        if proc is not None:
            proc.terminate()
            proc.wait(10)
    return 0


if __name__ == "__main__":
    sys.exit(main())
