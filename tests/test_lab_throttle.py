"""The proxy's throttle: per widget the latest update wins and arrives within INTERVAL,
other messages pass at once, and a flood beyond the budget is dropped."""

from __future__ import annotations

import asyncio
import time

import msgspec

from footlab.server import throttle
from footlab.server.throttle import Throttle


def update(uuid: str, value) -> bytes:
    return msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}})


def test_the_latest_value_of_each_widget_arrives_and_the_rest_is_coalesced():
    async def go():
        sent: list = []

        async def send(data):
            sent.append(msgspec.msgpack.decode(data) if isinstance(data, bytes) else data)

        t = Throttle(send)
        for v in range(5000):  # a slider dragged by a script
            await t.put(update("slider", v))
        await t.put(update("button", True))
        await t.put("plain text")  # not coalesced
        await asyncio.sleep(3 * throttle.INTERVAL)
        t.close()
        return sent

    sent = asyncio.run(go())
    slider = [m["updates"]["value"] for m in sent if isinstance(m, dict) and m["uuid"] == "slider"]
    assert slider[0] == 0 and slider[-1] == 4999, "the first goes at once, the last always arrives"
    assert len(slider) <= 3, f"{len(slider)} of 5000 values forwarded"
    assert "plain text" in sent and any(isinstance(m, dict) and m["uuid"] == "button" for m in sent)


def test_beyond_the_budget_messages_are_dropped():
    async def go():
        sent: list = []

        async def send(data):
            sent.append(data)

        t = Throttle(send)
        start = time.monotonic()
        for i in range(5000):  # distinct widgets: nothing to coalesce
            await t.put(update(f"w{i}", 1))
        took = time.monotonic() - start
        t.close()
        return len(sent), t.dropped, took

    n, dropped, took = asyncio.run(go())
    assert n + dropped == 5000
    assert n <= throttle.BURST + throttle.RATE * took + 1, f"{n} forwarded in {took:.3f} s"
