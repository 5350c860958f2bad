"""POST /api/design under concurrent load: designs that arrive together are solved together
(server.api.Coalescer), and each answer is exactly the one the request would get alone."""

from __future__ import annotations

import asyncio
import random
import threading

import httpx
import pytest

import footlab.server.api as api
from footlab.server.app import create_app

ORIGINAL_DESIGN_GROUPS = api.design_groups


def _bodies() -> list[dict]:
    """Good designs with distinct weights over several cases and feet, and bad ones of each
    kind that reaches the numerics: unknown case, wrong shape, out of range, unsolvable."""
    rng = random.Random(6)
    states = {"coupled": 4, "sum": 3, "difference": 3, "independent": 3, "alternate": 4}
    out: list[dict] = []
    for i in range(36):
        case = list(states)[i % len(states)]
        body = {"case": case, "Q_diag": [10 ** rng.uniform(-1, 2) for _ in range(states[case])]}
        if i % 4 == 1:
            body["params"] = {"ts": 0.002}
        out.append(body)
    out += [
        {"case": "coupled", "feet": 3},
        {"case": "sum", "feet": 3, "R_diag": [2.0]},
        {"case": "robot"},
        {},
        {"case": "nope"},
        {"case": "coupled", "Q_diag": [1, 2]},
        {"case": "coupled", "Q_diag": [1, 1, 0, 0]},  # undetectable: 422 with the PBH reason
        {"params": {"ts": 5}},
        {"case": "coupled", "Q_diag": ["1", 1, 1, 1]},  # refused by pydantic, never queued
    ]
    return out


def _client(app) -> httpx.AsyncClient:
    return httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test")


@pytest.fixture
def batch_sizes(monkeypatch):
    sizes: list[int] = []

    def recording(requests, **kw):
        sizes.append(len(requests))
        return ORIGINAL_DESIGN_GROUPS(requests, **kw)

    monkeypatch.setattr(api, "design_groups", recording)
    return sizes


def test_concurrent_answers_are_those_of_lone_requests(batch_sizes):
    app = create_app()
    bodies = _bodies()

    async def scenario():
        async with _client(app) as c:
            alone = [await c.post("/api/design", json=b) for b in bodies]
            n_alone = len(batch_sizes)
            together = await asyncio.gather(*(c.post("/api/design", json=b) for b in bodies))
        return alone, n_alone, together

    alone, n_alone, together = asyncio.run(scenario())
    assert all(s == 1 for s in batch_sizes[:n_alone]), "one request at a time must be solved alone"
    coalesced = batch_sizes[n_alone:]
    assert max(coalesced) > 1, f"concurrent requests were solved one by one: lots of {coalesced}"
    assert max(coalesced) <= api.COALESCE_MAX, f"lots of {coalesced}, limit {api.COALESCE_MAX}"
    assert {a.status_code for a in alone} == {200, 422}
    for body, a, t in zip(bodies, alone, together, strict=True):
        # Byte for byte: every gain, pole and error message as if the request came alone.
        assert (t.status_code, t.content) == (a.status_code, a.content), f"different answer to {body}"
    assert app.state.unexpected_errors == 0


def test_designs_run_in_a_worker_thread_not_on_the_event_loop(monkeypatch):
    threads: set[int] = set()

    def recording(requests, **kw):
        threads.add(threading.get_ident())
        return ORIGINAL_DESIGN_GROUPS(requests, **kw)

    monkeypatch.setattr(api, "design_groups", recording)

    async def scenario():
        async with _client(create_app()) as c:
            rs = await asyncio.gather(*(c.post("/api/design", json={}) for _ in range(8)))
        return threading.get_ident(), rs

    loop_thread, rs = asyncio.run(scenario())
    assert [r.status_code for r in rs] == [200] * 8
    assert threads and loop_thread not in threads, "the numerics ran on the event loop (it relays the lab)"


def test_a_bug_in_the_numerics_is_a_500_for_its_lot_and_the_queue_goes_on(monkeypatch):
    app = create_app()

    def broken(requests, **kw):
        raise RuntimeError("simulated bug")

    async def scenario():
        async with httpx.AsyncClient(
            transport=httpx.ASGITransport(app=app, raise_app_exceptions=False), base_url="http://test"
        ) as c:
            with monkeypatch.context() as m:
                m.setattr(api, "design_groups", broken)
                failed = await asyncio.gather(*(c.post("/api/design", json={}) for _ in range(3)))
            after = await c.post("/api/design", json={})
        return failed, after

    failed, after = asyncio.run(scenario())
    assert [r.status_code for r in failed] == [500] * 3
    assert "internal error (RuntimeError)" in failed[0].json()["detail"]
    assert after.status_code == 200, "the queue must serve the next request after a failed lot"
    assert app.state.unexpected_errors == 3


def test_a_cancelled_waiter_does_not_hold_up_the_others():
    req = api.DesignRequest()

    async def scenario():
        c = api.coalescer()
        tasks = [asyncio.create_task(c.design(req)) for _ in range(3)]
        await asyncio.sleep(0)  # all three queued, the solve not yet started
        tasks[1].cancel()
        done = await asyncio.gather(*tasks, return_exceptions=True)
        return done, c

    (d0, d1, d2), c = asyncio.run(scenario())
    assert isinstance(d1, asyncio.CancelledError)
    assert d0 == d2 == api.dumps(api.design_response(api.design_one(req)))
    assert c.task is None and not c.pending, "the queue must be idle once every waiter is answered"


def test_answers_are_byte_for_byte_those_of_design_one():
    # The route renders in the worker thread from the solved columns; each answer must be
    # exactly the JSON of design_response(design_one(request)), and each refusal its message.
    from pydantic import ValidationError

    app = create_app()
    bodies = _bodies()

    async def scenario():
        async with _client(app) as c:
            return await asyncio.gather(*(c.post("/api/design", json=b) for b in bodies))

    for body, r in zip(bodies, asyncio.run(scenario()), strict=True):
        try:
            req = api.DesignRequest.model_validate(body)
        except ValidationError:
            assert r.status_code == 422
            continue
        try:
            want = api.dumps(api.design_response(api.design_one(req)))
        except api.FootlabError as e:
            assert (r.status_code, r.json()["detail"]) == (422, str(e)), body
            continue
        assert (r.status_code, r.content) == (200, want), body
        assert r.headers["content-type"] == "application/json"
    assert app.state.unexpected_errors == 0


def test_the_lean_path_takes_valid_json_and_leaves_the_rest_to_the_route(batch_sizes):
    # FastDesign answers what DesignRequest.model_validate_json accepts; a design error is
    # solved once and answered by the app's handler; everything else goes to the FastAPI
    # route with the body replayed (its errors, its content-type rules).
    app = create_app()

    async def scenario():
        async with _client(app) as c:
            ok = await c.post("/api/design", json={"case": "sum"})
            bad = await c.post("/api/design", json={"case": "nope"})
            n_solves = len(batch_sizes)
            invalid = await c.post("/api/design", json={"feet": "2"})
            plain = await c.post("/api/design", content=b"{}", headers={"content-type": "text/plain"})
            utf16 = await c.post(
                "/api/design",
                content='{"case": "sum"}'.encode("utf-16"),
                headers={"content-type": "application/json"},
            )
        return ok, bad, n_solves, invalid, plain, utf16

    ok, bad, n_solves, invalid, plain, utf16 = asyncio.run(scenario())
    assert ok.status_code == 200 and ok.json()["case"] == "sum"
    assert bad.status_code == 422 and "unknown case 'nope'" in bad.json()["detail"]
    assert n_solves == 2, f"{n_solves} solves for two requests"
    assert invalid.status_code == 422 and "feet" in invalid.json()["detail"]
    # what FastAPI's route does with a body that is not declared JSON, and with UTF-16 JSON
    assert plain.status_code == 422 and "JSON object" in plain.json()["detail"]
    assert utf16.status_code == 200 and utf16.content == ok.content
    assert app.state.unexpected_errors == 0
