"""What the lab says and draws, independent of viser: colours, the Tour's lessons, the gain
map and the design readout (Markdown/SVG strings the GUI shows)."""

from __future__ import annotations

import html
import math

from footlab.server.session import DesignView
from footlab.sim.biped import FEET

LEFT, RIGHT, JOINT = (31, 119, 180), (255, 127, 14), (40, 40, 40)  # also the plot colours
COLOURS = {"left": LEFT, "right": RIGHT}
HEX = {"left": "#1f77b4", "right": "#ff7f0e", "joint": "#282828"}
ROCKING, AIRBORNE = (230, 180, 0), (220, 30, 30)  # a foot on heel/toe, a foot in the air
CASE_COLOURS = {"sum": "#d62728", "difference": "#9467bd", "independent": "#8c564b", "coupled": "#2ca02c"}
CASE_HEX_ROBOT = "#7f7f7f"

LESSONS: tuple[dict, ...] = (
    {
        "title": "1. Sum of torques",
        "setup": {"case": "sum", "offsets": (0.0, -0.5), "scenario": "none"},
        "text": "One integrator of the **summed** ankle torque; the command is split equally between "
        "the ankles. The right ankle is miscalibrated by −0.5 N m.\n\n"
        "**Watch** the joint CoP (dark) return to the ankle line while the blue and orange markers "
        "stay apart.\n\n**Question:** why can a single integrator of the sum never see the "
        "difference between the feet?",
    },
    {
        "title": "2. Difference of torques",
        "setup": {"case": "difference", "offsets": (0.0, -0.5), "scenario": "none"},
        "text": "One integrator of the torque **difference**.\n\n**Watch** the two feet end up pressing "
        "alike, while the body keeps a small lean and the joint CoP stays off the ankle (see the "
        "body angle plot).\n\n**Question:** which steady-state error does this design leave, and why?",
    },
    {
        "title": "3. Independent ankles",
        "setup": {"case": "independent", "offsets": (0.0, -0.5), "scenario": "none"},
        "text": "Two half-body controllers, one integrator each, **no cross terms**.\n\n"
        "**Watch** the body stay upright while the two CoPs run apart in opposite directions until "
        "one foot rocks onto its heel and the other onto its toe (the foot turns yellow).\n\n"
        "**Question:** the body dynamics see only the sum of the torques; what drives the difference?",
    },
    {
        "title": "4. Cross-coupled integrators",
        "setup": {"case": "coupled", "offsets": (0.0, -0.5), "scenario": "none"},
        "text": "The full dual-integrator LQR of Eq. 5. Open **Gains**: |I2| ≫ |I1| — each ankle "
        "listens mostly to the *other* ankle's integrator.\n\n**Watch** both CoPs and the joint CoP "
        "settle at the ankle despite the miscalibration.\n\n**Question:** change Q for the "
        "integrators; does the cross-coupling survive (see the gain map)?",
    },
    {
        "title": "5. Support changes",
        "setup": {"case": "coupled", "offsets": (0.0, -0.5), "scenario": "short_foot"},
        "text": "The right sole is cut by 3 cm at the heel: its contact region shrinks.\n\n"
        "**Watch** with case 4 the CoPs stay mid-foot; then choose case 1 (sum) and push backward: "
        "the right foot's CoP, already off-centre, reaches its shortened heel first.\n\n"
        "**Question:** why does keeping each CoP centred make the biped more robust to losing "
        "support? Try *removed_support* too.",
    },
)


def gain_map_svg(points: dict[str, tuple[float, float] | None], size: int = 300) -> str:
    """The (I1, I2) plane as an inline SVG: each case's point, and the running gains as a ring."""
    vals = [abs(v) for p in points.values() if p for v in p if math.isfinite(v)]
    lim = max([0.5, *vals]) * 1.2
    pad = 30
    span = size - 2 * pad

    def xy(i1: float, i2: float) -> tuple[float, float]:
        return pad + (i1 + lim) / (2 * lim) * span, pad + (lim - i2) / (2 * lim) * span

    c = size / 2
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{size}" height="{size}" '
        f'viewBox="0 0 {size} {size}" style="font: 11px sans-serif">',
        f'<rect x="{pad}" y="{pad}" width="{span}" height="{span}" fill="#fafafa" stroke="#ccc"/>',
        f'<line x1="{pad}" y1="{c}" x2="{size - pad}" y2="{c}" stroke="#bbb"/>',
        f'<line x1="{c}" y1="{pad}" x2="{c}" y2="{size - pad}" stroke="#bbb"/>',
        # I2 = I1: no cross-coupling beyond the own gain (case 1 sits on it)
        f'<line x1="{pad}" y1="{size - pad}" x2="{size - pad}" y2="{pad}" stroke="#ddd" stroke-dasharray="4 3"/>',
        f'<text x="{size - pad}" y="{c - 4}" text-anchor="end">I1 (own) →</text>',
        f'<text x="{c + 4}" y="{pad + 11}">↑ I2 (other foot)</text>',
        f'<text x="{pad}" y="{size - 8}">±{lim:.3g} 1/s</text>',
    ]
    for name, p in points.items():
        if not p or name == "current" or not all(math.isfinite(v) for v in p):
            continue
        x, y = xy(*p)
        col = CASE_COLOURS.get(name, CASE_HEX_ROBOT)
        parts.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="5" fill="{col}"/>')
        parts.append(f'<text x="{x + 7:.1f}" y="{y + 4:.1f}" fill="{col}">{html.escape(name)}</text>')
    cur = points.get("current")
    if cur and all(math.isfinite(v) for v in cur):
        x, y = xy(*cur)
        x, y = min(max(x, pad), size - pad), min(max(y, pad), size - pad)
        parts.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="9" fill="none" stroke="#000" stroke-width="2"/>')
    parts.append("</svg>")
    return "".join(parts)


def design_markdown(d: DesignView) -> str:
    """K with its structure, poles and any warning, as Markdown."""
    rows = "\n".join(
        f"| {side} | " + " | ".join(f"{v:.4g}" for v in d.K[i]) + " |" for i, side in enumerate(FEET)
    )
    ratio = "–" if d.cross_coupling is None else f"{d.cross_coupling:.3g}"
    poles = ", ".join(f"{abs(p):.6f}" for p in sorted(d.poles, key=abs, reverse=True))
    state = "**stable**" if d.stable else "**UNSTABLE**"
    warn = f"\n\n> ⚠️ {d.warning}" if d.warning else ""
    return (
        f"**K** ({d.case}), u = −K x\n\n| ankle | θ | θ̇ | a_left | a_right |\n|---|---|---|---|---|\n{rows}\n\n"
        f"P = {d.P:.4g}, D = {d.D:.4g}, **I1 = {d.I1:.4g}**, **I2 = {d.I2:.4g}**, |I2|/|I1| = {ratio}\n\n"
        f"closed loop {state}: max |z| = {d.stability_margin:.6f}; |poles| {poles}{warn}"
    )
