"""A presenter's view of a session: any number of viewers follow it live and read-only
through its watch link, the session's physics and frames are built once for all of them,
the viewers are capped with a clear message, and the watch ends with the session."""

from __future__ import annotations

import time

import httpx
import pytest
from lab_client import LabClient, wait_for
from live_server import live_server
from test_lab_proxy import CLIENT_PAGE, sessions
from websockets.exceptions import ConnectionClosed

from footlab.server.app import create_app
from footlab.server.labcluster import LabConfig
from footlab.server.session import CASE_LABELS


@pytest.fixture(scope="module")
def lab():
    app = create_app(lab=LabConfig(max_sessions=2, max_viewers=2))
    with live_server(app) as base:
        yield base


def ws(base: str, path: str) -> str:
    return base.replace("http://", "ws://") + path


def closed_code(client: LabClient, timeout: float = 10.0):
    """The close frame a client's socket received (its reader thread ends with it)."""
    client._reader.join(timeout)
    assert not client._reader.is_alive(), "the connection should have been closed"
    return client.ws.close_code, client.ws.close_reason


def refused(url: str):
    """(code, reason) of the close a new client at ``url`` gets, at once or soon after."""
    try:
        return closed_code(LabClient(url=url))
    except ConnectionClosed as e:  # closed before the client's hello went out
        return e.rcvd.code, e.rcvd.reason


def test_viewers_follow_a_session_read_only_and_end_with_it(lab):
    base = lab
    student = LabClient(url=ws(base, "/lab"))
    try:
        student.widget("Controller case")
        assert wait_for(lambda: sessions(base)["count"] == 1, 5.0)
        row = sessions(base)["sessions"][0]
        sid, url = row["id"], row["watch_url"]
        assert url == f"/lab/watch/{sid}/" and row["viewers"] == 0
        page = httpx.get(base + url, headers={"accept-encoding": "gzip"})
        assert page.status_code == 200 and page.content == CLIENT_PAGE.read_bytes(), "viser's page, as /lab/"

        viewers = [LabClient(url=ws(base, url.rstrip("/"))) for _ in range(2)]
        try:
            for v in viewers:  # the session's readouts, live, with the running case
                v.wait(lambda _, v=v: [t for t in v.texts() if CASE_LABELS["coupled"] in t])
            assert wait_for(lambda: sessions(base)["sessions"][0]["viewers"] == 2, 5.0)
            with pytest.raises(TimeoutError):  # no controls on a watch page
                viewers[0].widget("Controller case", timeout=2)

            since = [len(v.snapshot()) for v in viewers]
            student.set("Controller case", "sum")  # the student changes the case ...
            for v, n in zip(viewers, since, strict=True):  # ... and every viewer sees it
                v.wait(lambda _, v=v, n=n: [t for t in v.texts(n) if CASE_LABELS["sum"] in t])

            # a viewer's messages change nothing: it has no widget of the session to send to
            viewers[0].send(student.widget("Controller case"), "independent")
            time.sleep(0.5)
            assert sessions(base)["sessions"][0]["case"] == "sum"

            code, reason = refused(ws(base, url.rstrip("/")))  # over the cap of 2 viewers
            assert code == 1013 and "viewers" in reason, (code, reason)
        finally:
            student.close()  # the session ends: its viewers are disconnected ...
        for v in viewers:
            closed_code(v)
        assert wait_for(lambda: sessions(base)["count"] == 0, 5)
        code, reason = refused(ws(base, url.rstrip("/")))  # ... and its link says so
        assert code == 1002 and "ended" in reason, (code, reason)
    finally:
        student.close()
