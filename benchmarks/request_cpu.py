"""CPU per POST /api/design inside the app, without an HTTP server or a load generator.

    python benchmarks/request_cpu.py [--rounds 60] [--clients 32] [--repeats 5]

Calls the ASGI app directly, --clients requests at a time (so the coalescer forms lots as
under load), cycling benchmarks/load.py's four bodies, and divides the process's CPU time
(every thread: the event loop and the coalescer's worker) by the requests. Two paths of
the same app, interleaved, in the same process:

- lean : `Content-Type: application/json`, answered by server.api.FastDesign;
- route: `Content-Type: application/json; charset=utf-8`, which FastDesign hands to the
  FastAPI route unparsed (what every request cost before FastDesign, plus a replay).

Every answer must be a 200. Prints the median CPU per request of each path over --repeats
and their ratio. What uvicorn itself costs per request (HTTP parsing, the socket) is not
in these figures; benchmarks/load.py measures the whole server.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import time
import warnings

from load import BODIES  # noqa: E402  (benchmarks/load.py)

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from footlab.server.app import create_app
from footlab.sim.design import prepare

ENCODED = [json.dumps(b, separators=(",", ":")).encode() for b in BODIES]


async def request(app, body: bytes, content_type: bytes) -> int:
    scope = {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": "POST",
        "scheme": "http",
        "path": "/api/design",
        "raw_path": b"/api/design",
        "query_string": b"",
        "root_path": "",
        "headers": [
            (b"host", b"bench"),
            (b"content-type", content_type),
            (b"content-length", b"%d" % len(body)),
        ],
        "client": ("127.0.0.1", 1),
        "server": ("127.0.0.1", 80),
    }
    given = False

    async def receive():
        nonlocal given
        if not given:
            given = True
            return {"type": "http.request", "body": body, "more_body": False}
        await asyncio.Event().wait()  # no disconnect: the answer is awaited

    status = []

    async def send(message):
        if message["type"] == "http.response.start":
            status.append(message["status"])

    await app(scope, receive, send)
    return status[0]


async def cpu_per_request(app, content_type: bytes, rounds: int, clients: int) -> float:
    t = time.process_time()
    for r in range(rounds):
        codes = await asyncio.gather(
            *(request(app, ENCODED[(r + k) % len(ENCODED)], content_type) for k in range(clients))
        )
        assert set(codes) == {200}, codes
    return (time.process_time() - t) / (rounds * clients) * 1e3


async def main(a) -> None:
    app = create_app()
    paths = {"lean": b"application/json", "route": b"application/json; charset=utf-8"}
    async with app.router.lifespan_context(app):
        for ct in paths.values():
            await cpu_per_request(app, ct, 3, a.clients)  # warm-up
        ms: dict[str, list[float]] = {k: [] for k in paths}
        for _ in range(a.repeats):
            for name, ct in paths.items():
                ms[name].append(await cpu_per_request(app, ct, a.rounds, a.clients))
    print(
        f"POST /api/design inside the app, {a.clients} at a time, {a.rounds * a.clients} requests per repeat:"
    )
    for name, xs in ms.items():
        print(
            f"  {name:5s}: {statistics.median(xs):.3f} ms of CPU per request  (repeats {[round(x, 3) for x in xs]})"
        )
    ratio = statistics.median(r / lean for r, lean in zip(ms["route"], ms["lean"]))
    print(f"  route / lean: {ratio:.2f}x")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=60)
    ap.add_argument("--clients", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    prepare()
    asyncio.run(main(args))
