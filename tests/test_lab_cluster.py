"""The app's view of its lab workers: status requests are shared by whoever asks at the same
time (200 page loads arriving together once sent 200 status requests to each worker).

The workers' control API is answered here by an httpx transport that counts the requests
and answers slowly, so that the callers overlap; the cluster's client is a real httpx client.
"""

from __future__ import annotations

import asyncio

import httpx

from footlab.server.labcluster import LabCluster
from footlab.server.labworker import Endpoint


def cluster(asked: list[str], delay: float = 0.05) -> LabCluster:
    async def answer(request: httpx.Request) -> httpx.Response:
        asked.append(request.url.host + str(request.url.port))
        await asyncio.sleep(delay)
        return httpx.Response(200, json={"count": 0, "reserved": 0, "cap": 4, "load": 0.0, "viser_port": 1})

    client = httpx.AsyncClient(transport=httpx.MockTransport(answer))
    return LabCluster([Endpoint(0, "http://w0:1", "t"), Endpoint(1, "http://w1:2", "t")], client)


def test_callers_at_the_same_time_share_one_request_per_worker():
    async def go() -> None:
        asked: list[str] = []
        lab = cluster(asked)
        rows = await asyncio.gather(*(lab.statuses(0.5) for _ in range(200)))
        assert sorted(asked) == ["w01", "w12"], f"{len(asked)} requests for 200 callers"
        assert all(st is not None and st["cap"] == 4 for r in rows for _, st in r)
        # a minute's age: reused however slowly a loaded machine gets here (0.5 s failed once in CI)
        await asyncio.gather(*(lab.statuses(60.0) for _ in range(50)))
        assert len(asked) == 2, "a fresh status is reused"
        await asyncio.gather(*(lab.statuses(0.0) for _ in range(50)))
        assert len(asked) == 4, "a caller that wants it fresh asks again, once per worker"
        await lab.client.aclose()

    asyncio.run(go())


def test_a_caller_that_goes_away_does_not_cancel_the_others_answer():
    async def go() -> None:
        asked: list[str] = []
        lab = cluster(asked, delay=0.2)
        first = asyncio.ensure_future(lab.statuses(0.0))
        await asyncio.sleep(0.05)
        second = asyncio.ensure_future(lab.statuses(0.0))
        await asyncio.sleep(0.01)
        first.cancel()
        rows = await second
        assert all(st is not None for _, st in rows), rows
        assert len(asked) == 2, asked
        await lab.client.aclose()

    asyncio.run(go())
