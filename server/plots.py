"""Axis ranges, ticks and uPlot options for the lab's plots, computed on the server.

uPlot's options reach the browser as JSON, so nothing can be a JavaScript function: the
range, the tick positions and their labels are chosen here and sent as ``scales`` and
``axes`` whenever they change (rarely: ranges snap to round steps and keep while the data
fits them). Rules, so that a plot reads:

- a range never spans less than ``min_half`` either side of zero (numerical noise about a
  settled value is not blown up to fill the plot);
- ticks fall on 1, 2 or 5 × 10^k, labelled with as many decimals as the step needs, so no
  two ticks read the same, and the axis is wide enough for the longest label;
- physical limits (a foot's heel and toe edges) are drawn as labelled lines when in range;
- ``fixed`` ranges (the foot, the torque that puts a CoP at an edge, the lean the feet can
  hold) let two runs be compared by eye.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

EDGE_COLOUR = "#c0392b"  # the foot's edges, on every plot and in the force plate
SHRINK = 0.4  # a range is kept while the data spans at least this fraction of it


@dataclass(frozen=True)
class Axis:
    """A y range and its ticks (positions and labels)."""

    lo: float
    hi: float
    ticks: tuple[float, ...]
    labels: tuple[str, ...]


def nice_step(span: float, target: int = 5) -> float:
    """The 1-2-5 step that splits ``span`` into about ``target`` intervals (at most that many)."""
    if not (math.isfinite(span) and span > 0):
        return 1.0
    raw = span / target
    mag = 10.0 ** math.floor(math.log10(raw))
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * mag >= raw * (1 - 1e-9):
            return m * mag
    return 10.0 * mag


def label(v: float, decimals: int) -> str:
    """A tick label: ``decimals`` places, a true minus sign, and 0 never signed."""
    s = f"{v:.{decimals}f}"
    if float(s) == 0.0:
        return f"{0.0:.{decimals}f}"
    return s.replace("-", "−")


def ticks(lo: float, hi: float, step: float) -> tuple[tuple[float, ...], tuple[str, ...]]:
    decimals = max(0, -math.floor(math.log10(step) + 1e-9))
    first = math.ceil(lo / step - 1e-9)
    last = math.floor(hi / step + 1e-9)
    vals = tuple(round(k * step, decimals + 3) for k in range(first, last + 1))
    return vals, tuple(label(v, decimals) for v in vals)


def axis(
    lo_data: float,
    hi_data: float,
    min_half: float,
    fixed: tuple[float, float] | None = None,
    current: Axis | None = None,
    target: int = 5,
) -> Axis:
    """The y axis for data spanning [lo_data, hi_data] (NaN: no data).

    With ``fixed`` the range is that one. Otherwise it holds [-min_half, min_half] and the
    data, snapped outward to the tick step; ``current`` is kept while it holds the data and
    the data fill at least ``SHRINK`` of it (no flicker between two ranges)."""
    if fixed is not None:
        lo, hi = fixed
        vals, labels = ticks(lo, hi, nice_step(hi - lo, target))
        return Axis(lo, hi, vals, labels)
    lo = min(lo_data, -min_half) if math.isfinite(lo_data) else -min_half
    hi = max(hi_data, min_half) if math.isfinite(hi_data) else min_half
    if (
        current is not None
        and current.lo <= lo
        and hi <= current.hi
        and hi - lo >= SHRINK * (current.hi - current.lo)
    ):
        return current
    step = nice_step(hi - lo, target)
    lo, hi = math.floor(lo / step + 1e-9) * step, math.ceil(hi / step - 1e-9) * step
    if hi - lo < 2 * step:  # a value on a tick: keep a step of room above and below
        lo, hi = lo - step, hi + step
    vals, labels = ticks(lo, hi, step)
    return Axis(lo, hi, vals, labels)


def extent(*arrays) -> tuple[float, float]:
    """(min, max) over the finite values of ``arrays`` (NaN, NaN if there are none)."""
    lo, hi = math.inf, -math.inf
    for a in arrays:
        if len(a):
            f = a[np.isfinite(a)]
            if f.size:
                lo, hi = min(lo, float(f.min())), max(hi, float(f.max()))
    return (lo, hi) if lo <= hi else (math.nan, math.nan)


def options(
    ax: Axis,
    unit: str,
    font_px: int = 12,
    edges: tuple[tuple[float, str], ...] = (),
    x_range: tuple[float, float] | None = None,
) -> dict:
    """uPlot ``scales``, ``axes`` and ``padding`` for a time plot with y axis ``ax``.

    ``edges``: (value, name) of limits drawn as labelled lines on the right when in range."""
    font = f"{font_px}px sans-serif"
    width = math.ceil(max(len(s) for s in ax.labels) * 0.62 * font_px) + 12
    shown = [(v, n) for v, n in edges if ax.lo <= v <= ax.hi]
    axes = [
        {"label": "t (s)", "font": font, "labelFont": font, "labelSize": font_px + 6, "size": font_px + 14},
        {
            "label": unit,
            "splits": list(ax.ticks),
            "values": list(ax.labels),
            "size": width,
            "font": font,
            "labelFont": font,
            "labelSize": font_px + 6,
            "gap": 4,
        },
        {
            "scale": "y",
            "side": 1,
            "show": bool(shown),
            "splits": [v for v, _ in shown],
            "values": [n for _, n in shown],
            "stroke": EDGE_COLOUR,
            "font": font,
            "size": math.ceil(max([len(n) for _, n in shown] or [1]) * 0.62 * font_px) + 10 if shown else 0,
            "grid": {"show": True, "stroke": EDGE_COLOUR, "width": 1.5, "dash": [6, 4]},
            "ticks": {"show": False},
        },
    ]
    x = {"time": False} if x_range is None else {"time": False, "range": list(x_range)}
    return {
        "scales": {"x": x, "y": {"range": [ax.lo, ax.hi]}},
        "axes": tuple(axes),
        "padding": (font_px // 2 + 4, 8, 0, 0),
    }


def extents(series: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``extent`` of each row of ``series`` (a series per row, C-contiguous: numpy reduces a
    row ~10x faster than a column): (min, max) of its finite values, NaN where there are none;
    two reductions when every value is finite."""
    lo, hi = series.min(axis=1), series.max(axis=1)
    for j in np.flatnonzero(~(np.isfinite(lo) & np.isfinite(hi))):  # NaN (airborne) or inf
        lo[j], hi[j] = extent(series[j])
    return lo, hi


def kept(t: np.ndarray, points: int, dt: float) -> np.ndarray | slice:
    """Which of the samples at times ``t`` a plot keeps (``decimate``'s rule), as an index."""
    k = -(-len(t) // points)
    if k <= 1:
        return slice(None)
    keep = np.round(t / dt).astype(np.int64) % k == 0
    keep[-1] = True
    return keep


def decimate(t: np.ndarray, ys: tuple[np.ndarray, ...], points: int, dt: float) -> tuple[np.ndarray, ...]:
    """``(t, *ys)`` thinned to at most ~``points`` samples (a plot's width holds no more),
    keeping every k-th sample counted from t = 0 (samples ``dt`` apart), so the samples kept
    stay the same as the window scrolls (no shimmer), and the newest one always."""
    keep = kept(t, points, dt)
    return (t[keep], *(y[keep] for y in ys))
