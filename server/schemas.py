"""The edge between JSON and ``sim``: pydantic request models, response dicts, error text.

Pydantic lives only here. Requests are parsed strictly (no strings for numbers, no NaN or
Infinity, no unknown fields) and turned into the keyword arguments of ``sim`` functions;
``sim`` itself checks shapes, symmetry, definiteness and physical ranges, so its messages
are the ones users see. Responses are plain dicts built from ``sim`` dataclasses by
``design_response``, shared by the REST API and the CLI.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, Literal

import msgspec
import numpy as np
import orjson
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    StrictInt,
    TypeAdapter,
    ValidationError,
    WrapValidator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from footlab.sim.checks import FootlabError
from footlab.sim.design import CASES, STRUCTURE_FIELDS, BatchGroup, Design
from footlab.sim.disturbances import SCENARIOS, Push, Scenario
from footlab.sim.linear_sim import MAX_STEPS
from footlab.sim.params import BalanceParams

MAX_BATCH = 1000  # designs per POST /api/design/batch
MAX_POINTS = 5000  # samples per series in POST /api/simulate
_DEFAULT = BalanceParams()


def _rectangular(m: list[list[float]]) -> list[list[float]]:
    # numpy refuses ragged nesting with a bare ValueError; say which row is off instead.
    for i, row in enumerate(m):
        if len(row) != len(m[0]):
            raise ValueError(
                f"rows must have equal length; row 0 has {len(m[0])} entries, row {i} has {len(row)}"
            )
    return m


# Strict: JSON numbers only (ints allowed), never "1.0", true, NaN or Infinity.
Num = Annotated[float, Field(strict=True, allow_inf_nan=False)]
# sim turns seconds into steps with int(round(t / ts)), which overflows for absurd t: cap it.
MAX_SECONDS = 1e6
Seconds = Annotated[float, Field(strict=True, allow_inf_nan=False, le=MAX_SECONDS)]
Vector = list[Num]
Matrix = Annotated[list[list[Num]], AfterValidator(_rectangular)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ParamsIn(_Strict):
    """Table I of the paper; ``sim.params.BalanceParams`` checks the ranges."""

    ml: Num = Field(_DEFAULT.ml, description="mass x length, kg m")
    inertia: Num = Field(_DEFAULT.inertia, description="rotational inertia about the ankle axis, kg m^2")
    g: Num = Field(_DEFAULT.g, description="gravitational acceleration, m/s^2")
    ts: Num = Field(_DEFAULT.ts, description="time step, s (at most 0.1)")
    mass: Num | None = Field(
        None, description="body mass on the feet, kg; null: (ml)^2 / inertia (point mass)"
    )
    foot_length: Num = Field(_DEFAULT.foot_length, description="heel-to-toe length, m (ankle at mid-foot)")

    def to_sim(self) -> BalanceParams:
        """The checked parameters; raises ``FootlabError``."""
        return BalanceParams(**self.model_dump())


class DesignRequest(_Strict):
    """One gain design. Every field is optional; the defaults are the paper's."""

    case: str = Field("coupled", description=f"one of {', '.join(CASES)}")
    params: ParamsIn = Field(default_factory=ParamsIn)
    feet: StrictInt = Field(2, description="number of collinear feet (cases sum, independent, coupled)")
    Q: Matrix | None = Field(None, description="state weight on the case's native state (see /api/cases)")
    R: Matrix | None = Field(None, description="input weight, one row per actuator of the native design")
    Q_diag: Vector | None = Field(None, description="shortcut: the diagonal of Q")
    R_diag: Vector | None = Field(None, description="shortcut: the diagonal of R")

    @model_validator(mode="after")
    def _one_form_per_weight(self):
        for w in ("Q", "R"):
            if getattr(self, w) is not None and getattr(self, f"{w}_diag") is not None:
                raise ValueError(f"give {w} or {w}_diag, not both")
        return self

    def to_sim(self) -> dict:
        """Keyword arguments of one ``sim.design.design_batch`` request. Params stay a dict
        so that ``design_batch`` reports their range errors per item."""
        return {
            "case": self.case,
            "params": self.params.model_dump(),
            "feet": self.feet,
            "Q": self.Q if self.Q is not None else self.Q_diag,
            "R": self.R if self.R is not None else self.R_diag,
        }


@dataclass(frozen=True)
class InvalidItem:
    """A batch item that failed validation; it becomes ``{"error": ...}`` in the results."""

    message: str


def _keep_invalid(value: Any, handler) -> DesignRequest | InvalidItem:
    # One malformed batch item must not fail the others, so its errors are kept, not raised.
    try:
        return handler(value)
    except ValidationError as e:
        return InvalidItem(validation_message(e.errors(), "a batch item"))


BatchItem = Annotated[DesignRequest, WrapValidator(_keep_invalid)]
parse_items = TypeAdapter(list[BatchItem]).validate_python  # no size limit: the CLI's batches
TOO_LARGE = "too_large"  # error type the app answers with 413 rather than 422


def _at_most_max_batch(items: Any) -> Any:
    # Count before validating: refusing 300k items should not cost validating them first.
    if isinstance(items, list) and len(items) > MAX_BATCH:
        raise PydanticCustomError(
            TOO_LARGE,
            "batch of {n} items exceeds the limit of {limit} per request",
            {"n": len(items), "limit": MAX_BATCH},
        )
    return items


DESIGN_FIELDS = ("case", "feet", "params", "states", "K", "native", "poles", "hidden", "stable", "structure")


class BatchRequest(_Strict):
    items: Annotated[list[BatchItem], BeforeValidator(_at_most_max_batch)] = Field(
        description=f"at most {MAX_BATCH} design requests"
    )
    fields: list[Literal[DESIGN_FIELDS]] | None = Field(  # type: ignore[valid-type]
        None, description="keys of each design in the results (default: all)"
    )


MUJOCO_MAX_SECONDS = 60.0  # s of simulated time per REST request on the MuJoCo engine


class PushIn(_Strict):
    t: Seconds = Field(description="start, s")
    duration: Seconds = Field(description="s, > 0")
    force: Num = Field(description="horizontal force at the centre of mass, N, + forward")

    def to_sim(self) -> Push:
        return Push(self.t, self.duration, self.force)


class ScenarioIn(_Strict):
    kind: str = Field(description=f"one of {', '.join(SCENARIOS)} (engine 'mujoco' only)")
    foot: str = Field("right", description="'left' or 'right'")
    t: Seconds = Field(0.0, description="s, when the support changes")
    heel_cut: Num | None = Field(None, description="m of sole removed at the heel (short_foot)")
    toe_cut: Num | None = Field(None, description="m of sole removed at the toe (short_foot)")
    height: Num | None = Field(None, description="m the support rises (raised_support)")

    def to_sim(self) -> Scenario:
        given = {k: v for k, v in self.model_dump().items() if v is not None}
        return Scenario(**given)


class SimulateRequest(DesignRequest):
    """A design request plus how to run it."""

    engine: str = Field(
        "linear",
        description="'linear' (Eqs. 1-4) or 'mujoco' (the MuJoCo biped: feet that rock and lift; "
        f"at most {MUJOCO_MAX_SECONDS:g} s per request)",
    )
    scenarios: list[ScenarioIn] = Field(default_factory=list, description="support changes (engine 'mujoco')")
    torque_limit: Num | None = Field(None, description="N m per ankle (engine 'mujoco'); default none")
    duration: Seconds = Field(10.0, description=f"s; at most {MAX_STEPS} time steps (duration / ts)")
    offsets: Vector | None = Field(
        None, description="offset torque per ankle, N m; default [0, -0.5] (paper)"
    )
    x0: Vector | None = Field(None, description="[theta0, theta_dot0] (rad, rad/s) or the full common state")
    pushes: list[PushIn] = Field(default_factory=list)
    K: Matrix | None = Field(
        None, description="custom gain on the common state (one row per ankle); the case is then 'custom'"
    )
    max_points: StrictInt = Field(
        1000, ge=2, le=MAX_POINTS, description=f"series length, at most {MAX_POINTS}"
    )


# Response models: for the OpenAPI document (and a contract test). Handlers return the dicts
# below directly; re-validating large series on the way out would only cost time.
Float = float | None  # null where the simulation diverged


class ErrorOut(BaseModel):
    detail: str = Field(description="what is wrong, naming the field or matrix")


class CaseOut(BaseModel):
    name: str
    description: str
    states: list[str] = Field(description="the case's native state, on which Q is defined")
    Q_shape: tuple[int, int]
    R_shape: tuple[int, int]
    weights: bool = Field(description="whether Q and R apply (not for fixed gains)")
    any_feet: bool = Field(description="whether feet != 2 is accepted")


class CasesOut(BaseModel):
    cases: list[CaseOut]
    max_feet: int


class StructureOut(BaseModel):
    P: float = Field(description="N m / rad, mean over ankles")
    D: float = Field(description="N m s / rad")
    I1: float = Field(description="1/s, gain of an ankle on its own integrator")
    I2: float = Field(description="1/s, gain on the other ankle's integrator")
    cross_coupling: float | None = Field(description="|I2| / |I1|; null when I1 = 0")
    symmetric: bool = Field(description="rows are permutations of each other, as Eq. 5")
    stability_margin: float = Field(description="max |pole| over the modes that are seen")
    spectral_radius: float = Field(description="max |pole| over all modes")


class NativeOut(BaseModel):
    states: list[str]
    K: list[list[float]] = Field(description="the gain as the paper states the case")
    Q: list[list[float]] | None = Field(description="weights used; null for fixed gains")
    R: list[list[float]] | None


class DesignOut(BaseModel):
    case: str
    feet: int
    params: dict[str, float]
    states: list[str] = Field(description="the common state [theta, theta_dot, a_left, a_right]")
    K: list[list[float]] = Field(description="gain on the common state, u = -K x, one row per ankle")
    native: NativeOut
    poles: list[tuple[float, float]] = Field(description="closed-loop eigenvalues [re, im]")
    hidden: list[bool] = Field(description="per pole: a mode no torque, angle or velocity ever shows")
    stable: bool
    structure: StructureOut


class ItemErrorOut(BaseModel):
    error: str


class DesignFieldsOut(BaseModel):
    """A design with only the ``fields`` a batch asked for."""

    case: str | None = None
    feet: int | None = None
    params: dict[str, float] | None = None
    states: list[str] | None = None
    K: list[list[float]] | None = None
    native: NativeOut | None = None
    poles: list[tuple[float, float]] | None = None
    hidden: list[bool] | None = None
    stable: bool | None = None
    structure: StructureOut | None = None


class BatchOut(BaseModel):
    results: list[DesignOut | ItemErrorOut | DesignFieldsOut] = Field(
        description='a design (only the keys in `fields`, if given) or {"error": ...}, in order'
    )


class SummaryOut(BaseModel):
    duration: float
    final: dict[str, Float]
    peak: dict[str, Float]
    settling_time: dict[str, Float] = Field(description="s; null if the signal does not settle")
    finite: bool
    fell: bool
    events: list[dict[str, Any]] = Field(description="predicted heel/toe lifts {t, kind, foot}")
    stable: bool = Field(description="the design's closed loop is stable")


class SimulateOut(BaseModel):
    engine: str
    design: DesignOut
    summary: SummaryOut
    series: dict[str, list[Float]] = Field(description="t, theta, tau_left, ..., decimated to max_points")


def design_response(d: Design, fields: list[str] | None = None) -> dict:
    """The JSON of POST /api/design for one ``sim.design.Design`` (only ``fields``, if given)."""
    if fields is not None:
        return {k: v for k, v in design_response(d).items() if k in fields}
    s = d.structure
    return {
        "case": d.case,
        "feet": d.feet,
        "params": d.params.to_dict(),
        "states": d.states,
        "K": d.K.tolist(),
        "native": {
            "states": d.native_states,
            "K": d.native_K.tolist(),
            "Q": None if d.Q is None else d.Q.tolist(),
            "R": None if d.R is None else d.R.tolist(),
        },
        "poles": [[float(p.real), float(p.imag)] for p in s.poles],
        "hidden": [bool(h) for h in s.hidden],  # per pole: a mode no torque or θ ever shows
        "stable": s.stable,
        "structure": {
            "P": s.P,
            "D": s.D,
            "I1": s.I1,
            "I2": s.I2,
            "cross_coupling": s.cross_coupling,
            "symmetric": s.symmetric,
            "stability_margin": s.stability_margin,
            "spectral_radius": s.spectral_radius,
        },
    }


def group_responses(g: BatchGroup, fields: list[str] | None = None) -> list[dict | str]:
    """``design_response`` of every row of a ``sim.design.BatchGroup`` (only ``fields``, if
    given), or the reason of a row LQR could not solve. Built from whole columns (one
    ``tolist`` each), the same dicts to the bit as ``design_response(g.design(j))``."""
    t = g.table
    K, Kn = t.K.tolist(), t.native_K.tolist()
    Q = [None] * len(t) if g.Q is None else g.Q.tolist()
    R = [None] * len(t) if g.R is None else g.R.tolist()
    if t.structure is None:  # not analysed (design_groups(analyse=False)): no poles to give
        poles = hidden = stable = cc = [None] * len(t)
        st = dict.fromkeys(STRUCTURE_FIELDS, [None] * len(t))
    else:
        poles = np.stack([t.poles.real, t.poles.imag], axis=-1).tolist()
        hidden, stable = t.hidden.tolist(), t.stable.tolist()
        st = {k: t.structure[k].tolist() for k in STRUCTURE_FIELDS}
        cc = [None if c != c else c for c in st["cross_coupling"]]  # NaN: I1 = 0
    out: list[dict | str] = []
    for j, p in enumerate(g.params):
        if t.errors[j]:
            out.append(t.errors[j])
            continue
        d = {
            "case": t.case,
            "feet": t.feet,
            "params": p.to_dict(),
            "states": t.states,
            "K": K[j],
            "native": {"states": t.native_states, "K": Kn[j], "Q": Q[j], "R": R[j]},
            "poles": poles[j],
            "hidden": hidden[j],
            "stable": stable[j],
            "structure": {
                "P": st["P"][j],
                "D": st["D"][j],
                "I1": st["I1"][j],
                "I2": st["I2"][j],
                "cross_coupling": cc[j],
                "symmetric": st["symmetric"][j],
                "stability_margin": st["stability_margin"][j],
                "spectral_radius": st["spectral_radius"][j],
            },
        }
        out.append(d if fields is None else {k: v for k, v in d.items() if k in fields})
    return out


def _plain(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):  # not C-contiguous: orjson takes only those as they are
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


def dumps(obj: Any) -> bytes:
    """Compact JSON by orjson: every non-finite float as null (JSON has no NaN or Infinity),
    numpy arrays and scalars as numbers, non-ASCII text as UTF-8."""
    return orjson.dumps(obj, default=_plain, option=orjson.OPT_SERIALIZE_NUMPY)


def _where(loc: tuple) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else f".{part}" if out else str(part)
    return out


def validation_message(errors: list[dict], whole: str = "the request body, sent as application/json,") -> str:
    """One line naming every invalid field, e.g. ``Q[0][1]: Input should be a finite number``;
    ``whole`` names the object itself when it is not an object at all."""
    lines = []
    for e in errors:
        loc = tuple(e.get("loc", ()))
        if loc[:1] == ("body",):
            loc = loc[1:]
        if e["type"] == "json_invalid":
            lines.append(f"invalid JSON body: {e.get('ctx', {}).get('error', e['msg'])}")
            continue
        if not loc and e["type"] in ("missing", "model_attributes_type", "model_type", "dict_type"):
            lines.append(f"{whole} must be a JSON object (e.g. {{}})")
            continue
        msg = e["msg"].removeprefix("Value error, ")
        given = e.get("input")
        if e["type"] != "missing" and isinstance(given, (str, int, float, bool)) and len(repr(given)) <= 40:
            msg += f"; got {given!r}"
        lines.append(f"{_where(loc)}: {msg}" if loc else msg)
    return "; ".join(lines)


# --- POST /api/design/table: one case, many designs, as columns ---------------------------
# Parsed by msgspec straight into typed, strictly checked lists (no strings or booleans for
# numbers, no NaN, no unknown fields; faster than an untyped parse, checks included: see the
# README's Dependencies), then handed to numpy. Answered by orjson, which writes numpy arrays
# as they are and NaN as null.

MAX_TABLE = 100_000  # designs per POST /api/design/table
MAX_TABLE_BODY = 64 << 20  # bytes: 100,000 rows with full per-row Q and R fit
TABLE_FIELDS = ("K", "native_K", "stable", "poles", "hidden", "structure")
TABLE_PARAMS = ("ml", "inertia", "g", "ts")


class _TableParams(msgspec.Struct, forbid_unknown_fields=True):
    ml: float | list[float] | None = None
    inertia: float | list[float] | None = None
    g: float | list[float] | None = None
    ts: float | list[float] | None = None


class _TableBody(msgspec.Struct, forbid_unknown_fields=True):
    case: str = "coupled"
    feet: int = 2
    params: _TableParams | None = None
    Q: list[list[float | list[float]]] | None = None  # [n][n] or [N][n][n]
    R: list[list[float | list[float]]] | None = None
    Q_diag: list[float | list[float]] | None = None  # [n] or [N][n]
    R_diag: list[float | list[float]] | None = None
    fields: list[str] | None = None


_table_decoder = msgspec.json.Decoder(_TableBody)


def _rows_of(value, item_depth: int) -> int:
    """Rows of a column as sent: 1 for a single item (applied to all), else its length."""
    depth, v = 0, value
    while isinstance(v, list) and v:
        depth, v = depth + 1, v[0]
    return len(value) if depth > item_depth else 1


def parse_table(body: bytes) -> tuple[dict, list[str], int]:
    """(``sim.design.design_table`` keyword arguments, fields asked for, rows) of a table
    request body; raises ``FootlabError`` naming what is wrong (a 422)."""
    if not body.strip():
        raise FootlabError("the request body, sent as application/json, must be a JSON object (e.g. {})")
    try:
        req = _table_decoder.decode(body)
    except msgspec.ValidationError as e:
        text = str(e)
        msg, _, where = text.partition(" - at `$")
        if msg.startswith("Object contains unknown field `"):
            name = ".".join(filter(None, (where.rstrip("`").lstrip("."), msg.split("`")[1])))
            raise FootlabError(
                f"{name}: Extra inputs are not permitted (a table takes case, feet, params with "
                f"{', '.join(TABLE_PARAMS)}, Q, R, Q_diag, R_diag and fields)"
            ) from None
        if not where:
            if text.startswith("Expected `object`"):
                raise FootlabError(
                    "the request body, sent as application/json, must be a JSON object (e.g. {})"
                ) from None
            raise FootlabError(msg) from None
        raise FootlabError(f"{where.rstrip('`').lstrip('.')}: {msg}") from None
    except msgspec.DecodeError as e:
        raise FootlabError(f"invalid JSON body: {e}") from None
    fields = list(TABLE_FIELDS) if req.fields is None else req.fields
    unknown = [f for f in fields if f not in TABLE_FIELDS]
    if unknown:
        raise FootlabError(f"fields: unknown field {unknown[0]!r}; choose from {', '.join(TABLE_FIELDS)}")
    params = req.params or _TableParams()
    kwargs = {k: getattr(params, k) for k in TABLE_PARAMS}
    kwargs |= {"Q": req.Q, "R": req.R, "Q_diag": req.Q_diag, "R_diag": req.R_diag}
    rows = max(
        [_rows_of(v, 0) for k, v in kwargs.items() if k in TABLE_PARAMS and v is not None]
        + [
            _rows_of(v, 1 if k.endswith("_diag") else 2)
            for k, v in kwargs.items()
            if k not in TABLE_PARAMS and v is not None
        ],
        default=1,
    )
    return {"case": req.case, "feet": req.feet, **kwargs}, fields, rows


class TableRequest(BaseModel):
    """The body of POST /api/design/table (documentation; the route parses it with msgspec)."""

    model_config = ConfigDict(extra="forbid")
    case: str = Field("coupled", description=f"one of {', '.join(CASES)}, for every row")
    feet: int = Field(2, description="number of collinear feet (cases sum, independent, coupled)")
    params: dict[Literal["ml", "inertia", "g", "ts"], float | list[float]] = Field(
        default_factory=dict,
        description="each a number for every row or a list of N (kg m, kg m^2, m/s^2, s; default Table I)",
    )
    Q: list[list[float]] | list[list[list[float]]] | None = Field(
        None, description="state weight: one [n][n] for every row, or [N][n][n]"
    )
    R: list[list[float]] | list[list[list[float]]] | None = Field(
        None, description="input weight: one [m][m] for every row, or [N][m][m]"
    )
    Q_diag: list[float] | list[list[float]] | None = Field(None, description="diagonal of Q: [n] or [N][n]")
    R_diag: list[float] | list[list[float]] | None = Field(None, description="diagonal of R: [m] or [N][m]")
    fields: list[Literal["K", "native_K", "stable", "poles", "hidden", "structure"]] | None = Field(
        None, description="columns of the answer (default: all); count, states and errors always come"
    )


class TableStructureOut(BaseModel):
    P: list[float | None]
    D: list[float | None]
    I1: list[float | None]
    I2: list[float | None]
    cross_coupling: list[float | None] = Field(description="|I2| / |I1|; null when I1 = 0")
    symmetric: list[bool | None]
    stability_margin: list[float | None]
    spectral_radius: list[float | None]


class TableOut(BaseModel):
    case: str
    feet: int
    count: int = Field(description="N, the number of rows")
    states: list[str] = Field(description="the common state [theta, theta_dot, a_left, a_right]")
    native_states: list[str]
    K: list[list[list[float]] | None] | None = Field(
        None, description="[N][feet][feet+2]; null rows: see errors"
    )
    native_K: list[list[list[float]] | None] | None = None
    stable: list[bool | None] | None = None
    poles: list[list[tuple[float, float]] | None] | None = Field(None, description="[N][n] of [re, im]")
    hidden: list[list[bool] | None] | None = None
    structure: TableStructureOut | None = None
    errors: list[str | None] = Field(description="per row: null, or why it has no design")
