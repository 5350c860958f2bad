"""One student who clicks and drags as fast as a script can does not stall the others: while
one session sends 1000 *Compare* clicks and 5000 *log10 Q* slider moves within a second,
every other session stays >= 0.9x real time over the next 10 s, a new tab gets its GUI
within 3 s, and the flooding tab's place is free within 5 s of its closing.

Before (one shared thread pool running every click and value in full): the others fell to
0.04-0.15x real time for 25-31 s, a new tab waited 23-28 s, the place stayed taken ~31 s.
"""

from __future__ import annotations

import random
import time

import msgspec
import pytest
from lab_client import LabClient, wait_for
from live_server import live_server
from test_lab_proxy import sessions

from footlab.server.app import create_app
from footlab.server.labcluster import LabConfig
from footlab.server.session import LOG_WEIGHT_RANGE


@pytest.fixture(scope="module")
def lab():
    # A real lab worker process, as footlab serve runs it: the proxy (this process) and the
    # worker's scheduler do not share a GIL, as they do not in a deployment.
    app = create_app(lab=LabConfig(workers=1, max_sessions=4))
    with live_server(app, timeout=90) as base:
        yield base.replace("http://", "ws://") + "/lab", base


def lowest_rtf(base: str, ids: set[str], seconds: float) -> dict[str, float]:
    """Each session's lowest real-time factor (over its last 3 s) sampled for ``seconds``."""
    worst: dict[str, float] = {}
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for s in sessions(base)["sessions"]:
            rtf = s["real_time_factor"]
            if s["id"] in ids and rtf is not None:
                worst[s["id"]] = min(worst.get(s["id"], 9.0), rtf)
        time.sleep(0.5)
    return worst


def flood(c: LabClient, clicks: int, moves: int) -> float:
    """Send ``clicks`` Compare clicks and ``moves`` slider values as fast as possible; the time taken."""
    compare, slider = c.widget("Compare the four cases"), c.widget("log10 Q θ")
    rng = random.Random(0)
    lo, hi = LOG_WEIGHT_RANGE
    click = msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": compare, "updates": {"value": True}})
    t = time.monotonic()
    for i in range(max(clicks, moves)):
        if i < clicks:
            c.ws.send(click)
        if i < moves:
            value = round(rng.uniform(lo, hi), 1)
            c.ws.send(
                msgspec.msgpack.encode(
                    {"type": "GuiUpdateMessage", "uuid": slider, "updates": {"value": value}}
                )
            )
    return time.monotonic() - t


def test_a_flooding_tab_does_not_stall_the_others(lab):
    url, base = lab
    others = [LabClient(url=url) for _ in range(2)]
    flooder = LabClient(url=url)
    try:
        for c in (*others, flooder):
            c.widget("Controller case")
        assert wait_for(lambda: sessions(base)["count"] == 3, 5.0)
        mine = {s["id"] for s in sessions(base)["sessions"]}
        time.sleep(3.5)  # a full window of real-time factors
        # The same window without a flood: on a machine other jobs load, the bar is what
        # the sessions reach anyway (the flood must not take them below it), else 0.9.
        before = lowest_rtf(base, mine, 5.0)
        bar = min(0.9, min(before.values()) - 0.05)
        took = flood(flooder, 1000, 5000)
        assert took < 3.0, f"the flood itself took {took:.1f} s"

        t = time.monotonic()  # a new tab opened right after the flood gets its GUI quickly
        newcomer = LabClient(url=url)
        newcomer.widget("Controller case", timeout=10)
        opened = time.monotonic() - t

        worst = lowest_rtf(base, mine, 10.0)
        print(
            f"flood sent in {took:.2f} s; new tab's GUI after {opened:.2f} s; lowest real-time "
            f"factors before {before}, over the 10 s after {worst}"
        )
        assert opened < 3.0, f"a new tab waited {opened:.1f} s for its GUI"
        assert len(worst) == 3, worst
        assert all(v >= bar for v in worst.values()), (
            f"lowest real-time factors over 10 s: {worst} (bar {bar})"
        )

        count = sessions(base)["count"]
        flooder.close()
        t = time.monotonic()
        assert wait_for(lambda: sessions(base)["count"] == count - 1, 5.0), (
            "the flooding tab's place stays taken"
        )
        assert time.monotonic() - t < 5.0
        print(f"the flooding tab's place was free {time.monotonic() - t:.2f} s after it closed")
        newcomer.close()
    finally:
        for c in others:
            c.close()
