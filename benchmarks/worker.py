"""Where one lab worker's CPU goes, stage by stage: a quick A/B of the frame path.

Runs one lab worker in this process as ``footlab serve`` runs it (``Lab``, the 1 ms switch
interval, the frozen heap) and opens N headless tabs on it in a child process (half on case
``independent``, as ``benchmarks/sessions.py`` does), then prints, per session and second of
sim time, the scheduler's stages, the scheduler thread's time outside them, viser's event
loop thread, and the rest of the process. No proxy, no API process: fewer moving parts than
``sessions.py``, so two versions of the frame path can be compared in a minute.

    python benchmarks/worker.py                 # 24 tabs, 8 s
    python benchmarks/worker.py --tabs 32 --seconds 10 --cases independent

Not a test: the figures depend on the machine (run old and new alternately).
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing
import os
import sys
import time

sys.path.append(os.path.dirname(os.path.abspath(__file__)))  # after site-packages: mujoco stays the real one
import sessions  # noqa: E402  (the headless tab)

CASES = {"mix": (None, "independent"), "coupled": (None,), "independent": ("independent",)}


def tabs(urls: list[str], cases: tuple, seconds: float) -> None:
    """The child process: one headless tab per URL, for ``seconds``."""
    import viser

    proto = f"viser-v{viser.__version__}"

    async def run() -> None:
        clients = [sessions.Client(u, proto, cases[i % len(cases)]) for i, u in enumerate(urls)]
        stop = asyncio.Event()
        tasks = [asyncio.create_task(c.run(stop)) for c in clients]
        await asyncio.sleep(seconds)
        stop.set()
        await asyncio.gather(*tasks, return_exceptions=True)

    asyncio.run(run())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tabs", type=int, default=24)
    ap.add_argument("--seconds", type=float, default=8.0, help="measurement window (after 5 s to settle)")
    ap.add_argument("--cases", choices=tuple(CASES), default="mix")
    args = ap.parse_args()

    from footlab.server.lab import Lab
    from footlab.server.labworker import fast_event_loop, settle, thread_cpu, warm_up

    n = args.tabs
    warm_up()  # as a worker starts (server/labworker.py)
    fast_event_loop()
    lab = Lab(max_sessions=n)
    settle()
    urls = [f"ws://127.0.0.1:{lab.port}/s/{lab.registry.reserve()}/x" for _ in range(n)]
    child = multiprocessing.get_context("spawn").Process(
        target=tabs, args=(urls, CASES[args.cases], args.seconds + 6.0)
    )
    child.start()
    try:
        time.sleep(5.0)
        scheduler, loop = lab.registry._scheduler, lab.server._websock_server._server_thread
        costs = lab.registry.costs.seconds
        before = dict(costs), thread_cpu(scheduler), thread_cpu(loop), time.process_time(), time.monotonic()
        time.sleep(args.seconds)
        stages0, sched0, loop0, cpu0, t0 = before
        wall = time.monotonic() - t0

        def per(seconds: float) -> float:  # ms of CPU per session-second
            return 1e3 * seconds / wall / n

        stages = {k: per(costs[k] - stages0[k]) for k in costs}
        unstaged = per(thread_cpu(scheduler) - sched0) - sum(stages.values())
        viser = per(thread_cpu(loop) - loop0)
        total = per(time.process_time() - cpu0)
        info = lab.registry.info()["sessions"]
        rates = [s["scene_rate"] or 0.0 for s in info]
        rtfs = [s["real_time_factor"] or 0.0 for s in info]
        print(
            f"{len(info)} sessions ({args.cases}), {args.seconds:g} s: scene Hz min {min(rates):.1f}, "
            f"real-time factor min {min(rtfs):.3f}"
        )
        print(
            "ms CPU per session-second: "
            + ", ".join(f"{k} {v:.2f}" for k, v in stages.items())
            + f", scheduler outside its stages {unstaged:.2f}, viser {viser:.2f}, "
            f"rest {total - sum(stages.values()) - unstaged - viser:.2f}; the process {total:.2f}"
        )
    finally:
        child.join(30)
        lab.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
