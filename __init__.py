"""footlab: *Coordinating Feet in Bipedal Balance* as a Python library, a REST API and a live lab.

The public API for notebooks and scripts. Everything here is pure numerics (``footlab.sim``);
nothing imports the web server. Names load on first use, so ``import footlab`` is quick.

>>> import footlab
>>> d = footlab.design("coupled")           # case 4, Q = R = I: Eq. 9
>>> round(d.structure.P, 2), round(d.structure.D, 2), round(d.structure.I2, 4)
(468.48, 184.88, -0.9982)
>>> run = footlab.simulate("sum", duration=10.0)   # case 1 with the paper's -0.5 N m offset
>>> round(float(1e3 * (run.cop[-1, 0] - run.cop[-1, 1])), 1)  # CoP difference after 10 s, mm
-4.5

(This file is the repository's root: ``pyproject.toml`` installs the root as ``footlab``
and its ``sim/``, ``server/``, ``static/`` and ``reproduce/`` folders as ``footlab.sim``,
``footlab.server``, ``footlab.static`` and ``footlab.reproduce``.)
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from footlab.sim.design import Design, DesignTable
    from footlab.sim.metrics import Run
    from footlab.sim.params import BalanceParams

__all__ = [
    "CASES",
    "BalanceParams",
    "Design",
    "DesignError",
    "DesignTable",
    "FootlabError",
    "Run",
    "design",
    "design_table",
    "simulate",
]

# Loaded on first use (PEP 562): name -> module that defines it.
_LAZY = {
    "BalanceParams": "footlab.sim.params",
    "FootlabError": "footlab.sim.checks",
    "DesignError": "footlab.sim.checks",
    "CASES": "footlab.sim.design",
    "Design": "footlab.sim.design",
    "DesignTable": "footlab.sim.design",
    "Run": "footlab.sim.metrics",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'footlab' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})


def design(
    case: str = "coupled",
    params: BalanceParams | None = None,
    Q=None,
    R=None,
    feet: int = 2,
) -> Design:
    """Design the gains of one controller case by LQR.

    Parameters
    ----------
    case : str
        ``sum``, ``difference``, ``independent``, ``coupled`` (cases 1-4 of Sec. III),
        ``alternate`` (Eqs. 12-13) or ``robot`` (the fixed gains of Eq. 10).
    params : BalanceParams, optional
        Table I of the paper by default (m l = 34.29 kg m, I = 52.39 kg m², g = 9.81 m/s²,
        t_s = 1 ms).
    Q, R : array_like, optional
        Weights on the case's own state and inputs: full matrices or their diagonals
        (default identity, as in the paper). ``footlab.CASES`` names the cases.
    feet : int
        Number of collinear feet (Sec. V; cases ``sum``, ``independent``, ``coupled``).

    Returns
    -------
    Design
        ``K`` [feet, feet + 2] on the common state x = [θ, θ̇, a_left, a_right] (u = -K x,
        N m per state unit), ``native_K`` as the paper states the case, and ``structure``
        (P, D, I1, I2, cross-coupling, poles, stability).

    Raises
    ------
    FootlabError
        Bad input, with a message naming it; ``DesignError`` (a ``FootlabError``) when LQR
        has no stabilising solution.

    >>> footlab.design("independent").structure.I2   # case 3 has no cross terms
    0.0
    """
    from footlab.sim.design import design as _design

    return _design(case, params, Q=Q, R=R, feet=feet)


def design_table(
    case: str = "coupled",
    *,
    ml=None,
    inertia=None,
    g=None,
    ts=None,
    Q=None,
    R=None,
    Q_diag=None,
    R_diag=None,
    feet: int = 2,
    analyse: bool = True,
) -> DesignTable:
    """Design one case over many rows of parameters and weights at once (a gain sweep).

    Every column is one value for all rows or one value per row; N, the number of
    designs, is the longest column. The rows are solved together by the compiled Riccati
    kernel, with no Python loop over them, each exactly as ``design`` would solve it alone.

    Parameters
    ----------
    case : str
        As in ``design``, for every row.
    ml, inertia, g, ts : float or array_like [N], optional
        m l (kg m), I (kg m²), g (m/s²) and the time step t_s (s); Table I by default.
    Q_diag, R_diag : array_like [n] or [N, n], optional
        Diagonals of the weights on the case's own state and inputs (default identity).
    Q, R : array_like [n, n] or [N, n, n], optional
        Full weights instead (a 1-D ``Q`` or ``R`` is a diagonal, as in ``design``).
    feet : int
        Number of collinear feet (cases ``sum``, ``independent``, ``coupled``).
    analyse : bool
        Also compute poles, stability and Eq. 5's structure per row (False: gains only,
        which skips an eigen-decomposition per row).

    Returns
    -------
    DesignTable
        Columns, row i for design i: ``K`` [N, feet, feet + 2] on the common state
        (u = -K x, N m per state unit), ``native_K``, ``stable`` [N], ``poles`` [N, n]
        (complex), ``hidden``, ``structure`` (a dict of [N] arrays: ``P``, ``D``, ``I1``,
        ``I2``, ``cross_coupling``, ``symmetric``, ``stability_margin``,
        ``spectral_radius``) and ``errors`` (None, or why that row has no design; its
        gains are then NaN).

    Raises
    ------
    FootlabError
        Columns of different lengths (naming them), or bad input in any row (naming the
        column and the row).

    >>> t = footlab.design_table("coupled", ts=[0.001, 0.002, 0.005])   # three time steps
    >>> t.K.shape, t.stable.tolist()
    ((3, 2, 4), [True, True, True])
    >>> [round(float(x), 2) for x in t.structure["P"]]   # P of Eq. 9 at t_s = 1 ms first
    [468.48, 467.82, 465.88]
    >>> t = footlab.design_table(Q_diag=[[1, 1, 1, 1], [1, 1, 0, 0]], analyse=False)
    >>> t.errors[1]
    "case 'coupled': (A, Q) is not detectable: Q puts no weight on the mode at z = 1 (1·a_left), ..."
    """
    from footlab.sim.design import design_table as _table

    return _table(
        case,
        ml=ml,
        inertia=inertia,
        g=g,
        ts=ts,
        Q=Q,
        R=R,
        Q_diag=Q_diag,
        R_diag=R_diag,
        feet=feet,
        analyse=analyse,
    )


def simulate(
    controller: Design | str | Any = "coupled",
    *,
    engine: str = "linear",
    params: BalanceParams | None = None,
    offsets=None,
    x0=None,
    duration: float = 10.0,
    pushes=(),
    **mujoco: Any,
) -> Run:
    """Run a controller on the linear model (Eqs. 1-4) or on the MuJoCo biped.

    Parameters
    ----------
    controller : Design, str or array_like
        A ``Design``, a case name (designed with Q = R = I) or a gain K [feet, feet + 2] on
        the common state.
    engine : str
        ``linear`` (flat rigid feet; foot-edge crossings are reported as predicted events)
        or ``mujoco`` (the 2.33 m biped whose feet rock and lift, stepped at 1 kHz).
    params : BalanceParams, optional
        The model's parameters (default: the Design's, or Table I).
    offsets : array_like, optional
        Offset torque per ankle, N m (default left 0, right -0.5: the paper's miscalibration).
    x0 : array_like, optional
        [θ0 (rad), θ̇0 (rad/s)] or the full common state.
    duration : float
        Simulated time, s.
    pushes : sequence of footlab.sim.disturbances.Push
        Horizontal forces at the centre of mass.
    **mujoco
        Engine ``mujoco`` only: ``scenarios``, ``noise``, ``seed``, ``auto_reset``,
        ``torque_limit`` (see ``footlab.sim.mujoco_sim.run``).

    Returns
    -------
    Run
        Time series: ``t`` (s), ``theta`` (rad), ``tau`` and ``cop`` per foot (N m; m
        forward of the ankle), ``cop_joint`` (m), ``events`` and more.

    >>> run = footlab.simulate("coupled", duration=5.0)
    >>> bool(abs(run.cop[-1, 0] - run.cop[-1, 1]) < 1e-4)   # case 4 brings the CoPs together
    True
    """
    from footlab.sim.checks import FootlabError
    from footlab.sim.design import design as _design

    if isinstance(controller, str):
        controller = _design(controller, params)
    # The simulators take a gain and parameters: unwrap a Design here.
    K = getattr(controller, "K", controller)
    params = params or getattr(controller, "params", None)
    if engine == "linear":
        if mujoco:
            raise FootlabError(f"{', '.join(sorted(mujoco))} need engine 'mujoco'")
        from footlab.sim.linear_sim import simulate as _linear

        return _linear(K, params, offsets=offsets, x0=x0, duration=duration, pushes=pushes)  # type: ignore[arg-type]  # K: a gain, not a Design
    if engine == "mujoco":
        from footlab.sim.mujoco_sim import run as _mujoco

        return _mujoco(K, params, offsets=offsets, x0=x0, duration=duration, pushes=pushes, **mujoco)  # type: ignore[arg-type]  # K: a gain, not a Design
    raise FootlabError(f"unknown engine {engine!r}: choose 'linear' or 'mujoco'")
