"""The one input checker: shapes, finiteness, symmetry and definiteness.

Errors name the matrix and the shape expected, in the manner of python-control's
``mateqn._check_shape``; every project error is a ``ValueError``.
"""

from __future__ import annotations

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


def check_positive(name: str, value: float, unit: str = "") -> float:
    """A finite, strictly positive scalar."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise FootlabError(f"{name} must be a number; got {value!r}") from None
    if not np.isfinite(v) or v <= 0:
        raise FootlabError(f"{name} must be finite and > 0{(' ' + unit) if unit else ''}; got {v}")
    return v


def _ctx(context: str) -> str:
    return f" {context}" if context else ""
