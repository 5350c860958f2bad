"""What the Gains tab says about a design: its modes in continuous time, the warnings a
student should read, how far each ankle's gain may be off, and the pole plot.

The closed loop of Eq. 2 is discrete (z-plane, one step of t_s). People think in time
constants, so each pole z is shown as its continuous-time equivalent s = ln z / t_s (rad/s;
the principal logarithm, exact for the sampled system) with the time constant
τ = -1 / Re s. A mode is hidden when no torque and neither θ nor θ̇ sees it (the PBH test
of ``sim.structure``): case 1's a_left - a_right and case 2's a_left + a_right sit at z = 1
and drift with the offsets without ever reaching the body.

The gain range of an ankle is the interval of factors k by which its row of K (its
actuator's gain) can be multiplied, the other ankle unchanged, with the loop staying
stable: a log-spaced scan, refined at its ends by bisection, each point one eigenvalue
check with the same hidden-mode rule. (python-control's ``stability_margins`` on the loop
broken at one ankle reports a single crossing, and needs slycot's ``minreal`` to drop the
hidden modes of cases 1 and 2; see the README.)
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass

import numpy as np

from footlab.server.session import STATE_NAMES, DesignView
from footlab.sim.biped import FEET
from footlab.sim.structure import analyse, analyse_batch

SLOW_TAU = 30.0  # s: a visible mode slower than this is worth a warning
GAIN_SCAN = (1e-4, 1e4)  # factors scanned for an ankle's gain range
STATE_LABELS = {"theta": "θ", "theta_dot": "θ̇", "a_left": "a_left", "a_right": "a_right"}


@dataclass(frozen=True)
class Mode:
    """One closed-loop pole, discrete and continuous."""

    z: complex
    s: complex  # rad/s, ln z / t_s
    tau: float  # s, -1 / Re s: > 0 decays, < 0 grows, inf for s = 0
    hidden: bool
    state: str  # the common state the mode lives in most (largest eigenvector entry)


def _eig(d: DesignView, A: np.ndarray, B: np.ndarray) -> list[tuple[complex, np.ndarray, bool]]:
    """(z, eigenvector, hidden) per closed-loop pole; hidden by ``sim.structure``'s PBH test
    (its poles matched to these by value: two eig calls may order them differently)."""
    st = analyse(d.K, A, B)
    z, vecs = np.linalg.eig(A - B @ d.K)
    free = list(range(len(z)))
    out = []
    for p, hid in zip(st.poles, st.hidden):
        j = min(free, key=lambda k: abs(z[k] - p))
        free.remove(j)
        out.append((complex(z[j]), vecs[:, j], bool(hid)))
    return out


def modes(d: DesignView, A: np.ndarray, B: np.ndarray, ts: float) -> tuple[Mode, ...]:
    """The design's modes, fastest decaying first, hidden ones last."""
    out = []
    for z, v, hidden in _eig(d, A, B):
        with np.errstate(divide="ignore"):
            s = complex(np.log(z)) / ts
        tau = math.inf if s.real == 0 else -1.0 / s.real
        out.append(Mode(z, s, tau, hidden, STATE_NAMES[int(np.argmax(np.abs(v)))]))
    return tuple(sorted(out, key=lambda m: (m.hidden, m.s.real)))


def combination(v: np.ndarray) -> str:
    """A mode's eigenvector as the combination of states it moves, e.g. 'a_left − a_right'."""
    v = v / v[np.argmax(np.abs(v))]
    v = v * np.sign(np.real(v[np.flatnonzero(np.abs(v) > 1e-6)[0]]))  # the first term positive
    terms = []
    for c, name in zip(np.real(v), STATE_NAMES):
        if abs(c) < 1e-6:
            continue
        mag = "" if abs(abs(c) - 1) < 1e-6 else f"{abs(c):.3g} "
        sign = "−" if c < 0 else "+"
        terms.append((sign, f"{mag}{STATE_LABELS[name]}"))
    if not terms:
        return "–"
    first = ("−" if terms[0][0] == "−" else "") + terms[0][1]
    return " ".join([first, *(f"{s} {t}" for s, t in terms[1:])])


def hidden_sentence(d: DesignView, A: np.ndarray, B: np.ndarray) -> str | None:
    """One sentence on the hidden modes, or None if there are none."""
    parts = [f"{combination(v)} at z = {z.real:.6f}" for z, v, hidden in _eig(d, A, B) if hidden]
    if not parts:
        return None
    return (
        f"Hidden (hollow ring): {', '.join(parts)}. No torque and neither θ nor θ̇ ever sees this "
        "mode, so it drifts with the offsets but never reaches the body; max |z| leaves it out."
    )


def gain_range(d: DesignView, A: np.ndarray, B: np.ndarray) -> list[tuple[float, float] | None]:
    """Per ankle, the (lowest, highest) factor on its row of K that keeps the loop stable
    (0 or inf when still stable at the end of ``GAIN_SCAN``); None if the loop is unstable as it is.
    A symmetric K (Eq. 5) gives both ankles the same range: it is computed once."""
    K = np.asarray(d.K, float)
    lo, hi = GAIN_SCAN
    ks = np.unique(np.r_[np.logspace(math.log10(lo), math.log10(hi), 33), 1.0])
    one = int(np.searchsorted(ks, 1.0))

    def stable(rows: np.ndarray) -> np.ndarray:
        n = len(rows)
        return np.array(
            [
                s.stable
                for s in analyse_batch(
                    rows, np.broadcast_to(A, (n, *A.shape)), np.broadcast_to(B, (n, *B.shape))
                )
            ]
        )

    def scaled(i: int, k) -> np.ndarray:
        rows = np.repeat(K[None], np.size(k), axis=0)
        rows[:, i, :] *= np.reshape(k, (-1, 1))
        return rows

    out: list[tuple[float, float] | None] = []
    for i in range(K.shape[0]):
        if i > 0 and d.symmetric:
            out.append(out[0])
            continue
        ok = stable(scaled(i, ks))
        if not ok[one]:
            out.append(None)
            continue
        a = one
        while a > 0 and ok[a - 1]:
            a -= 1
        b = one
        while b < len(ks) - 1 and ok[b + 1]:
            b += 1

        def edge(inside: float, outside: float, i: int = i) -> float:
            for _ in range(12):  # bisection in log k: the grid's factor 1.8 down to 1.0002
                mid = math.sqrt(inside * outside)
                if stable(scaled(i, mid))[0]:
                    inside = mid
                else:
                    outside = mid
            return inside

        low = 0.0 if a == 0 else edge(ks[a], ks[a - 1])
        high = math.inf if b == len(ks) - 1 else edge(ks[b], ks[b + 1])
        out.append((low, high))
    return out


def gain_range_markdown(ranges: list[tuple[float, float] | None]) -> str:
    """One line per ankle: the factor range its gain may take."""

    def f(v: float) -> str:
        return f"<{GAIN_SCAN[0]:g}" if v == 0 else f">{GAIN_SCAN[1]:g}" if math.isinf(v) else f"{v:.3g}"

    parts = [
        f"{foot}: ×{f(r[0])} to ×{f(r[1])}" if r is not None else f"{foot}: – (unstable as it is)"
        for foot, r in zip(FEET, ranges)
    ]
    return (
        "**Gain range** (each ankle's row of K scaled, the other kept, loop still stable): "
        + "; ".join(parts)
        + "."
    )


def warnings(d: DesignView, A: np.ndarray, B: np.ndarray, ts: float) -> list[str]:
    """What a student should question about this design (Markdown, one item each)."""
    out = []
    slow = [m for m in modes(d, A, B, ts) if not m.hidden and SLOW_TAU < m.tau < math.inf]
    for m in slow:
        out.append(
            f"**Slow mode**: time constant {m.tau:.3g} s (z = {abs(m.z):.6f}), mostly in "
            f"{STATE_LABELS[m.state]}: it takes ~{4 * m.tau:.3g} s to settle. A weight near the "
            "slider's end makes a state nearly free; is that what you meant?"
        )
    if not d.symmetric:
        out.append(
            "**K is not symmetric** (Eq. 5 has equal P, D, own and cross gains in both rows): the "
            "ankles are controlled differently, one row each below."
        )
    return out


def rows_markdown(d: DesignView) -> str:
    """Each ankle's P, D, own-integrator gain (I1) and other-integrator gain (I2)."""
    K = d.K
    lines = ["| ankle | P | D | I1 (own) | I2 (other) |", "|---|---|---|---|---|"]
    for i, foot in enumerate(FEET):
        own, other = K[i, 2 + i], K[i, 3 - i]
        lines.append(f"| {foot} | {K[i, 0]:.4g} | {K[i, 1]:.4g} | {own:.4g} | {other:.4g} |")
    return "\n".join(lines)


def _symlog(v: float, c: float) -> float:
    return math.copysign(math.log10(1.0 + abs(v) / c), v)


def pole_plot_svg(ms: tuple[Mode, ...], size: int = 340, font: int = 12) -> str:
    """The modes in the s-plane (rad/s) on symmetric-log axes: filled dots for visible modes
    (red when growing), hollow grey rings for hidden ones; the slow-mode band shaded."""
    c = 1e-2  # rad/s: the axes are linear within ±c, logarithmic beyond
    xmin, xmax, ymax = -300.0, 10.0, 30.0
    pad_l, pad_b, pad_t, pad_r = font * 3.2, font * 2.6, font * 1.6, font
    w, h = size - pad_l - pad_r, size * 0.62 - pad_b - pad_t
    X0, X1, Y1 = _symlog(xmin, c), _symlog(xmax, c), _symlog(ymax, c)

    def px(x: float) -> float:
        return pad_l + (_symlog(max(min(x, xmax), xmin), c) - X0) / (X1 - X0) * w

    def py(y: float) -> float:
        return pad_t + (Y1 - _symlog(max(min(y, ymax), -ymax), c)) / (2 * Y1) * h

    H = size * 0.62
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {size} {H:.0f}" width="100%" '
        f'style="font: {font}px sans-serif; max-width: {size * 1.6:.0f}px">',
        f'<rect x="{pad_l:.1f}" y="{pad_t:.1f}" width="{w:.1f}" height="{h:.1f}" fill="#fafafa" stroke="#bbb"/>',
        # slow modes: -1/SLOW_TAU < Re s < 0
        f'<rect x="{px(-1 / SLOW_TAU):.1f}" y="{pad_t:.1f}" width="{px(0) - px(-1 / SLOW_TAU):.1f}" '
        f'height="{h:.1f}" fill="#fdebd0"/>',
        f'<rect x="{px(0):.1f}" y="{pad_t:.1f}" width="{pad_l + w - px(0):.1f}" height="{h:.1f}" fill="#fadbd8"/>',
        f'<line x1="{px(0):.1f}" y1="{pad_t:.1f}" x2="{px(0):.1f}" y2="{pad_t + h:.1f}" stroke="#888"/>',
        f'<line x1="{pad_l:.1f}" y1="{py(0):.1f}" x2="{pad_l + w:.1f}" y2="{py(0):.1f}" stroke="#888"/>',
    ]
    for v, name in ((-100, "−100"), (-10, "−10"), (-1, "−1"), (-0.1, "−0.1"), (0, "0"), (1, "1"), (10, "10")):
        x = px(v)
        parts.append(
            f'<line x1="{x:.1f}" y1="{pad_t + h:.1f}" x2="{x:.1f}" y2="{pad_t + h + 4:.1f}" stroke="#555"/>'
        )
        parts.append(f'<text x="{x:.1f}" y="{pad_t + h + font + 3:.1f}" text-anchor="middle">{name}</text>')
    parts.append(
        f'<text x="{pad_l + w:.1f}" y="{H - 3:.1f}" text-anchor="end">Re s (rad/s), log beyond ±0.01</text>'
    )
    for v, name in ((10, "10i"), (1, "1i"), (0, "0"), (-1, "−1i"), (-10, "−10i")):
        y = py(v)
        parts.append(f'<text x="{pad_l - 4:.1f}" y="{y + font / 3:.1f}" text-anchor="end">{name}</text>')
    parts.append(
        f'<text x="{px(-1 / SLOW_TAU) - 3:.1f}" y="{pad_t + font:.1f}" text-anchor="end" fill="#b9770e">τ &gt; {SLOW_TAU:g} s →</text>'
    )
    parts.append(f'<text x="{px(0) + 3:.1f}" y="{pad_t + font:.1f}" fill="#c0392b">grows</text>')
    for m in ms:
        x, y = px(m.s.real), py(m.s.imag)
        tip = html.escape(f"s = {m.s.real:.4g}{m.s.imag:+.4g}i rad/s, τ = {m.tau:.3g} s, z = {m.z.real:.6f}")
        if m.hidden:
            parts.append(
                f'<circle cx="{x:.1f}" cy="{y:.1f}" r="{font * 0.6:.1f}" fill="none" stroke="#777" '
                f'stroke-width="2" stroke-dasharray="3 2"><title>hidden: {tip}</title></circle>'
            )
        else:
            col = "#c0392b" if m.s.real > 0 else "#1a5276"
            parts.append(
                f'<circle cx="{x:.1f}" cy="{y:.1f}" r="{font * 0.45:.1f}" fill="{col}"><title>{tip}</title></circle>'
            )
    parts.append("</svg>")
    return "".join(parts)


def modes_markdown(ms: tuple[Mode, ...]) -> str:
    """A table of the modes: s, time constant, oscillation period, visibility."""
    lines = ["| s (rad/s) | τ (s) | period (s) | |", "|---|---|---|---|"]
    for m in ms:
        if m.s.imag < -1e-9:  # its conjugate has the row
            continue
        tau = "∞" if math.isinf(m.tau) else f"{m.tau:.3g}" if m.tau > 0 else f"grows ×e every {-m.tau:.3g}"
        period = f"{2 * math.pi / abs(m.s.imag):.3g}" if abs(m.s.imag) > 1e-9 else "–"
        s = f"{m.s.real:.4g}" + (f" ± {abs(m.s.imag):.4g}i" if abs(m.s.imag) > 1e-9 else "")
        lines.append(f"| {s} | {tau} | {period} | {'hidden' if m.hidden else STATE_LABELS[m.state]} |")
    return "\n".join(lines)
