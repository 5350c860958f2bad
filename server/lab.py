"""The live lab's server: one viser server in which every browser gets its own biped.

``Lab`` owns one ``viser.ViserServer`` (on a loopback port, reached through
``server.proxy`` at /lab/) and a ``SessionRegistry``. Each connecting browser gets a
``LabView``: its ``Scene`` (``server.scene``), its ``Panels`` (``server.gui``) and a
``render`` hook that the registry's scheduler calls at the scene rate; what changed is
collected from both and sent in one ``client.atomic()``.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass

from fastapi import APIRouter, Request

from footlab.server.gui import Panels
from footlab.server.scene import Scene, initial_view
from footlab.server.scheduler import CapacityError, SessionRegistry
from footlab.server.session import LabSession
from footlab.sim.checks import FootlabError

log = logging.getLogger("footlab.lab")


class LabView:
    """One browser's scene and GUI, bound to its ``LabSession``."""

    def __init__(self, client, session: LabSession) -> None:
        self.client, self.session = client, session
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
        f = session.frame()
        ops: list[tuple[object, str, object]] = []  # (handle, property, value) to assign
        self.scene.draw(f, ops.append)
        if plots:
            self.panels.draw(session, f, ops.append)
        if ops:
            with self.client.atomic():
                for handle, prop, value in ops:
                    setattr(handle, prop, value)
        for text in f.notices:
            fell = text.startswith("The biped fell")
            self.client.add_notification(
                "Fall" if fell else "Reset", text, auto_close_seconds=4.0, color="red" if fell else "blue"
            )
        self.renders += 1


class Lab:
    """The viser server of the lab and its sessions (owned by the app's lifespan)."""

    def __init__(self, max_sessions: int = 16, host: str = "127.0.0.1", port: int = 0) -> None:
        import viser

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

    def _connect(self, client) -> None:
        cid = client.client_id
        if cid not in self.server.get_clients():  # gone before we began: build nothing
            return
        with self._lock:
            self._building.add(cid)
        try:
            session = self.registry.open(f"c{cid}", start=False)
        except CapacityError as e:
            with self._lock:
                self._building.discard(cid)
            client.gui.add_markdown(f"## The lab is full\n\n{e}")
            client.add_notification("The lab is full", str(e), color="red")
            return
        try:
            view = LabView(client, session)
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
            self.registry.start(session.sid, view.render)
        else:
            self.registry.close(session.sid)

    def _disconnect(self, client) -> None:
        cid = client.client_id
        with self._lock:
            self._building.discard(cid)
            view = self.views.pop(cid, None)
            if view is not None:
                view.closed = True
        self.registry.close(f"c{cid}")

    def stop(self) -> None:
        self.registry.close_all()
        self.server.stop()


@dataclass(frozen=True)
class LabConfig:
    """How an app runs its lab (``create_app(lab=...)``)."""

    enabled: bool = True
    port: int = 0  # loopback port of the viser server; 0: a free one
    max_sessions: int = 16

    def __post_init__(self) -> None:
        if not isinstance(self.port, int) or not 0 <= self.port <= 65535:
            raise FootlabError(f"lab port must be from 0 to 65535; got {self.port!r}")
        if not isinstance(self.max_sessions, int) or self.max_sessions < 1:
            raise FootlabError(f"max sessions must be an integer >= 1; got {self.max_sessions!r}")


def start_lab(config: LabConfig | None = None) -> Lab | None:
    """Start the lab's viser server on loopback (None if the config disables the lab)."""
    config = config or LabConfig()
    if not config.enabled:
        return None
    return Lab(config.max_sessions, host="127.0.0.1", port=config.port)


router = APIRouter(prefix="/api/lab", tags=["lab"])


@router.get("/sessions")
def sessions(request: Request) -> dict:
    """The live lab sessions: count, cap, and per session its case, sim time, real-time
    factor (sim seconds per wall second, over the time scale asked for) and scene rate."""
    lab: Lab | None = getattr(request.app.state, "lab", None)
    if lab is None:
        return {"count": 0, "cap": 0, "sessions": [], "running": False}
    return {**lab.registry.info(), "running": True}
