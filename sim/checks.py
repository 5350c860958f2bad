"""The one input checker: shapes, finiteness, symmetry and definiteness.

Errors name the matrix and the shape expected, in the manner of python-control's
``mateqn._check_shape``; every project error is a ``ValueError``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import TypeVar

import numpy as np

T = TypeVar("T")


class FootlabError(ValueError):
    """Any invalid input to footlab's numerics."""


class DesignError(FootlabError):
    """A gain design that cannot be solved (unstabilisable, undetectable, ...)."""


def check_matrix(
    name: str,
    value: object,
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
        with np.errstate(over="ignore"):  # entries near 1e308 of opposite signs: inf, not symmetric
            asym = np.abs(m - m.T)
        tol = 1e-10 * max(1.0, float(np.max(np.abs(m))))
        if np.max(asym, initial=0.0) > tol:
            i, j = np.unravel_index(np.argmax(asym), asym.shape)
            raise FootlabError(
                f"{name} must be symmetric; {name}[{i}][{j}] = {m[i, j]:g} but {name}[{j}][{i}] = {m[j, i]:g}"
            )
        m = m + (m.T - m) / 2  # the mean of m and m', without overflow near 1e308
    if psd or pd:
        lo = float(np.linalg.eigvalsh(m)[0])
        scale = max(1.0, float(np.max(np.abs(m))))
        if pd and lo <= 1e-14 * scale:
            raise FootlabError(f"{name} must be positive definite; its smallest eigenvalue is {lo:.3g}")
        if psd and lo < -1e-12 * scale:
            raise FootlabError(f"{name} must be positive semidefinite; its smallest eigenvalue is {lo:.3g}")
    return m


def check_weight(name: str, value: object, n: int, *, pd: bool = False, context: str = "") -> np.ndarray:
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


def check_vector(name: str, value: object, length: int, *, context: str = "") -> np.ndarray:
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


def _number(name: str, value: object) -> float:
    if isinstance(value, bool):  # a bool is an int to Python, never a quantity here
        raise FootlabError(f"{name} must be a number; got {value!r}")
    try:
        return float(value)  # type: ignore[arg-type]  # anything: what float() refuses is reported
    except (TypeError, ValueError, OverflowError):
        shown = repr(value) if len(repr(value)) <= 40 else repr(value)[:37] + "..."
        raise FootlabError(f"{name} must be a number; got {shown}") from None


def check_finite(name: str, value: object) -> float:
    """A finite real number."""
    v = _number(name, value)
    if not math.isfinite(v):
        raise FootlabError(f"{name} must be finite; got {v}")
    return v


def check_range(
    name: str,
    value: object,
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


def check_positive(name: str, value: object, unit: str = "") -> float:
    """A finite, strictly positive number."""
    return check_range(name, value, 0.0, unit=unit, lo_open=True)


def check_choice(name: str, value: object, choices: Iterable[str]) -> str:
    """One of ``choices`` (a sequence, or a dict's keys); the message lists them all."""
    options = list(choices)
    if isinstance(value, str) and value in options:
        return value
    shown = repr(value) if len(repr(value)) <= 40 else repr(value)[:37] + "..."
    raise FootlabError(f"unknown {name} {shown}; choose one of {', '.join(map(repr, options))}")


def check_type(name: str, value: object, kind: type[T], what: str) -> T:
    """``value`` is a ``kind``; ``what`` names it for the user (e.g. 'footlab.sim.disturbances.Push')."""
    if not isinstance(value, kind):
        raise FootlabError(f"{name} must be a {what}; got {type(value).__name__}")
    return value


def _ctx(context: str) -> str:
    return f" {context}" if context else ""


# --- stacks: the checks above on N items at once, with the same message per item ------------
# Each returns the checked stack and one message (or None) per item: what the scalar check
# would have raised for that item alone. The numpy work is done on the whole stack; Python
# runs only to word the messages of the items that fail.


def check_matrix_stack(
    name: str, m: np.ndarray, *, symmetric: bool = False, psd: bool = False, pd: bool = False
) -> tuple[np.ndarray, list[str | None]]:
    """``check_matrix`` of each item of a float stack ``m`` [N, r, c] (one shape for all, so
    the caller checks it). Items that fail come back unchanged; the others symmetrised if asked."""
    N, r, c = m.shape
    errors: list[str | None] = [None] * N
    flat = m.reshape(N, r * c)
    finite = np.isfinite(flat)
    bad = ~finite.all(axis=1)
    for k in np.flatnonzero(bad):
        i, j = divmod(int(np.argmin(finite[k])), c)  # the first non-finite entry, as argwhere
        errors[k] = f"{name} must be finite; {name}[{i}][{j}] = {m[k, i, j]}"
    if not (symmetric or psd or pd) or N == 0:
        return m, errors
    with np.errstate(invalid="ignore", over="ignore"):  # non-finite items, already refused
        mt = np.swapaxes(m, 1, 2)
        asym = np.abs(m - mt).reshape(N, r * c)
        tol = 1e-10 * np.maximum(1.0, np.abs(flat).max(axis=1))
        skew = (asym.max(axis=1) > tol) & ~bad
    for k in np.flatnonzero(skew):
        i, j = divmod(int(np.argmax(asym[k])), c)
        errors[k] = (
            f"{name} must be symmetric; {name}[{i}][{j}] = {m[k, i, j]:g} but {name}[{j}][{i}] = {m[k, j, i]:g}"
        )
    ok = ~(bad | skew)
    sym = m.copy()
    sym[ok] = m[ok] + (mt[ok] - m[ok]) / 2  # as check_matrix
    if psd or pd:
        lo = np.zeros(N)
        lo[ok] = np.linalg.eigvalsh(sym[ok])[:, 0]  # LAPACK per item: the scalar check's bits
        scale = np.maximum(1.0, np.abs(sym.reshape(N, r * c)).max(axis=1, initial=0.0))
        fails = ok & ((lo <= 1e-14 * scale) if pd else (lo < -1e-12 * scale))
        what = "positive definite" if pd else "positive semidefinite"
        for k in np.flatnonzero(fails):
            errors[k] = f"{name} must be {what}; its smallest eigenvalue is {float(lo[k]):.3g}"
    return sym, errors


def check_weight_stack(
    name: str, value: np.ndarray, n: int, *, diagonal: bool, pd: bool = False, context: str = ""
) -> tuple[np.ndarray, list[str | None]]:
    """``check_weight`` of each item of a float stack: diagonals [N, n] if ``diagonal``, else
    matrices [N, n, n]. Returns (matrices [N, n, n], message or None per item). A stack of
    the wrong item shape raises ``FootlabError`` with the message every item would get."""
    value = np.asarray(value, dtype=float)
    N = value.shape[0]
    if diagonal:
        if value.shape[1:] != (n,):
            raise FootlabError(
                f"{name} diagonal must have length {n}{_ctx(context)}; got shape {value.shape[1:]}"
            )
        errors: list[str | None] = [None] * N
        finite = np.isfinite(value).all(axis=1)
        for k in np.flatnonzero(~finite):
            errors[k] = f"{name} diagonal must be finite; got {value[k].tolist()}"
        full = np.zeros((N, n, n))
        full[:, np.arange(n), np.arange(n)] = value
        # A diagonal is symmetric, and its smallest eigenvalue is its smallest entry: LAPACK's
        # eigvalsh returns exactly that (the tridiagonal form of a diagonal is itself) unless
        # it rescales the matrix, which it does for largest entries beyond ~1e±146. Only the
        # rows that fail the definiteness test, or that LAPACK would rescale, go through
        # check_matrix_stack, so that every decision and message is the scalar checker's.
        amax = np.abs(value).max(axis=1, initial=0.0)
        lo = value.min(axis=1, initial=np.inf)
        scale = np.maximum(1.0, amax)
        fails = (lo <= 1e-14 * scale) if pd else (lo < -1e-12 * scale)
        slow = finite & (fails | ((amax != 0) & ((amax < 1e-140) | (amax > 1e140))))
        if slow.any():
            rows = np.flatnonzero(slow)
            full[rows], more = check_matrix_stack(name, full[rows], psd=not pd, pd=pd)
            for k, e in zip(rows, more):
                errors[k] = e
        return full, errors
    else:
        if value.shape[1:] != (n, n):
            raise FootlabError(
                f"Incompatible dimensions of {name} matrix; expected {(n, n)}{_ctx(context)} but found {value.shape[1:]}"
            )
        full, errors = value, [None] * N
    checked, more = check_matrix_stack(name, full, psd=not pd, pd=pd)
    return checked, [e or f for e, f in zip(errors, more)]


def check_weights(
    name: str, values: Sequence[object], n: int, *, pd: bool = False, context: str = ""
) -> tuple[np.ndarray, list[str | None]]:
    """``check_weight`` of each of a list of weights as given (None, diagonals, matrices, or
    anything else), the ones of the right shapes checked as two stacks (diagonals, matrices).
    Returns (matrices [N, n, n], identity where None or failed; message or None per item)."""
    N = len(values)
    out = np.broadcast_to(np.eye(n), (N, n, n)).copy()
    errors: list[str | None] = [None] * N
    diag: list[int] = []
    full: list[int] = []
    arrays: dict[int, np.ndarray] = {}  # the items of the right shapes
    for k, v in enumerate(values):
        if v is None:
            continue
        try:
            a = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            errors[k] = f"{name} must be a matrix of numbers"
            continue
        if a.shape == (n,):
            diag.append(k)
        elif a.shape == (n, n):
            full.append(k)
        else:  # a shape error: the scalar check words it
            try:
                check_weight(name, a, n, pd=pd, context=context)
            except FootlabError as e:
                errors[k] = str(e)
            continue
        arrays[k] = a
    for rows, is_diag in ((diag, True), (full, False)):
        if rows:
            checked, errs = check_weight_stack(
                name, np.stack([arrays[k] for k in rows]), n, diagonal=is_diag, pd=pd, context=context
            )
            for k, m, err in zip(rows, checked, errs):
                if err:
                    errors[k] = err
                else:
                    out[k] = m
    return out, errors


def check_positive_stack(name: str, values: np.ndarray, unit: str = "") -> list[str | None]:
    """``check_positive`` of each entry of a float array: a message or None per entry."""
    values = np.asarray(values, dtype=float)
    errors: list[str | None] = [None] * values.size
    with np.errstate(invalid="ignore"):
        bad = ~(np.isfinite(values) & (values > 0))
    for k in np.flatnonzero(bad):
        errors[k] = f"{name} must be finite and > 0{(' ' + unit) if unit else ''}; got {float(values[k])}"
    return errors
