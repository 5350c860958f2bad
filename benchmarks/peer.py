"""The peer of POST /api/design in benchmarks/load.py: what a user would write instead.

A plain FastAPI app whose POST /api/design builds the plant of Eqs. 3-4 (the t_s / I
reading) for the case asked for and calls control.dlqr per request, answering K, the
closed-loop poles and whether they are stable. It takes the bodies load.py sends (cases
coupled, sum and difference; Q_diag; params). It shares no code with footlab.

    uvicorn --app-dir benchmarks peer:app --port PORT
"""

from __future__ import annotations

import control
import numpy as np
from fastapi import FastAPI
from pydantic import BaseModel

app = FastAPI(title="dlqr peer")


class Params(BaseModel):
    ml: float = 34.29
    inertia: float = 52.39
    g: float = 9.81
    ts: float = 0.001


class DesignRequest(BaseModel):
    case: str = "coupled"
    params: Params = Params()
    Q_diag: list[float] | None = None
    R_diag: list[float] | None = None


def plant(p: Params, mix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pendulum + integrators of mixes of the ankle torques (Euler step of Eqs. 1-4)."""
    k, m = mix.shape
    A = np.eye(2 + k)
    A[0, 1] = p.ts
    A[1, 0] = p.ml * p.g / p.inertia * p.ts
    B = np.zeros((2 + k, m))
    B[1, :] = p.ts / p.inertia
    B[2:, :] = p.ts * mix
    return A, B


MIXES = {"coupled": np.eye(2), "sum": np.ones((1, 1)), "difference": np.array([[1.0, -1.0]])}


@app.post("/api/design")
def design(req: DesignRequest) -> dict:
    A, B = plant(req.params, MIXES[req.case])
    n, m = B.shape
    Q = np.diag(req.Q_diag) if req.Q_diag else np.eye(n)
    R = np.diag(req.R_diag) if req.R_diag else np.eye(m)
    K, _, poles = control.dlqr(A, B, Q, R)
    return {
        "case": req.case,
        "K": K.tolist(),
        "poles": [[p.real, p.imag] for p in poles],
        "stable": bool(np.all(np.abs(poles) < 1)),
    }
