"""What a checked claim is, and the helpers every section's checks share.

Each ``claim_*`` function of the section modules returns a frozen ``Claim``: where in the
paper, the claim in one line, the numbers computed (with units), the verdict and the
reading used. Verdicts are computed from those numbers against the tolerance stated in the
claim, never fixed:

- ``reproduced``: the numbers agree with the paper within the stated tolerance;
- ``differs``: they do not (the numbers say by how much);
- ``ill-posed as printed``: the text as printed cannot be computed (dimensionally wrong,
  no LQR solution, ...); ``reading`` says what was computed instead and
  ``reading_verdict`` how that reading fares.

References ("golden values") are the paper's printed numbers, closed forms derived in the
notes, and independent solvers (scipy's Riccati solvers), never footlab's own earlier output.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from footlab.sim.params import BalanceParams

REPRODUCED, DIFFERS, ILL_POSED = "reproduced", "differs", "ill-posed as printed"
VERDICTS = (REPRODUCED, DIFFERS, ILL_POSED)
CASE_NAMES = {"sum": "Case 1", "difference": "Case 2", "independent": "Case 3", "coupled": "Case 4"}
FOUR_CASES = tuple(CASE_NAMES)
RUN_SECONDS = 10.0  # s, length of the Fig. 2 / Fig. 3 runs


def plain(v):
    """JSON-ready: arrays to lists, numpy scalars to Python, non-finite floats to None."""
    if isinstance(v, dict):
        return {str(k): plain(x) for k, x in v.items()}
    if isinstance(v, np.ndarray):
        return plain(v.tolist())
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if isinstance(v, (np.floating, np.integer)):
        v = v.item()
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


@dataclass(frozen=True)
class Number:
    """One computed quantity."""

    name: str
    value: float | list
    unit: str = ""
    note: str = ""

    def to_dict(self) -> dict:
        return {"name": self.name, "value": plain(self.value), "unit": self.unit, "note": self.note}


@dataclass(frozen=True)
class Claim:
    """One claim of the paper and what footlab found."""

    id: str
    where: str  # section / equation
    claim: str  # the claim in one line
    numbers: tuple[Number, ...]
    verdict: str  # one of VERDICTS
    tolerance: str  # what "agrees" meant
    reading: str = ""  # the reading of the paper used, where it is ambiguous or wrong
    reading_verdict: str | None = None  # verdict under the reading, if the printed text is ill-posed
    notes: str = ""

    def __post_init__(self) -> None:
        if self.verdict not in VERDICTS or self.reading_verdict not in (None, *VERDICTS):
            raise ValueError(f"claim {self.id}: verdict must be one of {VERDICTS}; got {self.verdict!r}")

    def number(self, name: str):
        for n in self.numbers:
            if n.name == name:
                return n.value
        raise KeyError(f"claim {self.id} has no number {name!r}; it has {[n.name for n in self.numbers]}")

    @classmethod
    def from_dict(cls, d: dict) -> Claim:
        """The ``Claim`` of one entry of results.json (non-finite numbers read back as None)."""
        numbers = tuple(Number(n["name"], n["value"], n["unit"], n["note"]) for n in d["numbers"])
        return cls(
            d["id"], d["where"], d["claim"], numbers, d["verdict"], d["tolerance"],
            d["reading"], d["reading_verdict"], d["notes"],
        )  # fmt: skip

    def to_dict(self) -> dict:
        return {
            "id": self.id,
            "where": self.where,
            "claim": self.claim,
            "verdict": self.verdict,
            "tolerance": self.tolerance,
            "reading": self.reading,
            "reading_verdict": self.reading_verdict,
            "notes": self.notes,
            "numbers": [n.to_dict() for n in self.numbers],
        }


def verdict(ok: bool) -> str:
    return REPRODUCED if ok else DIFFERS


def number(name: str, value, unit: str = "", note: str = "") -> Number:
    """A ``Number`` with numpy values made plain Python."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, (np.floating, np.integer, np.bool_)):
        value = value.item()
    return Number(name, value, unit, note)


def table_one(params: BalanceParams | None) -> BalanceParams:
    """``params``, or Table I's."""
    return params or BalanceParams()


def bisect(pred: Callable[[float], bool], lo: float, hi: float, iterations: int) -> tuple[float, float]:
    """Narrow [lo, hi] ``iterations`` times around where a monotone ``pred`` changes.

    Returns (a, b) with b - a = (hi - lo) / 2^iterations, pred(a) == pred(lo) and, if
    pred(lo) != pred(hi), pred(b) == pred(hi).
    """
    at_lo = pred(lo)
    for _ in range(iterations):
        m = (lo + hi) / 2
        lo, hi = (m, hi) if pred(m) == at_lo else (lo, m)
    return lo, hi
