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
from footlab.server.connections import (
    FULL_PATH,
    INTERNAL,
    POLICY,
    SESSION_PATH,
    TRY_AGAIN_LATER,
    close_client,
    request_path,
)
from footlab.server.gui import Panels
from footlab.server.scene import Scene, initial_view
from footlab.server.scheduler import CapacityError, Costs, SessionRegistry, full_message
from footlab.server.session import LabSession

log = logging.getLogger("footlab.lab")


FULL = "The lab is full"


class LabView:
    """One browser's scene and GUI, bound to its ``LabSession``."""

    def __init__(self, client, session: LabSession, costs: Costs | None = None) -> None:
        self.client, self.session = client, session
        self.costs = costs or Costs()
        self.renders = 0
        self.closed = False  # set on disconnect: the scheduler stops drawing before it is joined
        with client.atomic():
            self.scene = Scene(client.scene, session)
            self.panels = Panels(client, session, self.scene)

    def render(self, session: LabSession, plots: bool) -> None:
        """Draw the session's current frame (and, when ``plots``, the panel and charts).

        What changed is collected first and sent in one ``client.atomic()``; a frame with
        nothing new (quiet stance) sends nothing and does not wake viser's event loop."""
        if self.closed:
            return
        clock, add = time.thread_time, self.costs.add
        t0 = clock()
        f = session.frame()
        t1 = clock()
        ops: list[tuple[object, str, object]] = []  # (handle, property, value) to assign
        self.scene.draw(f, ops.append)
        t2 = clock()
        if plots:
            self.panels.draw(session, f, ops.append)
        t3 = clock()
        if ops:
            with self.client.atomic():
                wire.apply(ops)
        for text in f.notices:
            fell = text.startswith("The biped fell")
            self.client.add_notification(
                "Fall" if fell else "Reset", text, auto_close_seconds=4.0, color="red" if fell else "blue"
            )
        add("frame", t1 - t0)
        add("draw", t2 - t1)
        add("plots", t3 - t2)
        add("send", clock() - t3)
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
        self, max_sessions: int = 16, host: str = "127.0.0.1", port: int = 0, index: int = 0
    ) -> None:
        import viser

        self.index = index
        self.boot = secrets.token_hex(2)
        self.registry = SessionRegistry(max_sessions)
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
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
            session = self.registry.open(self.sid(cid), start=False, token=path[len(SESSION_PATH) :])
        except CapacityError as e:
            with self._lock:
                self._building.discard(cid)
            self._refuse(client, TRY_AGAIN_LATER, str(e), FULL)
            return
        try:
            view = LabView(client, session, self.registry.costs)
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
        self.registry.close(self.sid(cid))

    def stop(self) -> None:
        self.registry.close_all()
        self.server.stop()
