"""The one input checker: shapes, finiteness, symmetry and definiteness.

Errors name the matrix and the shape expected, in the manner of python-control's
``mateqn._check_shape``; every project error is a ``ValueError``.
"""

from __future__ import annotations

import math

import numpy as np


class FootlabError(ValueError):
    """Any invalid input to footlab's numerics."""


class DesignError(FootlabError):
    """A gain design that cannot be solved (unstabilisable, undetectable, ...)."""


def check_matrix(
    name: str,
    value,
    shape: tuple[int, int],
    *,
    symmetric: bool = False,
    psd: bool = False,
    pd: bool = False,
    context: str = "",
) -> np.ndarray:
    """Return ``value`` as a float array after checking it, or raise ``FootlabError``.

    ``psd``/``pd`` imply ``symmetric``. ``context`` (e.g. "for case 'sum' (states θ, θ̇,
    a_sum)") is appended to the shape message so the user knows why that shape.
    """
    try:
        m = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise FootlabError(f"{name} must be a matrix of numbers") from None
    if m.shape != shape:
        raise FootlabError(
            f"Incompatible dimensions of {name} matrix; expected {shape}{_ctx(context)} but found {m.shape}"
        )
    bad = np.argwhere(~np.isfinite(m))
    if bad.size:
        i, j = bad[0]
        raise FootlabError(f"{name} must be finite; {name}[{i}][{j}] = {m[i, j]}")
    if symmetric or psd or pd:
        asym = np.abs(m - m.T)
        tol = 1e-10 * max(1.0, float(np.max(np.abs(m))))
        if np.max(asym, initial=0.0) > tol:
            i, j = np.unravel_index(np.argmax(asym), asym.shape)
            raise FootlabError(
                f"{name} must be symmetric; {name}[{i}][{j}] = {m[i, j]:g} but {name}[{j}][{i}] = {m[j, i]:g}"
            )
        m = (m + m.T) / 2
    if psd or pd:
        lo = float(np.linalg.eigvalsh(m)[0])
        scale = max(1.0, float(np.max(np.abs(m))))
        if pd and lo <= 1e-14 * scale:
            raise FootlabError(f"{name} must be positive definite; its smallest eigenvalue is {lo:.3g}")
        if psd and lo < -1e-12 * scale:
            raise FootlabError(f"{name} must be positive semidefinite; its smallest eigenvalue is {lo:.3g}")
    return m


def check_weight(name: str, value, n: int, *, pd: bool = False, context: str = "") -> np.ndarray:
    """An LQR weight: None -> identity, a length-n vector -> its diagonal, else an n x n matrix."""
    if value is None:
        return np.eye(n)
    try:
        value = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise FootlabError(f"{name} must be a matrix of numbers") from None
    if value.ndim == 1:
        d = check_vector(f"{name} diagonal", value, n, context=context)
        value = np.diag(d)
    return check_matrix(name, value, (n, n), psd=not pd, pd=pd, context=context)


def check_vector(name: str, value, length: int, *, context: str = "") -> np.ndarray:
    """Return ``value`` as a finite float vector of ``length``, or raise ``FootlabError``."""
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise FootlabError(f"{name} must be a list of numbers") from None
    if v.shape != (length,):
        raise FootlabError(f"{name} must have length {length}{_ctx(context)}; got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise FootlabError(f"{name} must be finite; got {v.tolist()}")
    return v


# -- scalars: every range and finiteness check of sim/ ---------------------------------------
# Messages name the value, its unit and its limits: "push t must be finite and >= 0 s; got -1".


def _number(name: str, value) -> float:
    if isinstance(value, bool):  # a bool is an int to Python, never a quantity here
        raise FootlabError(f"{name} must be a number; got {value!r}")
    try:
        return float(value)
    except (TypeError, ValueError, OverflowError):
        shown = repr(value) if len(repr(value)) <= 40 else repr(value)[:37] + "..."
        raise FootlabError(f"{name} must be a number; got {shown}") from None


def check_finite(name: str, value) -> float:
    """A finite real number."""
    v = _number(name, value)
    if not math.isfinite(v):
        raise FootlabError(f"{name} must be finite; got {v}")
    return v


def check_range(
    name: str,
    value,
    lo: float | None = None,
    hi: float | None = None,
    unit: str = "",
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> float:
    """A finite number within [lo, hi] (either bound may be None; ``lo_open``/``hi_open``
    exclude it), e.g. ``check_range("push t", t, 0, unit="s")``."""
    v = _number(name, value)
    too_low = lo is not None and (v <= lo if lo_open else v < lo)
    too_high = hi is not None and (v >= hi if hi_open else v > hi)
    if math.isfinite(v) and not too_low and not too_high:
        return v
    u = f" {unit}" if unit else ""
    if lo is not None and hi is not None and not (lo_open or hi_open):
        limits = f"from {lo:g} to {hi:g}{u}"
    else:
        parts = [
            f"{'>' if lo_open else '>='} {lo:g}" if lo is not None else "",
            f"{'<' if hi_open else '<='} {hi:g}" if hi is not None else "",
        ]
        limits = " and ".join(p for p in parts if p) + u
    raise FootlabError(f"{name} must be finite{' and ' + limits if limits.strip() else ''}; got {v}")


def check_positive(name: str, value, unit: str = "") -> float:
    """A finite, strictly positive number."""
    return check_range(name, value, 0.0, unit=unit, lo_open=True)


def check_choice(name: str, value, choices) -> str:
    """One of ``choices`` (a sequence, or a dict's keys); the message lists them all."""
    options = list(choices)
    if isinstance(value, str) and value in options:
        return value
    shown = repr(value) if len(repr(value)) <= 40 else repr(value)[:37] + "..."
    raise FootlabError(f"unknown {name} {shown}; choose one of {', '.join(map(repr, options))}")


def check_type(name: str, value, kind: type, what: str):
    """``value`` is a ``kind``; ``what`` names it for the user (e.g. 'footlab.sim.disturbances.Push')."""
    if not isinstance(value, kind):
        raise FootlabError(f"{name} must be a {what}; got {type(value).__name__}")
    return value


def _ctx(context: str) -> str:
    return f" {context}" if context else ""
