"""What the lab says and draws, independent of viser: colours, the Tour's lessons, the gain
map and the design readout (Markdown/SVG strings the GUI shows).

Every number a lesson promises is computed from the biped's parameters and the designs
(never typed in), so the text stays true when the parameters change.
"""

from __future__ import annotations

import html
import math

from footlab.server.session import DesignView
from footlab.sim.biped import FEET, BipedParams
from footlab.sim.design import design

LEFT, RIGHT, JOINT = (31, 119, 180), (255, 127, 14), (40, 40, 40)  # also the plot colours
COLOURS = {"left": LEFT, "right": RIGHT}
HEX = {"left": "#1f77b4", "right": "#ff7f0e", "joint": "#282828"}
ROCKING, AIRBORNE = (240, 180, 0), (220, 30, 30)  # a foot at an edge (heel/toe), a foot in the air
ROCKING_HEX, AIRBORNE_HEX = "#f0b400", "#dc1e1e"
CASE_COLOURS = {"sum": "#d62728", "difference": "#9467bd", "independent": "#8c564b", "coupled": "#2ca02c"}
CASE_HEX_ROBOT = "#7f7f7f"

# Each lesson's experiment: the case, the offsets (N m), a support change under a foot, a
# push (delay s after the reset, force N) and the push size the sliders then offer. The
# miscalibration is -2 N m where the paper's -0.5 N m would move the CoPs by ~2 mm only.
LESSONS: tuple[dict, ...] = (
    {"title": "1. Sum of torques", "setup": {"case": "sum", "offsets": (0.0, -2.0)}},
    {"title": "2. Difference of torques", "setup": {"case": "difference", "offsets": (0.0, -2.0)}},
    {"title": "3. Independent ankles", "setup": {"case": "independent", "offsets": (0.0, -0.5)}},
    {"title": "4. Cross-coupled integrators", "setup": {"case": "coupled", "offsets": (0.0, -2.0)}},
    {
        "title": "5. A shortened foot",
        "setup": {
            "case": "sum",
            "offsets": (0.0, -2.0),
            "scenario": "short_foot",
            "foot": "left",
            "push": (3.0, -4.0),
            "push_size": 4.0,
        },
    },
    {
        "title": "6. Losing a foot",
        "setup": {"case": "coupled", "offsets": (0.0, -0.5), "scenario": "removed_support", "foot": "right"},
    },
)


def signed(v: float, decimals: int = 1) -> str:
    """``v`` with a sign and a true minus (U+2212), and no sign on a value that shows as 0."""
    if not math.isfinite(v):
        return "–"
    s = f"{v:+.{decimals}f}"
    if float(s) == 0.0:
        return f"{0.0:.{decimals}f}"
    return s.replace("-", "−")


def foot_load(params: BipedParams) -> float:
    """Vertical load on each foot in quiet stance, N (half the body plus the foot)."""
    return (params.body_mass / 2 + params.foot_mass) * params.balance.g


def lesson_text(i: int, params: BipedParams) -> str:
    """Lesson ``i``'s text (Markdown): what it sets up, where to look, what happens when."""
    les = LESSONS[i]["setup"]
    load = foot_load(params)
    dl, dr = les["offsets"]
    mm = lambda v: signed(v * 1e3).lstrip("+")  # noqa: E731
    look = (
        "Look at the **Force plate** (left panel: each sole from above, its CoP as a dot) and at "
        "the feet in 3D (markers on the soles; a yellow bar marks the edge a foot's CoP has reached). "
    )
    b = params.balance
    if i == 0:
        gap = (dl - dr) / load
        return (
            "One integrator of the **summed** ankle torque; the command is split equally between the "
            f"ankles. The right ankle is miscalibrated by {dr:g} N m (the paper: −0.5 N m; four times "
            "that here so the effect shows across a room).\n\n"
            f"{look}Within ~5 s the blue (left) dot settles **{mm(-gap / 2)} mm** and the orange (right) "
            f"**{mm(gap / 2)} mm** from their ankles, and the joint CoP (black) returns to the ankle line. "
            "The readout gives the same numbers.\n\n**Question:** why can a single integrator of the "
            "sum never see the difference between the feet?"
        )
    if i == 1:
        d = design("difference", b)
        mgl = b.ml * b.g
        theta = (dl + dr) / (2 * d.structure.P - mgl)
        joint = -(-mgl * theta) / (2 * load)
        return (
            "One integrator of the torque **difference**.\n\n"
            f"{look}Within ~3 s both dots move together (the two torques become equal) and settle "
            f"**{mm(joint)} mm** from their ankles, with the joint CoP: the summed torque keeps the "
            f"offset, so the body leans **{mm(theta)} mrad** (readout θ; Plots tab).\n\n"
            "**Question:** which steady-state error does this design leave, and why?"
        )
    if i == 2:
        d = design("independent", b)
        z = max(abs(p) for p in d.structure.poles)
        edge = 2 * load * params.foot_length / 2  # τ_L - τ_R that puts both CoPs at an edge
        t_edge = b.ts * math.log(edge / abs(dl - dr)) / math.log(z)
        return (
            "Two half-body controllers, one integrator each, **no cross terms**; the paper's −0.5 N m "
            "miscalibration.\n\n"
            f"{look}The dots run apart, blue back and orange forward, faster and faster (the torque "
            f"difference grows ×{z:.6f} per ms); at **~{t_edge:.1f} s** the left foot rocks onto its "
            "heel and the right onto its toe (yellow bars at those edges; events *toe lifts left*, *heel lifts right*). "
            "Soon after the biped falls, and the lab stops: this design cannot stand for long.\n\n"
            "**Question:** the body dynamics see only the sum of the torques; what drives the difference?"
        )
    if i == 3:
        return (
            "The full dual-integrator LQR of Eq. 5. Open **Gains**: |I2| ≫ |I1|, each ankle listens "
            f"mostly to the *other* ankle's integrator. Miscalibration {dr:g} N m, as in lesson 1.\n\n"
            f"{look}The dots start apart and come together **at the ankle** within ~5 s, and the joint "
            "CoP with them: despite the miscalibration both feet press alike.\n\n"
            "**Question:** change Q for the integrators; does the cross-coupling survive (the gain map in the Design tab)?"
        )
    if i == 4:
        heel = -params.foot_length / 2 + 0.03
        gap = (dl - dr) / load
        delay, force = les["push"]
        return (
            "The **left** sole is cut by 3 cm at the heel: its support now ends "
            f"{mm(heel)} mm behind the ankle (Force plate: the shaded region). Case 1 keeps the left CoP "
            f"{mm(gap / 2)} mm behind its ankle, {mm(-gap / 2 - heel)} mm from the cut edge.\n\n"
            f"{look}At {delay:g} s the lab pushes the body backward by {-force:g} N: the left dot hits its "
            "cut heel edge, a yellow bar marks it (event *left CoP at its heel edge*).\n\n"
            "Now choose case **4 coupled**, press **Reset** (the cut stays) and **Push backward** "
            f"({-force:g} N): both CoPs start centred and the cut heel keeps a few mm to spare.\n\n"
            "**Question:** why does keeping each CoP centred make the biped more robust to losing support?"
        )
    return (
        "The **right** foot's support disappears. The biped must stand on the left foot alone: "
        f"{params.foot_width * 100:.0f} cm wide, with the centre of mass {params.stance_width / 2 * 100:.0f} cm "
        "to its side. Nothing is actuated sideways, so it falls over within ~1.5 s whatever the "
        "controller does.\n\nThe lab stops at the fall (instead of resetting and falling again) and says "
        "why; **Reset** tries again, **Support change: none** gives the foot back.\n\n"
        "**Question:** the paper argues that, with the feet's CoPs centred, losing one foot's support "
        "costs the other ankle no counterbalancing torque. Which case would lose the least?"
    )


# -- the (I1, I2) gain map -------------------------------------------------------------------
MAP_C = 1e-3  # 1/s: the map is linear within ±MAP_C and logarithmic beyond
MAP_LIM = 2e3  # 1/s: every LQR design here has |I| < 1/t_s = 1000; a custom K beyond sits at the border


def _symlog(v: float) -> float:
    return math.copysign(math.log10(1.0 + abs(v) / MAP_C), v)


def _overlaps(a: tuple, b: tuple) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def gain_map_svg(points: dict[str, tuple[float, float] | None], size: int = 360, font: int = 12) -> str:
    """The (I1, I2) plane as an inline SVG on fixed symmetric-log axes (the range never moves):
    each case's point and label (placed so labels never overlap), the running gains as a ring."""
    pad = font * 3.0
    span = size - 2 * pad
    lim = _symlog(MAP_LIM)

    def xy(i1: float, i2: float) -> tuple[float, float]:
        c1 = max(min(i1, MAP_LIM), -MAP_LIM)
        c2 = max(min(i2, MAP_LIM), -MAP_LIM)
        return pad + (_symlog(c1) + lim) / (2 * lim) * span, pad + (lim - _symlog(c2)) / (2 * lim) * span

    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {size} {size}" width="100%" '
        f'style="font: {font}px sans-serif; min-width: 320px; max-width: {size * 1.6:.0f}px">',
        f'<rect x="{pad}" y="{pad}" width="{span}" height="{span}" fill="#fafafa" stroke="#bbb"/>',
        # I2 = I1: no cross-coupling beyond the own gain (case 1 sits on it)
        f'<line x1="{pad}" y1="{size - pad}" x2="{size - pad}" y2="{pad}" stroke="#ccc" stroke-dasharray="4 3"/>',
    ]
    for v in (-1e3, -1.0, 0.0, 1.0, 1e3):
        x, y = xy(v, v)
        name = "0" if v == 0 else ("−" if v < 0 else "") + {1e3: "10³", 1.0: "1"}[abs(v)]
        stroke = "#999" if v == 0 else "#e5e5e5"
        parts.append(f'<line x1="{x:.1f}" y1="{pad}" x2="{x:.1f}" y2="{size - pad}" stroke="{stroke}"/>')
        parts.append(f'<line x1="{pad}" y1="{y:.1f}" x2="{size - pad}" y2="{y:.1f}" stroke="{stroke}"/>')
        parts.append(f'<text x="{x:.1f}" y="{size - pad + font + 2:.1f}" text-anchor="middle">{name}</text>')
        parts.append(f'<text x="{pad - 4:.1f}" y="{y + font / 3:.1f}" text-anchor="end">{name}</text>')
    parts.append(
        f'<text x="{size - pad:.1f}" y="{size - 4:.1f}" text-anchor="end">I1, own integrator (1/s) →</text>'
    )
    parts.append(f'<text x="{pad:.1f}" y="{pad - 6:.1f}">↑ I2, other foot\'s integrator (1/s)</text>')
    boxes: list[tuple] = []
    marks = []
    for name, p in points.items():
        if not p or name == "current" or not all(math.isfinite(v) for v in p):
            continue
        x, y = xy(*p)
        marks.append((name, x, y))
        boxes.append((x - 5, y - 5, x + 5, y + 5))
    for name, x, y in marks:
        col = CASE_COLOURS.get(name, CASE_HEX_ROBOT)
        parts.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="5" fill="{col}"/>')
        w = len(name) * 0.6 * font
        for dx, dy, anchor in (
            (8, 4, "start"),
            (-8, 4, "end"),
            (8, -8, "start"),
            (8, 16, "start"),
            (-8, -8, "end"),
            (-8, 16, "end"),
            (0, -10, "middle"),
            (0, 20, "middle"),
        ):
            x0 = x + dx - (w if anchor == "end" else w / 2 if anchor == "middle" else 0)
            box = (x0, y + dy - font, x0 + w, y + dy + 2)
            if (
                box[0] >= 0
                and box[2] <= size
                and box[1] >= 0
                and box[3] <= size
                and not any(_overlaps(box, b) for b in boxes)
            ):
                break
        boxes.append(box)
        parts.append(
            f'<text x="{x + dx:.1f}" y="{y + dy:.1f}" text-anchor="{anchor}" fill="{col}">{html.escape(name)}</text>'
        )
    cur = points.get("current")
    if cur and all(math.isfinite(v) for v in cur):
        x, y = xy(*cur)
        parts.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="9" fill="none" stroke="#000" stroke-width="2"/>')
    parts.append("</svg>")
    return "".join(parts)


def design_markdown(d: DesignView) -> str:
    """K with its structure, stability and any warning, as Markdown."""
    rows = "\n".join(
        f"| {side} | " + " | ".join(f"{v:.4g}" for v in d.K[i]) + " |" for i, side in enumerate(FEET)
    )
    ratio = "–" if d.cross_coupling is None else f"{d.cross_coupling:.3g}"
    state = "**stable**" if d.stable else "**UNSTABLE**"
    warn = f"\n\n> ⚠️ {d.warning}" if d.warning else ""
    return (
        f"**K** ({d.case}), u = −K x\n\n| ankle | θ | θ̇ | a_left | a_right |\n|---|---|---|---|---|\n{rows}\n\n"
        f"P = {d.P:.4g}, D = {d.D:.4g}, **I1 = {d.I1:.4g}**, **I2 = {d.I2:.4g}**, |I2|/|I1| = {ratio}\n\n"
        f"closed loop {state}: max |z| = {d.stability_margin:.6f} over the visible modes{warn}"
    )
