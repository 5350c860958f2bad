"""The Force plate: both soles from above, true to scale, with each foot's centre of pressure.

What a biomechanics lab's force plate shows, drawn as an SVG string: each sole's outline
and its current support region (a cut sole is shaded where it no longer touches), the
ankle, each foot's CoP as a dot in its colour with a fading trail of the last seconds, the
joint CoP, and large readouts in mm. Forward is up, the person's left is on the left. Both
axes of a sole have one scale (``PX_PER_MM`` user units per mm, times ``zoom`` around the
ankles); only the gap between the feet is drawn narrower than it is.

``PlateTrail`` keeps the trail: a fixed number of samples taken at the plot rate, so a
drawing costs the same however long the session has run.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from functools import lru_cache

from footlab.server.content import HEX, ROCKING_HEX, signed
from footlab.server.plots import EDGE_COLOUR

WIDTH = 400  # user units of the drawing (it scales to the panel's width)
PX_PER_MM = 1.7  # at zoom 1, both 10 cm soles fit the width with their readouts
TRAIL_SAMPLES = 30  # the trail's length: 3 s at the plot rate of 10 Hz
CENTRES = {"left": WIDTH * 0.25, "right": WIDTH * 0.75}  # each sole's centre (the gap is narrower)
TINT = {"left": "#dde9f5", "right": "#ffe8d2"}  # the feet's colours on white: the support region
STATE_TEXT = {"flat": "flat", "heel": "at its heel edge", "toe": "at its toe edge", "air": "in the air"}


class PlateTrail:
    """The last ``TRAIL_SAMPLES`` CoP positions of each foot (forward, lateral; m), and each
    point's coordinates in the drawing, formatted once (``drawn``), not at every drawing."""

    def __init__(self, feet: tuple[str, ...] = ("left", "right")) -> None:
        self.points = {f: deque(maxlen=TRAIL_SAMPLES) for f in feet}
        self._drawn: dict[str, tuple[tuple, deque[str]]] = {
            f: ((), deque(maxlen=TRAIL_SAMPLES)) for f in feet
        }
        self._new = dict.fromkeys(feet, 0)  # points added since they were last formatted
        # Bumped by each clear, which may come from another thread (Reset) in the middle of
        # a drawing: what that drawing formatted is then stale, whatever it counted.
        self._cleared = dict.fromkeys(feet, 0)

    def add(self, cop: dict[str, tuple[float, float]]) -> None:
        for f, p in cop.items():
            if math.isfinite(p[0]) and math.isfinite(p[1]):
                self.points[f].append(p)
                self._new[f] += 1
            else:  # airborne: the trail restarts when the foot lands
                self.points[f].clear()
                self._cleared[f] += 1

    def clear(self) -> None:
        for f, d in self.points.items():
            d.clear()
            self._cleared[f] += 1

    def drawn(self, foot: str, cx: float, cy: float, s: float) -> list[str]:
        """Foot ``foot``'s points as "x,y" in a drawing centred on (``cx``, ``cy``), ``s``
        units per m (forward is up, the foot's left is to the left)."""
        layout = (cx, cy, s, self._cleared[foot])
        key, xy = self._drawn[foot]
        pts, new = self.points[foot], self._new[foot]
        if key != layout or new > TRAIL_SAMPLES:
            xy = deque(
                (f"{cx - lat * s:.1f},{cy - fwd * s:.1f}" for fwd, lat in list(pts)), maxlen=TRAIL_SAMPLES
            )
            self._drawn[foot] = (layout, xy)
        elif new:
            xy.extend(f"{cx - lat * s:.1f},{cy - fwd * s:.1f}" for fwd, lat in list(pts)[-new:])
        self._new[foot] = 0
        return list(xy)


def _mm(v: float) -> str:
    return signed(v * 1e3, 1)


@dataclass(frozen=True)
class _Layout:
    """Where things are in the drawing, for one sole geometry, zoom and font size."""

    s: float  # user units per m
    big: int  # font size of the readouts
    cy: float  # the ankle axis
    clip_h: float  # the forward span shown
    y_joint: float
    H: float


def _layout(foot_length: float, zoom: float, font: int) -> _Layout:
    s = PX_PER_MM * 1e3 * zoom
    big = round(font * 1.7)
    top = big + font + 14  # readouts above the soles
    view_half = foot_length / 2 / zoom  # the forward span shown either side of the ankle
    cy = top + font + 6 + view_half * s
    y_joint = cy + view_half * s + 2 * font + 12  # the joint CoP's readout, below the heels
    return _Layout(s, big, cy, 2 * view_half * s, y_joint, y_joint + font + 12)


@lru_cache(maxsize=64)
def _background(foot_length: float, foot_width: float, support: tuple, zoom: float, font: int) -> str:
    """Everything that does not move: soles, support regions, ticks, ankles, labels. Built
    once per geometry (a support change, a zoom, Large text), not per frame."""
    L = _layout(foot_length, zoom, font)
    s, cy, clip_h = L.s, L.cy, L.clip_h
    half_len = foot_length / 2
    sw = foot_width * 1e3 * PX_PER_MM  # a sole's width at zoom 1 (a zoom is clipped to its half)

    def Y(fwd: float) -> float:
        return cy - fwd * s

    p = [
        f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {WIDTH} {L.H:.0f}" width="100%" '
        f'style="font: {font}px sans-serif">',
        "<defs>"
        + "".join(
            f'<clipPath id="fp-clip-{f}"><rect x="{cx - WIDTH / 4 + 2:.1f}" y="{cy - clip_h / 2:.1f}" '
            f'width="{WIDTH / 2 - 4:.1f}" height="{clip_h:.1f}"/></clipPath>'
            for f, cx in CENTRES.items()
        )
        + '<pattern id="fp-cut" width="6" height="6" patternUnits="userSpaceOnUse" patternTransform="rotate(45)">'
        '<line x1="0" y1="0" x2="0" y2="6" stroke="#bbb" stroke-width="2"/></pattern></defs>',
        f'<line x1="4" y1="{cy:.1f}" x2="{WIDTH - 4}" y2="{cy:.1f}" stroke="#999" stroke-dasharray="5 4"/>',
        f'<text x="{WIDTH / 2:.0f}" y="{cy + font + 12:.1f}" text-anchor="middle" fill="#777">ankles</text>',
    ]
    for (f, cx), sup in zip(CENTRES.items(), support):
        p.append(f'<g clip-path="url(#fp-clip-{f})">')
        w = sw * zoom
        x0 = cx - w / 2
        y_toe, y_heel = Y(half_len), Y(-half_len)
        p.append(
            f'<rect x="{x0:.1f}" y="{y_toe:.1f}" width="{w:.1f}" height="{y_heel - y_toe:.1f}" '
            f'fill="url(#fp-cut)" stroke="#666" stroke-width="1.5"/>'
        )
        if sup is not None:
            heel, toe = sup
            p.append(
                f'<rect x="{x0:.1f}" y="{Y(toe):.1f}" width="{w:.1f}" height="{Y(heel) - Y(toe):.1f}" '
                f'fill="{TINT[f]}" stroke="{EDGE_COLOUR}" stroke-width="2"/>'
            )
        edge = max(x0, cx - WIDTH / 4 + 2) if f == "left" else min(x0 + w, cx + WIDTH / 4 - 2)
        for k in range(-5, 6):  # 10 mm ticks along the outer side
            y = Y(k * 0.01)
            xs = (edge, edge + 6) if f == "left" else (edge - 6, edge)
            p.append(f'<line x1="{xs[0]:.1f}" y1="{y:.1f}" x2="{xs[1]:.1f}" y2="{y:.1f}" stroke="#666"/>')
        p.append(
            f'<line x1="{cx - 8:.1f}" y1="{cy:.1f}" x2="{cx + 8:.1f}" y2="{cy:.1f}" stroke="#333" stroke-width="1.5"/>'
            f'<line x1="{cx:.1f}" y1="{cy - 8:.1f}" x2="{cx:.1f}" y2="{cy + 8:.1f}" stroke="#333" stroke-width="1.5"/>'
            "</g>"
        )
        ends = (
            ("toe", "heel")
            if zoom == 1
            else (f"+{half_len / zoom * 1e3:g} mm", f"−{half_len / zoom * 1e3:g} mm")
        )
        p.append(
            f'<text x="{cx:.0f}" y="{cy - clip_h / 2 - 4:.1f}" text-anchor="middle" fill="#777">{ends[0]}</text>'
        )
        p.append(
            f'<text x="{cx:.0f}" y="{cy + clip_h / 2 + font + 2:.1f}" text-anchor="middle" fill="#777">{ends[1]}</text>'
        )
    scale = "soles true to scale" if zoom == 1 else f"soles ×{zoom:g} around the ankles"
    caption = f"{scale}; ticks every 10 mm; forward is up"
    # In large type the caption is wider than the drawing: squeezed to fit, not cut at both ends
    # (an average glyph is ~0.56 of the font size wide).
    fit = (
        f' textLength="{WIDTH - 8}" lengthAdjust="spacingAndGlyphs"'
        if len(caption) * 0.56 * font > WIDTH - 8
        else ""
    )
    p.append(
        f'<text x="{WIDTH / 2:.0f}" y="{L.H - 6:.0f}" text-anchor="middle" fill="#777"{fit}>{caption}</text>'
    )
    return "".join(p)


def forceplate_svg(
    foot_length: float,
    foot_width: float,
    support: dict[str, tuple[float, float] | None],
    cop: dict[str, tuple[float, float]],
    joint: float,
    contact: dict[str, str],
    trail: PlateTrail,
    zoom: float = 1.0,
    font: int = 13,
) -> str:
    """The drawing for one instant. ``cop``: per foot (forward, lateral) of its CoP from its
    ankle, m (NaN when airborne); ``support``: per foot the (heel, toe) edges of the region
    that touches, m from the ankle, or None when its support is gone; ``joint``: the joint
    CoP forward of the ankle axis, m."""
    sup = tuple(support.get(f) for f in CENTRES)
    p = [_background(foot_length, foot_width, sup, zoom, font)]
    L = _layout(foot_length, zoom, font)
    s, cy, clip_h, big = L.s, L.cy, L.clip_h, L.big
    lo, hi = cy - clip_h / 2, cy + clip_h / 2
    for (f, cx), sp in zip(CENTRES.items(), sup):
        col = HEX[f]
        p.append(f'<g clip-path="url(#fp-clip-{f})">')
        pts = trail.points[f]
        n = len(pts)
        if n > 1:
            xy = trail.drawn(f, cx, cy, s)
            for a, b, op in ((0, n // 3, 0.15), (n // 3, 2 * n // 3, 0.35), (2 * n // 3, n, 0.7)):
                if b - max(0, a - 1) > 1:
                    p.append(
                        f'<polyline points="{" ".join(xy[max(0, a - 1) : b])}" fill="none" stroke="{col}" '
                        f'stroke-opacity="{op}" stroke-width="2.5"/>'
                    )
        fwd, lat = cop[f]
        state = contact.get(f, "flat")
        if math.isfinite(fwd):
            x, y = cx - lat * s, min(max(cy - fwd * s, lo + 2), hi - 2)
            if state in ("heel", "toe"):
                p.append(
                    f'<circle cx="{x:.1f}" cy="{y:.1f}" r="12" fill="none" stroke="{ROCKING_HEX}" stroke-width="4"/>'
                )
            p.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="7" fill="{col}" stroke="#fff" stroke-width="2"/>')
        p.append("</g>")
        name = "L" if f == "left" else "R"
        p.append(
            f'<text x="{cx:.0f}" y="{big + 2}" text-anchor="middle" font-size="{big}" font-weight="bold" '
            f'fill="{col}">{name} {_mm(fwd)} mm</text>'
        )
        sc = ROCKING_HEX if state in ("heel", "toe") else "#c0392b" if state == "air" else "#555"
        label = "no support" if sp is None and state == "air" else STATE_TEXT.get(state, state)
        p.append(
            f'<text x="{cx:.0f}" y="{big + font + 8}" text-anchor="middle" fill="{sc}" font-weight="bold">{label}</text>'
        )
    if math.isfinite(joint):
        y, x = min(max(cy - joint * s, lo), hi), WIDTH / 2
        p.append(
            f'<path d="M {x - 8:.1f} {y:.1f} L {x:.1f} {y - 8:.1f} L {x + 8:.1f} {y:.1f} L {x:.1f} {y + 8:.1f} Z" '
            f'fill="{HEX["joint"]}"/>'
        )
    p.append(
        f'<text x="{WIDTH / 2:.0f}" y="{L.y_joint:.0f}" text-anchor="middle" font-weight="bold" '
        f'font-size="{round(font * 1.3)}">joint CoP {_mm(joint)} mm</text></svg>'
    )
    return "".join(p)
