"""REST routes under /api: list the cases, design gains (one or a batch), simulate.

The handlers only translate: request model -> ``sim`` call -> response dict. Sync ``def``
handlers on purpose: the numerics are CPU-bound and FastAPI runs them in a worker thread,
off the event loop.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
from fastapi import APIRouter
from fastapi.responses import JSONResponse

from server.schemas import (
    MAX_BATCH,
    MAX_POINTS,
    MUJOCO_MAX_SECONDS,
    BatchOut,
    BatchRequest,
    CasesOut,
    DesignOut,
    DesignRequest,
    ErrorOut,
    InvalidItem,
    SimulateOut,
    SimulateRequest,
    design_response,
    finite,
)
from sim.checks import FootlabError
from sim.design import ANY_FEET, CASES, MAX_FEET, Design, design_batch, from_gains, native, weight_shapes
from sim.linear_sim import MAX_STEPS, simulate
from sim.metrics import Run, series, summarise
from sim.mujoco_sim import run as mujoco_run

# Every route may answer 422 (bad input, unsolvable design) or 413 (too large) with {"detail"}.
ERRORS = {422: {"model": ErrorOut}, 413: {"model": ErrorOut}}
router = APIRouter(prefix="/api", responses=ERRORS)


class FiniteJSONResponse(JSONResponse):
    """JSON with NaN/Infinity as null: a diverging user gain yields inf, which Starlette's
    JSONResponse would refuse (a 500) and which no strict JSON parser reads."""

    def render(self, content) -> bytes:
        return json.dumps(finite(content), allow_nan=False, separators=(",", ":")).encode()


@contextmanager
def numerics(what: str) -> Iterator[None]:
    """Run a ``sim`` call: float warnings off (non-finite results come back as null and
    ``finite: false``) and numerical breakdowns on extreme inputs reported as bad input."""
    try:
        with np.errstate(all="ignore"):
            yield
    except FootlabError:
        raise
    except (ValueError, ArithmeticError) as e:  # LinAlgError, OverflowError, ...
        raise FootlabError(
            f"the {what} failed numerically ({type(e).__name__}: {e}); the inputs may be too extreme"
        ) from e


def design_items(items: list[DesignRequest | InvalidItem]) -> list[dict]:
    """Design response or ``{"error": ...}`` per item, in order, in one vectorised call."""
    ok = [i for i, it in enumerate(items) if isinstance(it, DesignRequest)]
    try:
        with numerics("design"):
            designs = design_batch([items[i].to_sim() for i in ok])
    except FootlabError:  # one item broke the vectorised solve: isolate it
        designs = []
        for i in ok:
            try:
                with numerics("design"):
                    designs += design_batch([items[i].to_sim()])
            except FootlabError as e:
                designs.append(e)
    out: list[dict] = [{"error": it.message} if isinstance(it, InvalidItem) else {} for it in items]
    for i, d in zip(ok, designs, strict=True):
        out[i] = {"error": str(d)} if isinstance(d, FootlabError) else design_response(d)
    return out


def design_one(req: DesignRequest) -> Design:
    """The ``Design`` of one request; raises ``FootlabError`` (-> 422)."""
    with numerics("design"):
        (d,) = design_batch([req.to_sim()])
    if isinstance(d, FootlabError):
        raise d
    return d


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
        d, offsets=req.offsets, x0=req.x0, duration=req.duration, pushes=[p.to_sim() for p in req.pushes]
    )


def _mujoco(d: Design, req: SimulateRequest) -> Run:
    if req.duration > MUJOCO_MAX_SECONDS:
        raise FootlabError(
            f"duration {req.duration:g} s exceeds the MuJoCo engine's limit of {MUJOCO_MAX_SECONDS:g} s per request"
        )
    return mujoco_run(
        d,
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


@router.post("/design", summary="Design the gains of one case", response_model=DesignOut)
def design(req: DesignRequest):
    return FiniteJSONResponse(design_response(design_one(req)))


@router.post(
    "/design/batch",
    summary=f"Design up to {MAX_BATCH} gains in one vectorised call",
    description=f'Results come back in order; a bad item gives `{{"error": ...}}` in its place and '
    f"does not fail the others. At most {MAX_BATCH} items per request (more: HTTP 413).",
    response_model=BatchOut,
)
def design_many(req: BatchRequest):
    return FiniteJSONResponse({"results": design_items(req.items)})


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
