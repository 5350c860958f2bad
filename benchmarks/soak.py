"""Memory over many lab sessions opened and closed: does the server give it all back?

Starts ``footlab serve`` (one lab worker, one API process) and runs ``--cycles`` tab
lifetimes through the /lab proxy, ``--parallel`` at a time: connect, say hello, read the
scene for a moment, close (every third one vanishes without a close frame). It prints the
resident memory of the lab worker and of the API process every ``--every`` cycles, and the
trend over the last ``--tail`` cycles (the least-squares slope of its readings times its
length) against the bound (default: < 5 MiB over the last 300 of 500). Exits 1 if the
bound is broken, so CI can run it.

    python benchmarks/soak.py [--cycles 500] [--tail 300] [--bound-mib 5]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys

# benchmarks/sessions.py: the headless tab and the server launcher. It drops this folder from
# sys.path, so benchmarks/mujoco.py cannot shadow the mujoco package.
import sessions
import websockets

from footlab.server.labworker import TRIM_EVERY

SETTLE = TRIM_EVERY + 0.5  # s to wait before each reading


async def tab(url: str, proto: str, i: int) -> None:
    ws = await websockets.connect(url, subprotocols=[proto], max_size=None, max_queue=None)
    await ws.send(sessions.HELLO)
    for _ in range(3):  # the GUI and the first scene updates
        await asyncio.wait_for(ws.recv(), 15)
    if i % 3 == 2:
        ws.transport.abort()  # a tab whose network vanished
    else:
        await ws.close()


async def soak(
    base: str, cycles: int, parallel: int, every: int, pids: dict[str, int], start: int
) -> list[tuple[int, dict]]:
    import viser

    proto = f"viser-v{viser.__version__}"
    url = base.replace("http://", "ws://") + "/lab"
    marks = [(0, {k: sessions.rss_mib(p) for k, p in pids.items()})]
    done = 0
    while done < cycles:
        batch = min(parallel, cycles - done)
        await asyncio.gather(*(tab(url, proto, done + j) for j in range(batch)))
        done += batch
        # every session of the batch must be gone before the next (the slot is reused)
        for _ in range(200):
            if (await asyncio.to_thread(sessions.get, base + "/api/lab/sessions"))["count"] == 0:
                break
            await asyncio.sleep(0.05)
        if done // every > (done - batch) // every or (done - batch < start <= done) or done == cycles:
            await asyncio.sleep(SETTLE)  # the worker gives freed memory back every TRIM_EVERY s
            marks.append((done, {k: sessions.rss_mib(p) for k, p in pids.items()}))
            print(
                f"{done:>5} cycles: " + ", ".join(f"{k} {v:.1f} MiB" for k, v in marks[-1][1].items()),
                flush=True,
            )
    return marks


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cycles", type=int, default=500)
    ap.add_argument("--tail", type=int, default=300, help="growth is measured over the last this many cycles")
    ap.add_argument("--bound-mib", type=float, default=5.0)
    ap.add_argument("--parallel", type=int, default=4, help="tabs open at once")
    ap.add_argument("--every", type=int, default=25, help="cycles between RSS readings")
    args = ap.parse_args()
    base, proc = sessions.serve(1, args.parallel)
    try:
        worker = sessions.worker_pids(base)[0]
        pids = {"lab worker": worker, "API process": proc.pid}
        first = args.cycles - args.tail
        marks = asyncio.run(soak(base, args.cycles, args.parallel, args.every, pids, first))
    finally:
        proc.terminate()
        proc.wait(20)
    tail = [m for m in marks if m[0] >= first]
    ok = True
    for k in pids:
        # RSS wanders by several MiB with what the allocator holds at the moment of reading;
        # the trend is the least-squares slope over the tail's readings.
        x = [m[0] for m in tail]
        y = [m[1][k] for m in tail]
        slope = statistics.linear_regression(x, y).slope
        grew = slope * (x[-1] - x[0])
        verdict = "ok" if grew < args.bound_mib else "TOO MUCH"
        ok &= grew < args.bound_mib
        print(
            f"{k}: trend {grew:+.1f} MiB over cycles {x[0]}..{x[-1]} ({slope * 1024:.0f} KiB per cycle; "
            f"readings {min(y):.1f}..{max(y):.1f} MiB; bound < {args.bound_mib:g} MiB): {verdict}"
        )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
