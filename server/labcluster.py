"""The app's side of the lab: where the lab workers are, how full they are, and placing a
new browser on the least loaded one.

``LabConfig`` says how an app runs its lab: in its own process (``workers=0``, what tests
use), in worker processes it starts and watches (``workers=N``), or in workers that
``footlab serve`` runs for several API processes (``endpoints``). Either way the app talks
to each worker's control API (``server.labworker``) over loopback HTTP with one shared
client, so there is one code path.

``LabCluster.place`` reserves a place on the worker with the fewest sessions (then the
lowest measured CPU load); the reservation is atomic in that worker, so no two browsers get
the last place. ``GET /api/lab/sessions`` aggregates every worker: each session says its
``worker``; ``count`` and ``cap`` are totals; a worker that does not answer (dead, being
restarted) is listed as down and its sessions are gone.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field

import httpx
from fastapi import APIRouter, Request

from footlab.server.labworker import TOKEN_HEADER, Endpoint
from footlab.server.scheduler import full_message
from footlab.sim.checks import FootlabError

STATUS_MAX_AGE = 0.5  # s a worker's status may be reused for placement and the page's "full" check
CONTROL_TIMEOUT = 2.0  # s for a worker's control API to answer; longer counts as down


@dataclass(frozen=True)
class LabConfig:
    """How an app runs its lab (``create_app(lab=...)``)."""

    enabled: bool = True
    workers: int = 0  # worker processes to start; 0: one lab inside the app's process
    max_sessions: int = 16  # in total, split over the workers
    port: int = 0  # viser's loopback port of an in-process lab; 0: a free one
    max_viewers: int = 500  # read-only viewers per lab worker (a session's viewers are on its worker)
    endpoints: tuple[Endpoint, ...] = field(default=())  # workers run by someone else

    def __post_init__(self) -> None:
        if not isinstance(self.port, int) or not 0 <= self.port <= 65535:
            raise FootlabError(f"lab port must be from 0 to 65535; got {self.port!r}")
        if not isinstance(self.max_sessions, int) or self.max_sessions < 1:
            raise FootlabError(f"max sessions must be an integer >= 1; got {self.max_sessions!r}")
        if not isinstance(self.max_viewers, int) or self.max_viewers < 0:
            raise FootlabError(f"max viewers must be an integer >= 0; got {self.max_viewers!r}")
        if not isinstance(self.workers, int) or self.workers < 0:
            raise FootlabError(f"lab workers must be an integer >= 0; got {self.workers!r}")


class NoSuchSession(Exception):
    """A watch link to a session that has ended (or never was)."""


class LabFull(Exception):
    """Every worker is full (or none answers): ``message`` says so to the visitor."""

    def __init__(self, message: str, running: bool = True) -> None:
        super().__init__(message)
        self.message, self.running = message, running


@dataclass(frozen=True)
class Placement:
    worker: int
    viser_port: int
    token: str


class LabCluster:
    """The lab workers as the app sees them."""

    def __init__(self, endpoints: list[Endpoint], client: httpx.AsyncClient) -> None:
        self.endpoints = list(endpoints)
        self.client = client
        self._cache: dict[int, tuple[float, dict | None]] = {}
        self._asking: dict[int, asyncio.Task] = {}  # the status request in flight, per worker
        self._placing = asyncio.Lock()

    async def _status(self, ep: Endpoint) -> dict | None:
        try:
            r = await self.client.get(
                f"{ep.url}/status", headers={TOKEN_HEADER: ep.token}, timeout=CONTROL_TIMEOUT
            )
            st = r.json() if r.status_code == 200 else None
        except (httpx.HTTPError, ValueError):
            st = None
        self._cache[ep.index] = (time.monotonic(), st)
        return st

    async def statuses(self, max_age: float = 0.0) -> list[tuple[Endpoint, dict | None]]:
        """Each worker's status (None: down), refreshed if older than ``max_age`` s."""
        now = time.monotonic()
        stale = [ep for ep in self.endpoints if now - self._cache.get(ep.index, (-1e9, None))[0] > max_age]
        if stale:
            # One request per worker at a time, whoever asks: 200 page loads arriving together
            # wait for the same answer instead of sending 200 (shielded: a waiter that goes
            # away does not cancel it for the others).
            for ep in stale:
                if ep.index not in self._asking:
                    task = asyncio.ensure_future(self._status(ep))
                    task.add_done_callback(lambda _, i=ep.index: self._asking.pop(i, None))
                    self._asking[ep.index] = task
            await asyncio.gather(*(asyncio.shield(self._asking[ep.index]) for ep in stale))
        return [(ep, self._cache.get(ep.index, (0.0, None))[1]) for ep in self.endpoints]

    async def place(self) -> Placement:
        """A reserved place on the least loaded worker; ``LabFull`` if there is none.
        One placement at a time in this process, each counted in the cached status at once,
        so that browsers arriving together are spread over the workers."""
        async with self._placing:
            live = [(ep, st) for ep, st in await self.statuses(STATUS_MAX_AGE) if st is not None]
            if not live:
                raise LabFull("the lab is not running right now; try again in a minute", running=False)
            live.sort(key=lambda e: (e[1]["count"] + e[1]["reserved"], e[1]["load"]))
            for ep, st in live:
                try:
                    r = await self.client.post(
                        f"{ep.url}/reserve", headers={TOKEN_HEADER: ep.token}, timeout=CONTROL_TIMEOUT
                    )
                except httpx.HTTPError:
                    continue
                if r.status_code == 200:
                    st["reserved"] += 1  # until the next refresh
                    body = r.json()
                    return Placement(ep.index, body["viser_port"], body["token"])
                st["reserved"] = st["cap"]  # full: skip it until the next refresh
        raise LabFull(full_message(await self.cap()))

    async def watch(self, sid: str) -> Placement:
        """A viewer's place on session ``sid``'s watch server; ``NoSuchSession`` if it is gone,
        ``LabFull`` if its worker has the most viewers it serves."""
        index = sid.split("-", 1)[0]
        ep = next((e for e in self.endpoints if str(e.index) == index), None)
        if ep is None:
            raise NoSuchSession(f"no session {sid[:40]!r}")
        try:
            r = await self.client.post(
                f"{ep.url}/watch/{sid}", headers={TOKEN_HEADER: ep.token}, timeout=CONTROL_TIMEOUT
            )
        except httpx.HTTPError:
            raise NoSuchSession("the lab worker of that session is not answering") from None
        if r.status_code == 409:
            raise LabFull(r.json()["detail"])
        if r.status_code != 200:
            raise NoSuchSession(r.json().get("detail", "no such session"))
        body = r.json()
        return Placement(ep.index, body["port"], body["token"])

    async def release(self, placed: Placement) -> None:
        """Give back ``placed`` if its browser never opened a session (no-op if it did)."""
        ep = next(e for e in self.endpoints if e.index == placed.worker)
        try:
            await self.client.post(
                f"{ep.url}/release",
                params={"token": placed.token},
                headers={TOKEN_HEADER: ep.token},
                timeout=CONTROL_TIMEOUT,
            )
        except httpx.HTTPError:
            pass  # the worker is gone, and its reservations with it

    async def any_port(self) -> int | None:
        """The viser port of some live worker (every worker serves the same client page)."""
        for _, st in await self.statuses(STATUS_MAX_AGE):
            if st is not None:
                return st["viser_port"]
        return None

    async def cap(self) -> int:
        """The whole lab's cap: every worker's, running or not (a restart comes back)."""
        rows = await self.statuses(STATUS_MAX_AGE)
        live = [st["cap"] for _, st in rows if st is not None]
        return sum(live) + (len(rows) - len(live)) * (max(live) if live else 0)

    async def full(self) -> bool:
        live = [st for _, st in await self.statuses(STATUS_MAX_AGE) if st is not None]
        return bool(live) and all(st["count"] + st["reserved"] >= st["cap"] for st in live)

    async def info(self) -> dict:
        """What GET /api/lab/sessions answers."""
        rows = await self.statuses()
        sessions, workers = [], []
        count = cap = 0
        for ep, st in rows:
            if st is None:
                workers.append({"worker": ep.index, "running": False})
                continue
            sessions += st["sessions"]
            count += st["count"]
            cap += st["cap"]
            workers.append(
                {
                    "worker": ep.index,
                    "running": True,
                    "pid": st["pid"],
                    "count": st["count"],
                    "cap": st["cap"],
                    "load": st["load"],
                    "viewers": st["viewers"],
                    "max_viewers": st["max_viewers"],
                    "event_loop": st.get("event_loop"),  # "uvloop" or "asyncio": viser's loop there
                    "cpu": st.get("cpu"),
                    "tick_ms": st.get("tick_ms"),
                }
            )
        return {"count": count, "cap": cap, "running": True, "workers": workers, "sessions": sessions}


router = APIRouter(prefix="/api/lab", tags=["lab"])


@router.get("/sessions")
async def sessions(request: Request) -> dict:
    """The live lab sessions over every lab worker: ``count`` and ``cap`` (totals), each
    worker (running or not, its pid, sessions and CPU load), and per session its worker,
    case, sim time, real-time factor (sim seconds per wall second, over the time scale asked
    for) and scene rate."""
    cluster: LabCluster | None = getattr(request.app.state, "lab", None)
    if cluster is None:
        return {"count": 0, "cap": 0, "sessions": [], "workers": [], "running": False}
    return await cluster.info()
