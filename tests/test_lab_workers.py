"""The lab in worker processes: sessions spread over the workers, a worker that is killed
is restarted while the other workers' students notice nothing, and its own students are
told and get a fresh session when their page reconnects."""

from __future__ import annotations

import asyncio
import importlib.util
import os
import selectors
import signal
import socket
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import urlsplit

import pytest
from lab_client import wait_for
from live_server import live_server
from test_lab_proxy import closed, sessions, viser_client

from footlab.server.app import create_app
from footlab.server.labcluster import LabConfig
from footlab.server.labworker import ControlServer, hold_port, split
from footlab.server.proxy import RESTARTED, WORKER_GONE


def test_places_are_split_over_the_workers_to_the_total():
    assert split(40, 2) == [20, 20] and split(41, 2) == [21, 20] and split(3, 3) == [1, 1, 1]
    assert sum(split(17, 5)) == 17


def handshakes(server_cls, n: int = 100, wait: float = 0.5) -> int:
    """Of ``n`` connections opened at once to a listening ``server_cls`` that accepts none of
    them, how many the kernel completes within ``wait`` s: what its accept queue holds (a
    dropped one is tried again only after 1 s)."""
    server = server_cls(("127.0.0.1", 0), BaseHTTPRequestHandler)  # listens; never serves
    sel = selectors.DefaultSelector()
    socks = []
    try:
        for _ in range(n):
            c = socket.socket()
            c.setblocking(False)
            c.connect_ex(server.server_address)
            sel.register(c, selectors.EVENT_WRITE)
            socks.append(c)
        done, end = 0, time.monotonic() + wait
        while done < n and (left := end - time.monotonic()) > 0:
            for key, _ in sel.select(left):
                sel.unregister(key.fileobj)
                done += key.fileobj.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR) == 0
        return done
    finally:
        for c in socks:
            c.close()
        server.server_close()


def test_the_control_api_takes_a_lecture_halls_burst_of_connections():
    """100 viewers opening a watch link at once are 100 requests to the worker's control API
    at once. socketserver's queue of 5 drops most of them (they are tried again after 1 s,
    then 3 s: past the app's 2 s timeout, and the viewer was told the session had ended)."""
    assert handshakes(ThreadingHTTPServer) < 20, "the baseline: socketserver's default queue drops them"
    assert handshakes(ControlServer) == 100


def refused(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=2).close()
    except ConnectionRefusedError:
        return True
    return False


def test_a_worker_s_control_port_is_held_for_it_between_its_runs():
    """The supervisor holds each worker's control port (bound, not listening): no other
    process takes it while the worker warms up or restarts (a port only picked once was
    taken meanwhile, and the worker could not start), and a call while no worker listens is
    refused at once rather than left waiting."""
    port, held = hold_port()
    try:
        for _ in range(2):  # a worker's run, then its restart's
            assert refused(port), "no worker listening: refused, not queued"
            with socket.socket() as other, pytest.raises(OSError):
                other.bind(("127.0.0.1", port))
            server = ControlServer(("127.0.0.1", port), BaseHTTPRequestHandler)
            assert not refused(port), "the worker binds and listens beside the hold"
            server.server_close()
    finally:
        if held is not None:
            held.close()


def test_two_workers_a_killed_one_restarts_and_the_other_is_untouched():
    app = create_app(lab=LabConfig(workers=2, max_sessions=8))
    with live_server(app, timeout=90) as base:
        info = sessions(base)
        assert info["cap"] == 8 and [w["cap"] for w in info["workers"]] == [4, 4], info
        uvloop = importlib.util.find_spec("uvloop") is not None
        assert [w["event_loop"] for w in info["workers"]] == ["uvloop" if uvloop else "asyncio"] * 2, info

        async def scenario():
            tabs = [await viser_client(base) for _ in range(4)]
            assert await asyncio.to_thread(wait_for, lambda: sessions(base)["count"] == 4, 10)
            rows = sessions(base)["sessions"]
            by_worker = {w: [s["id"] for s in rows if s["worker"] == w] for w in (0, 1)}
            assert len(by_worker[0]) == 2 and len(by_worker[1]) == 2, f"placement must spread: {by_worker}"
            victim = next(w for w in sessions(base)["workers"] if w["worker"] == 1)
            survivors = {s["id"]: s["sim_time"] for s in rows if s["worker"] == 0}
            t0 = time.monotonic()
            os.kill(victim["pid"], signal.SIGKILL)
            # its sessions leave the list within 5 s ...
            gone = await asyncio.to_thread(
                wait_for, lambda: {s["worker"] for s in sessions(base)["sessions"]} == {0}, 5.0
            )
            assert gone and time.monotonic() - t0 < 5.5, sessions(base)
            control = urlsplit(app.state.lab.endpoints[1].url).port
            with socket.socket() as other, pytest.raises(OSError):  # held for its restart
                other.bind(("127.0.0.1", control))
            # ... its students are told (with the one close code viser's client shows) ...
            closes = await asyncio.gather(*(closed(t, 3) for t in tabs), return_exceptions=True)
            told = [c for c in closes if not isinstance(c, BaseException)]
            assert len(told) == 2, closes
            assert all(c.code == RESTARTED and WORKER_GONE.startswith(c.reason) for c in told), told
            # ... the other worker's sessions run on, untouched ...
            rows = sessions(base)["sessions"]
            assert {s["id"] for s in rows} == set(survivors)
            await asyncio.sleep(1.0)
            rows = sessions(base)["sessions"]
            assert all(s["sim_time"] > survivors[s["id"]] + 0.5 for s in rows), (survivors, rows)
            # ... and the killed worker comes back, with a new process
            back = await asyncio.to_thread(
                wait_for,
                lambda: (w := sessions(base)["workers"][1])["running"] and w["pid"] != victim["pid"],
                30,
            )
            assert back, sessions(base)["workers"]
            # a reconnecting page gets a fresh session
            fresh = [await viser_client(base) for _ in range(2)]
            assert await asyncio.to_thread(wait_for, lambda: sessions(base)["count"] == 4, 10)
            for t in tabs + fresh:
                await t.close()

        asyncio.run(scenario())
