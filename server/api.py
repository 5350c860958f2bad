"""REST routes under /api: list the cases, design gains (one, a batch or a table), simulate.

The handlers only translate: request -> ``sim`` call -> response JSON. The numerics never
run on the event loop, which also relays the lab's WebSockets: sync ``def`` handlers
(batches, simulations, MuJoCo) run in FastAPI's worker threads, and the table route hands
its parse, solve and JSON to one. ``POST /api/design``, the one route clients call many times
a second, is answered by ``FastDesign`` (the framework's request handling skipped for valid
JSON) and its designs are coalesced (``Coalescer``): what arrives together is solved and
rendered together, in one vectorised call in one worker thread. As a sync ``def`` each
request hopped to a thread of its own and was solved alone, which cost several times the
server CPU per request (README, "REST API"; limiting the thread pool instead did not help).
"""

from __future__ import annotations

import asyncio
import weakref
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import anyio
import numpy as np
from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import JSONResponse, Response
from pydantic import ValidationError
from starlette.routing import Route

from footlab.server.schemas import (
    DESIGN_FIELDS,
    MAX_BATCH,
    MAX_POINTS,
    MAX_TABLE,
    MAX_TABLE_BODY,
    MUJOCO_MAX_SECONDS,
    TABLE_FIELDS,
    BatchOut,
    BatchRequest,
    CasesOut,
    DesignOut,
    DesignRequest,
    ErrorOut,
    InvalidItem,
    SimulateOut,
    SimulateRequest,
    TableOut,
    TableRequest,
    design_response,
    dumps,
    group_responses,
    parse_table,
)
from footlab.sim.checks import DesignError, FootlabError
from footlab.sim.design import (
    ANY_FEET,
    CASES,
    MAX_FEET,
    Design,
    DesignTable,
    design_batch,
    design_groups,
    design_table,
    from_gains,
    native,
    weight_shapes,
)
from footlab.sim.linear_sim import MAX_STEPS, simulate
from footlab.sim.metrics import Run, series, summarise
from footlab.sim.mujoco_sim import run as mujoco_run

# Every route may answer 422 (bad input, unsolvable design) or 413 (too large) with {"detail"}.
ERRORS = {422: {"model": ErrorOut}, 413: {"model": ErrorOut}}
router = APIRouter(prefix="/api", responses=ERRORS)


class FiniteJSONResponse(JSONResponse):
    """JSON with NaN/Infinity as null: a diverging user gain yields inf, which Starlette's
    JSONResponse would refuse (a 500) and which no strict JSON parser reads. Written by
    orjson (compiled; NaN and infinities as null in one pass, numpy arrays as they are)."""

    def render(self, content) -> bytes:
        return dumps(content)


# What a numerical breakdown on extreme inputs raises. Anything else (a ValueError, a
# TypeError, ...) out of sim is a bug: it goes on to the app's handler, a counted 500.
NUMERICAL_FAILURES = (np.linalg.LinAlgError, OverflowError, FloatingPointError, ZeroDivisionError)


@contextmanager
def numerics(what: str) -> Iterator[None]:
    """Run a ``sim`` call: float warnings off (non-finite results come back as null and
    ``finite: false``) and numerical breakdowns on extreme inputs reported as bad input."""
    try:
        with np.errstate(all="ignore"):
            yield
    except NUMERICAL_FAILURES as e:
        raise FootlabError(
            f"the {what} failed numerically ({type(e).__name__}: {e}); the inputs may be too extreme"
        ) from e


ANALYSED = {"poles", "hidden", "stable", "structure"}  # design fields that need the eigen-analysis


def design_answers(reqs: list[DesignRequest], fields: list[str] | None = None) -> list[dict | FootlabError]:
    """The ``design_response`` of each request (only ``fields``, if given) or the
    ``FootlabError`` it raised, in order: ``designs`` without a ``Design`` object per item,
    the answers built from the solved columns (``schemas.group_responses``)."""
    analyse = fields is None or bool(ANALYSED & set(fields))
    try:
        with numerics("design"):
            failed, groups = design_groups([r.to_sim() for r in reqs], analyse=analyse)
            out: list = list(failed)
            for g in groups:
                for i, a in zip(g.rows, group_responses(g, fields), strict=True):
                    out[i] = DesignError(a) if isinstance(a, str) else a
            return out
    except FootlabError as e:  # one item broke the vectorised solve: isolate it
        if len(reqs) == 1:
            return [e]
        return [a for r in reqs for a in design_answers([r], fields)]


def design_items(items: list[DesignRequest | InvalidItem], fields: list[str] | None = None) -> list[dict]:
    """Design response (only ``fields``, default all) or ``{"error": ...}`` per item, in order,
    in one vectorised call."""
    ok = [i for i, it in enumerate(items) if isinstance(it, DesignRequest)]
    out: list[dict] = [{"error": it.message} if isinstance(it, InvalidItem) else {} for it in items]
    for i, a in zip(ok, design_answers([items[i] for i in ok], fields), strict=True):
        out[i] = {"error": str(a)} if isinstance(a, FootlabError) else a
    return out


def design_one(req: DesignRequest) -> Design:
    """The ``Design`` of one request; raises ``FootlabError`` (-> 422)."""
    with numerics("design"):
        (d,) = design_batch([req.to_sim()])
    if isinstance(d, FootlabError):
        raise d
    return d


# Designs per coalesced solve, few enough that a lot holds its worker thread briefly. The kernel solves
# every item on its own, so a design comes out the same, to the last bit, whatever arrived
# with it (tests/test_load_coalesce.py).
COALESCE_MAX = 32


class Coalescer:
    """Single designs that are waiting at the same moment, solved in one vectorised call.

    ``POST /api/design`` requests queue here. One task at a time hands up to ``COALESCE_MAX``
    of them to ``rendered`` in a worker thread, then the next lot: under load, each lot is what
    arrived while the previous one was being solved. In a lot the per-design cost of the
    numerics is a fraction of a design solved alone (what remains is mostly Python per item).
    Each waiter gets what ``design_one`` would have given it, errors included: nothing is
    cached or shared between requests. One instance per event loop (``coalescer()``).
    """

    def __init__(self) -> None:
        self.pending: list[tuple[DesignRequest, asyncio.Future]] = []
        self.task: asyncio.Task | None = None

    async def design(self, req: DesignRequest) -> bytes:
        """The JSON of ``design_response(design_one(req))``, rendered in the worker thread;
        raises the ``FootlabError`` (-> 422) that ``design_one`` would."""
        loop = asyncio.get_running_loop()
        future = loop.create_future()
        self.pending.append((req, future))
        if self.task is None:  # its first step comes after this pass of the loop: others join
            self.task = loop.create_task(self._drain())
        d = await future
        if isinstance(d, FootlabError):
            raise d
        return d

    async def _drain(self) -> None:
        lot: list[tuple[DesignRequest, asyncio.Future]] = []
        try:
            while self.pending:
                lot = [(r, f) for r, f in self.pending[:COALESCE_MAX] if not f.done()]
                del self.pending[:COALESCE_MAX]
                if not lot:
                    continue
                try:
                    results = await anyio.to_thread.run_sync(rendered, [r for r, _ in lot])
                except Exception as e:  # a bug, not bad input: each waiter answers 500
                    for _, f in lot:
                        if not f.done():
                            f.set_exception(e)
                    continue
                for (_, f), d in zip(lot, results, strict=True):
                    if not f.done():  # a waiter may have been cancelled meanwhile
                        f.set_result(d)
        finally:
            self.task = None
            for _, f in lot + self.pending:  # still waiting only if this task was cancelled
                f.cancel()
            self.pending.clear()


def rendered(reqs: list[DesignRequest]) -> list[bytes | FootlabError]:
    """Per request the JSON of its design response, or its ``FootlabError``."""
    return [a if isinstance(a, FootlabError) else dumps(a) for a in design_answers(reqs)]


_coalescers: weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, Coalescer] = weakref.WeakKeyDictionary()


def coalescer() -> Coalescer:
    """The running event loop's ``Coalescer`` (tests run several loops in one process)."""
    loop = asyncio.get_running_loop()
    c = _coalescers.get(loop)
    if c is None:
        c = _coalescers[loop] = Coalescer()
    return c


def _controller(req: SimulateRequest) -> Design:
    if req.K is None:
        return design_one(req)
    given = [w for w in ("Q", "R", "Q_diag", "R_diag") if getattr(req, w) is not None]
    if given:
        raise FootlabError(f"a custom K is a fixed gain; {', '.join(given)} do not apply")
    feet = req.feet if "feet" in req.model_fields_set else len(req.K)
    if not 1 <= feet <= MAX_FEET:
        raise FootlabError(f"K must have one row per ankle, 1 to {MAX_FEET}; got {len(req.K)} rows")
    with numerics("design"):
        return from_gains(req.K, req.params.to_sim(), feet)


def _linear(d: Design, req: SimulateRequest) -> Run:
    for field in ("scenarios", "torque_limit"):
        if getattr(req, field):
            raise FootlabError(f"{field} need engine 'mujoco'; the linear model has flat, rigid feet")
    return simulate(
        d.K,
        d.params,
        offsets=req.offsets,
        x0=req.x0,
        duration=req.duration,
        pushes=[p.to_sim() for p in req.pushes],
    )


def _mujoco(d: Design, req: SimulateRequest) -> Run:
    if req.duration > MUJOCO_MAX_SECONDS:
        raise FootlabError(
            f"duration {req.duration:g} s exceeds the MuJoCo engine's limit of {MUJOCO_MAX_SECONDS:g} s per request"
        )
    return mujoco_run(
        d.K,
        d.params,
        offsets=req.offsets,
        x0=req.x0,
        duration=req.duration,
        pushes=[p.to_sim() for p in req.pushes],
        scenarios=[s.to_sim() for s in req.scenarios],
        torque_limit=req.torque_limit,
    )


# Simulators by request name; each takes the design and the request and returns a sim Run.
ENGINES: dict[str, Callable[[Design, SimulateRequest], Run]] = {"linear": _linear, "mujoco": _mujoco}


@router.get(
    "/cases", summary="The controller cases and their native design problems", response_model=CasesOut
)
def cases() -> dict:
    out = []
    for name, description in CASES.items():
        n, m = weight_shapes(name)
        out.append(
            {
                "name": name,
                "description": description,
                "states": native(name).states,
                "Q_shape": [n, n],
                "R_shape": [m, m],
                "weights": name != "robot",
                "any_feet": name in ANY_FEET,
            }
        )
    return {"cases": out, "max_feet": MAX_FEET}


async def read_body(receive) -> bytes | None:
    """A request's whole body from ASGI ``receive`` (None: the client went away)."""
    chunks = []
    while True:
        message = await receive()
        if message["type"] == "http.disconnect":
            return None
        chunks.append(message.get("body", b""))
        if not message.get("more_body", False):
            return b"".join(chunks)


def replaying(body: bytes, receive):
    """An ASGI ``receive`` that gives ``body`` once again, then what ``receive`` gives."""
    replayed = False

    async def replay():
        nonlocal replayed
        if replayed:
            return await receive()
        replayed = True
        return {"type": "http.request", "body": body, "more_body": False}

    return replay


def _json(scope) -> bool:
    return (b"content-type", b"application/json") in scope["headers"]


class FastDesign:
    """POST /api/design without FastAPI's request handling, for the requests that need none.

    The route clients call many times a second costs what the framework does per request
    more than its numerics. A JSON body that ``DesignRequest.model_validate_json`` (parse
    and checks in one compiled call) accepts is answered here: coalesced, solved and
    rendered in the worker thread, sent as is. Anything else (another content type, a body
    that fails validation, a coalesced error) goes to the FastAPI route below, with the
    body replayed, so every validation error is word for word what that route answers.
    What the coalescer raises goes to the app's handlers as the route's would: a
    ``FootlabError`` is a 422, anything else a counted 500.
    """

    def __init__(self, route) -> None:
        self.route = route  # the FastAPI route of POST /api/design (documentation, errors)

    async def __call__(self, scope, receive, send) -> None:
        body = await read_body(receive)
        if body is None:
            return
        req = None
        if _json(scope):
            try:
                req = DesignRequest.model_validate_json(body)
            except ValidationError:
                pass
        if req is not None:
            # a FootlabError goes to the app's handler, as it would from the route: a 422
            answer = await coalescer().design(req)
            headers = [(b"content-length", str(len(answer)).encode()), (b"content-type", b"application/json")]
            await send({"type": "http.response.start", "status": 200, "headers": headers})
            await send({"type": "http.response.body", "body": answer})
            return
        await self.route.handle(scope, replaying(body, receive), send)


class OffLoop:
    """A route whose body is parsed, checked and answered in a worker thread.

    FastAPI parses and validates a body on the event loop before a sync route runs in its
    thread pool; a large body (a simulation's thousands of pushes) held the loop, and every
    request behind it, meanwhile (``benchmarks/attack.py`` measures it). Here
    ``model.model_validate_json`` and the route's function run in one worker thread; a body
    that fails validation (or is not JSON) is replayed to the FastAPI route, so its errors
    are word for word that route's.
    What the function raises goes to the app's handlers, as the route's would."""

    def __init__(self, route, model, endpoint: Callable) -> None:
        self.route, self.model, self.endpoint = route, model, endpoint

    def _answer(self, body: bytes) -> Response | None:
        try:
            req = self.model.model_validate_json(body)
        except ValidationError:
            return None
        return self.endpoint(req)

    async def __call__(self, scope, receive, send) -> None:
        body = await read_body(receive)
        if body is None:
            return
        response = await anyio.to_thread.run_sync(self._answer, body) if _json(scope) else None
        if response is None:
            await self.route.handle(scope, replaying(body, receive), send)
            return
        await response(scope, receive, send)


@router.post("/design", summary="Design the gains of one case", response_model=DesignOut)
async def design(req: DesignRequest):
    # async: validation on the loop; the numerics and the JSON coalesced in a worker thread.
    return Response(await coalescer().design(req), media_type="application/json")


# Matched first (a route is found in the order added): the lean path of FastDesign.
router.routes.insert(
    0, Route("/api/design", FastDesign(router.routes[-1]), methods=["POST"], include_in_schema=False)
)


@router.post(
    "/design/batch",
    summary=f"Design up to {MAX_BATCH} gains in one vectorised call",
    description=f'Results come back in order; a bad item gives `{{"error": ...}}` in its place and '
    f"does not fail the others. `fields` picks the keys of each design (default all: "
    f"{', '.join(DESIGN_FIELDS)}). At most {MAX_BATCH} items per request (more: HTTP 413). For many "
    "designs of one case, `/api/design/table` is faster.",
    response_model=BatchOut,
)
def design_many(req: BatchRequest):
    return FiniteJSONResponse({"results": design_items(req.items, req.fields)})


@router.post(
    "/simulate",
    summary="Design (or take a custom K) and simulate",
    description="Engines: `linear` (Eqs. 1-4 in closed loop) and `mujoco` (the MuJoCo biped, at most "
    f"{MUJOCO_MAX_SECONDS:g} s; `summary.events` lists heel_lift, toe_lift, airborne, fall and reset "
    f"events and `series` adds `contact_left`/`contact_right`: flat, heel, toe or air). Duration: at most {MAX_STEPS} time "
    f"steps (duration / ts). `series` is decimated to `max_points` samples (default 1000, at most "
    f"{MAX_POINTS}). Non-finite numbers (a diverging custom K) are null. With `K`, the case is "
    "'custom' and `feet` defaults to the number of rows of K.",
    response_model=SimulateOut,
)
def simulate_(req: SimulateRequest):
    engine = ENGINES.get(req.engine)
    if engine is None:
        raise FootlabError(f"unknown engine {req.engine!r}: choose one of {', '.join(map(repr, ENGINES))}")
    d = _controller(req)
    with numerics("simulation"):
        run = engine(d, req)
        summary, samples = summarise(run), series(run, req.max_points)
    return FiniteJSONResponse(
        {
            "engine": req.engine,
            "design": design_response(d),
            "summary": {**summary, "stable": d.structure.stable},
            "series": samples,
        }
    )


router.routes.insert(
    0,
    Route(
        "/api/simulate",
        OffLoop(router.routes[-1], SimulateRequest, simulate_),
        methods=["POST"],
        include_in_schema=False,
    ),
)


# --- POST /api/design/table -------------------------------------------------------------------


def _nulled(a: np.ndarray, bad: list[int]):
    """A column for ``dumps``: the array itself, or (if some rows have no design) a list with
    null in those rows."""
    if not bad:
        return a
    rows = list(a) if a.ndim > 1 else a.tolist()
    for i in bad:
        rows[i] = None
    return rows


def table_response(t: DesignTable, fields: list[str]) -> bytes:
    """The JSON of POST /api/design/table: the fields asked for, columns of N rows."""
    bad = [i for i, e in enumerate(t.errors) if e]
    out: dict = {
        "case": t.case,
        "feet": t.feet,
        "count": len(t),
        "states": t.states,
        "native_states": t.native_states,
    }
    if "K" in fields:
        out["K"] = _nulled(t.K, bad)
    if "native_K" in fields:
        out["native_K"] = _nulled(t.native_K, bad)
    if "stable" in fields:
        out["stable"] = _nulled(t.stable, bad)
    if "poles" in fields:
        out["poles"] = _nulled(np.stack([t.poles.real, t.poles.imag], axis=-1), bad)
    if "hidden" in fields:
        out["hidden"] = _nulled(t.hidden, bad)
    if "structure" in fields:
        out["structure"] = {k: _nulled(v, bad) for k, v in t.structure.items()}
    out["errors"] = t.errors
    return dumps(out)


def _table(body: bytes) -> bytes:
    kwargs, fields, rows = parse_table(body)
    if rows > MAX_TABLE:
        raise HTTPException(413, f"table of {rows} designs exceeds the limit of {MAX_TABLE} per request")
    analyse = bool(ANALYSED & set(fields))
    with numerics("design"):
        t = design_table(**kwargs, analyse=analyse)
    return table_response(t, fields)


_table_gates: weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, asyncio.Semaphore] = (
    weakref.WeakKeyDictionary()
)


@router.post(
    "/design/table",
    summary=f"Design one case over up to {MAX_TABLE} rows of parameters and weights, as columns",
    description=f"Each of `params.ml`, `params.inertia`, `params.g`, `params.ts`, `Q_diag` ([n] or [N][n]), "
    f"`R_diag`, `Q` ([n][n] or [N][n][n]) and `R` is one value for every row or one per row; N is the "
    f"longest column, and a column of another length than 1 or N is a 422 naming the columns. Bad input in "
    f"any row (out of range, non-finite, non-symmetric or indefinite weights) is a 422 naming the row; a row "
    f"LQR cannot solve gets null in every column and its reason in `errors`, and the others are answered. "
    f"`fields` picks the columns of the answer ({', '.join(TABLE_FIELDS)}; default all). At most {MAX_TABLE} "
    f"rows (HTTP 413 beyond) and a body of {MAX_TABLE_BODY >> 20} MiB (HTTP 413). Requests are solved one "
    "at a time.",
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {"application/json": {"schema": TableRequest.model_json_schema()}},
        }
    },
    responses={200: {"model": TableOut}},
    response_class=Response,
)
async def design_table_(request: Request):
    body = await request.body()
    loop = asyncio.get_running_loop()
    gate = _table_gates.get(loop) or _table_gates.setdefault(loop, asyncio.Semaphore(1))
    async with gate:  # one table at a time: a large one holds its columns in memory while solved
        content = await anyio.to_thread.run_sync(_table, body)
    return Response(content, media_type="application/json")
