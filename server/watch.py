"""Watching a session read-only: a lecturer puts a student's (or their own) session on the
projector, and any number of viewers follow it live.

The first viewer of a session starts a ``Watch``: a viser server of its own on a loopback
port, holding the session's scene (``Scene``) and its read-only panels (``Readouts``) on
``server.scene`` and ``server.gui``, which viser broadcasts to every viewer connected to it.
The session's ``LabView.render`` draws each frame once into it (no physics, no design work
per viewer, and each window of messages is encoded once for all the viewers that keep up:
``server.wire``). It has no
controls: a viewer's GUI messages change nothing. The proxy reaches it at
``/lab/watch/<session id>`` after reserving a viewer's place (``Watches.reserve``); a worker
holds at most ``max_viewers`` viewers over all its sessions. A watch with no viewer for
``IDLE_WATCH`` s is stopped; closing the session stops it and disconnects its viewers.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time

from footlab.server import wire
from footlab.server.connections import POLICY, VIEWER_PATH, close_client, request_path
from footlab.server.readouts import Readouts
from footlab.server.scene import Scene, initial_view
from footlab.server.session import Frame, LabSession
from footlab.sim.checks import FootlabError

log = logging.getLogger("footlab.lab")

IDLE_WATCH = 30.0  # s a watch without viewers stays up (a projector's page reloading keeps it)
VIEWER_TTL = 15.0  # s a reserved viewer's place waits for its WebSocket
WATCH_CANVAS = (1150, 1080)  # px: a projector's 1920 x 1080 less the figures and the readout


class ViewersFull(FootlabError):
    """This worker has its ``max_viewers`` viewers already."""


class Watch:
    """One session's broadcast view: a viser server, its scene and read-only panels."""

    def __init__(self, session: LabSession, watches: Watches) -> None:
        self.session, self.watches = session, watches
        self.server = wire.quiet_server("127.0.0.1", 0)
        self.server.gui.configure_theme(show_logo=False, control_width="large")
        view = initial_view(width=WATCH_CANVAS[0], height=WATCH_CANVAS[1])
        self.server.initial_camera.fov = view.fov
        self.server.initial_camera.position = view.position
        self.server.initial_camera.look_at = view.look_at
        self.viewers: set[int] = set()
        self.idle_since = time.monotonic()
        self._lock = threading.Lock()
        with self.server.atomic():
            self.server.gui.add_markdown(
                f"**Watching session `{session.sid}`**, read-only: what its student does appears here live."
            )
            self.scene = Scene(self.server.scene, session)
            self.readouts = Readouts(self.server.gui, session, large=True)  # read from afar
            self.readouts.add_design()
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)

    @property
    def port(self) -> int:
        return self.server.get_port()

    def _connect(self, client) -> None:
        path = request_path(self.server, client.client_id)
        token = path[len(VIEWER_PATH) :] if path.startswith(VIEWER_PATH) else ""
        if not self.watches.consume(token):
            close_client(self.server, client.client_id, POLICY, "watch through footlab's /lab/watch/ page")
            return
        with self._lock:
            self.viewers.add(client.client_id)

    def _disconnect(self, client) -> None:
        with self._lock:
            had = client.client_id in self.viewers
            self.viewers.discard(client.client_id)
            if not self.viewers:
                self.idle_since = time.monotonic()
        if had:
            self.watches.left()

    def render(self, f: Frame, plots: bool) -> None:
        """Draw frame ``f`` for every viewer at once (the session's scheduler calls this)."""
        if not self.viewers:
            return
        ops: list[tuple[object, str, object]] = []
        self.scene.draw(f, ops.append)
        if plots:
            self.readouts.draw(self.session, f, ops.append)
        if ops:
            with self.server.atomic():
                wire.apply(ops)

    def stop(self) -> None:
        self.server.stop()


class Watches:
    """A worker's watches and its viewers' places (at most ``max_viewers``)."""

    def __init__(self, max_viewers: int) -> None:
        self.max_viewers = max_viewers
        self._lock = threading.Lock()
        self._tokens: dict[str, float] = {}  # reserved viewer place -> expiry
        self._viewers = 0

    def count(self) -> int:
        with self._lock:
            return self._viewers

    def reserve(self) -> str:
        """A token for one viewer's place; ``ViewersFull`` when the worker has its maximum."""
        with self._lock:
            now = time.monotonic()
            for t in [t for t, end in self._tokens.items() if end <= now]:
                del self._tokens[t]
            if self._viewers + len(self._tokens) >= self.max_viewers:
                raise ViewersFull(
                    f"this session already has the most viewers the lab serves ({self.max_viewers}); "
                    "try again when someone leaves"
                )
            token = secrets.token_urlsafe(12)
            self._tokens[token] = now + VIEWER_TTL
            return token

    def release(self, token: str) -> None:
        with self._lock:
            self._tokens.pop(token, None)

    def consume(self, token: str) -> bool:
        with self._lock:
            if self._tokens.pop(token, None) is None:
                return False
            self._viewers += 1
            return True

    def left(self) -> None:
        with self._lock:
            self._viewers = max(0, self._viewers - 1)
