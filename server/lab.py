"""The live lab's server: one viser server in which every browser gets its own biped.

``Lab`` owns one ``viser.ViserServer`` (on a loopback port, reached through
``server.proxy`` at /lab/) and a ``SessionRegistry``. Each connecting browser gets a
``LabView``: its ``Scene`` (``server.scene``), its ``Panels`` (``server.gui``) and a
``render`` hook that the registry's scheduler calls at the scene rate; what changed is
collected from both and sent in one ``client.atomic()``.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time

from footlab.server import wire
from footlab.server.actions import Actions
from footlab.server.connections import (
    FULL_PATH,
    INTERNAL,
    POLICY,
    SESSION_PATH,
    TRY_AGAIN_LATER,
    close_client,
    page_origin,
    request_path,
)
from footlab.server.gui import Panels
from footlab.server.scene import Scene, initial_view
from footlab.server.scheduler import CapacityError, Costs, SessionRegistry, full_message
from footlab.server.session import Frame, LabSession
from footlab.server.watch import IDLE_WATCH, Watch, Watches
from footlab.sim.checks import FootlabError

log = logging.getLogger("footlab.lab")


FULL = "The lab is full"


class LabView:
    """One browser's scene and GUI, bound to its ``LabSession``."""

    def __init__(
        self,
        client,
        session: LabSession,
        costs: Costs | None = None,
        actions: Actions | None = None,
        share: str | None = None,
    ) -> None:
        self.client, self.session = client, session
        self.costs = costs or Costs()
        self.renders = 0
        self.closed = False  # set on disconnect: the scheduler stops drawing before it is joined
        self._pending: list[tuple[list, list[str]]] = []  # frames collected, not yet sent
        self.watch: Watch | None = None  # the broadcast view of this session, while watched
        self._frame: Frame | None = None
        self._plots = False
        with client.atomic():
            self.scene = Scene(client.scene, session)
            self.panels = Panels(client, session, self.scene, actions, share)

    def render(self, session: LabSession, plots: bool) -> None:
        """Collect what the session's current frame changes (and, when ``plots``, the panel
        and charts); ``flush`` sends it. A frame with nothing new (quiet stance) sends
        nothing and does not wake viser's event loop."""
        if self.closed:
            return
        clock, cost = time.perf_counter, self.costs.wall  # the scheduler shares its CPU by these
        t0 = clock()
        f = session.frame()
        t1 = clock()
        ops: list[tuple[object, str, object]] = []  # (handle, property, value) to assign
        self.scene.draw(f, ops.append)
        t2 = clock()
        if plots:
            self.panels.draw(session, f, ops.append)
        cost["frame"] += t1 - t0
        cost["draw"] += t2 - t1
        cost["plots"] += clock() - t2
        self._pending.append((ops, f.notices))
        self._frame, self._plots = f, self._plots or plots

    def flush(self) -> None:
        """Send what ``render`` collected: one entry of the client's buffer (``wire.batched``),
        in one ``client.atomic()`` (one wake-up of viser)."""
        pending, self._pending = self._pending, []
        if self.closed or not pending or wire.gone(self.client):
            return
        with self.client.atomic(), wire.batched(self.client):
            for ops, _ in pending:
                wire.apply(ops)
            for _, notices in pending:
                for text in notices:
                    fell = text.startswith("The biped fell")
                    self.client.add_notification(
                        "Fall" if fell else "Reset",
                        text,
                        auto_close_seconds=4.0,
                        color="red" if fell else "blue",
                    )
        self.session.frames_merged = wire.merged(self.client)
        watch, f = self.watch, self._frame
        if watch is not None and f is not None:  # once for every viewer of this session
            watch.render(f, self._plots)
        self._plots = False
        self.renders += 1


class Lab:
    """One lab worker's viser server and its sessions.

    A browser reaches it only through the app's proxy, which reserves a place first
    (``registry.reserve``) and then opens the WebSocket at ``/s/<token>``; the proxy opens
    ``/full`` for a browser it has no place for, which gets the "lab is full" page and close
    code 1013. Anything else (a direct connection to the loopback port) is refused with 1008.
    Session ids are ``<worker>-<boot>-<client>``: the worker's index, a tag of this start
    (a restarted worker reuses client numbers) and viser's client id.
    """

    def __init__(
        self,
        max_sessions: int = 16,
        host: str = "127.0.0.1",
        port: int = 0,
        index: int = 0,
        max_viewers: int = 500,
    ) -> None:
        self.index = index
        self.boot = secrets.token_hex(2)
        self.registry = SessionRegistry(max_sessions)
        self.actions = Actions()
        self.watches = Watches(max_viewers)
        self.server = wire.quiet_server(host, port)
        self.server.gui.configure_theme(show_logo=False)
        # The default preset for a typical canvas; each browser's own canvas is framed once known.
        view = initial_view()
        self.server.initial_camera.fov = view.fov
        self.server.initial_camera.position = view.position
        self.server.initial_camera.look_at = view.look_at
        self.views: dict[int, LabView] = {}
        self._lock = threading.Lock()
        self._building: set[int] = set()  # clients whose session is being built
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)

    @property
    def port(self) -> int:
        return self.server.get_port()

    def sid(self, cid: int) -> str:
        return f"{self.index}-{self.boot}-{cid}"

    def _connect(self, client) -> None:
        cid = client.client_id
        if cid not in self.server.get_clients():  # gone before we began: build nothing
            return
        path = request_path(self.server, cid)
        if path.startswith(FULL_PATH):  # + the whole lab's cap
            cap = path[len(FULL_PATH) :]
            self._refuse(client, TRY_AGAIN_LATER, full_message(int(cap) if cap.isdigit() else 0), FULL)
            return
        if not path.startswith(SESSION_PATH):
            self._refuse(client, POLICY, "connect through footlab's /lab/ page")
            return
        with self._lock:
            self._building.add(cid)
        try:
            token, _, origin = path[len(SESSION_PATH) :].partition("/")
            session = self.registry.open(self.sid(cid), start=False, token=token)
        except CapacityError as e:
            with self._lock:
                self._building.discard(cid)
            self._refuse(client, TRY_AGAIN_LATER, str(e), FULL)
            return
        try:
            share = f"{page_origin(origin)}/lab/watch/{session.sid}/"
            view = LabView(client, session, self.registry.costs, self.actions, share)
        except Exception:
            with self._lock:
                gone = cid not in self._building
            if gone:  # the tab closed mid-build: viser refuses messages for it
                log.info("lab: client %s left while its view was being built", cid)
            else:
                log.exception("lab: building the view of client %s failed", cid)
            view = None
        # viser unlists a client before it runs its disconnect callbacks, and runs connect and
        # disconnect callbacks on a thread pool: the disconnect may even run before this one.
        connected = cid in self.server.get_clients()
        with self._lock:
            alive = connected and cid in self._building  # False: the tab closed meanwhile
            self._building.discard(cid)
            if alive and view is not None:
                self.views[cid] = view
        if alive and view is not None:
            self.registry.start(
                session.sid,
                view.render,
                on_stop=lambda _s, why: self._refuse(client, INTERNAL, why, "This session stopped"),
                flush=view.flush,
            )
        else:
            self.registry.close(session.sid)

    def _refuse(self, client, code: int, message: str, title: str | None = None) -> None:
        """Tell this browser why (with a ``title``: on the page too, where viser's client
        keeps it shown while it retries) and close its WebSocket with ``code``."""
        if title is not None:
            try:
                client.gui.add_markdown(f"## {title}\n\n{message}")
                client.add_notification(title, message, color="red")
                client.flush()
            except Exception:  # the tab is gone already: nothing to tell
                pass
        close_client(self.server, client.client_id, code, message, delay=0.5 if title else 0.0)

    def _disconnect(self, client) -> None:
        cid = client.client_id
        with self._lock:
            self._building.discard(cid)
            view = self.views.pop(cid, None)
            if view is not None:
                view.closed = True
        session = self.registry.get(self.sid(cid))
        self.registry.close(self.sid(cid))
        if session is not None:
            self.actions.forget(session)  # what its tab sent before closing is dropped
        watch = view.watch if view is not None else None
        if watch is not None:  # the session is gone: so is its broadcast, and its viewers
            view.watch = None
            watch.stop()

    def watch(self, sid: str) -> tuple[int, str]:
        """(port, token) for one more viewer of session ``sid``: its watch server (started
        with its first viewer) and a reserved viewer's place. ``FootlabError`` if there is no
        such session here; ``ViewersFull`` if this worker has its maximum of viewers."""
        view = self._view(sid)
        token = self.watches.reserve()
        with self._lock:
            if view.watch is None:
                view.watch = Watch(view.session, self.watches)
            return view.watch.port, token

    def _view(self, sid: str) -> LabView:
        prefix = f"{self.index}-{self.boot}-"
        cid = sid[len(prefix) :] if sid.startswith(prefix) else ""
        with self._lock:
            view = self.views.get(int(cid)) if cid.isdigit() else None
        if view is None or view.closed:
            raise FootlabError(f"no live session {sid[:40]!r} on this lab worker")
        return view

    def viewers(self) -> dict[str, int]:
        """Viewers per watched session."""
        with self._lock:
            return {v.session.sid: len(v.watch.viewers) for v in self.views.values() if v.watch is not None}

    def stop_idle_watches(self) -> None:
        """Stop the watch servers that have had no viewer for ``IDLE_WATCH`` s."""
        now = time.monotonic()
        with self._lock:
            idle = [v for v in self.views.values() if v.watch and not v.watch.viewers]
            idle = [v for v in idle if now - v.watch.idle_since > IDLE_WATCH]
            watches = [v.watch for v in idle]
            for v in idle:
                v.watch = None
        for w in watches:
            w.stop()

    def stop(self) -> None:
        self.actions.stop()
        self.registry.close_all()
        with self._lock:
            watches = [v.watch for v in self.views.values() if v.watch is not None]
        for w in watches:
            w.stop()
        self.server.stop()
