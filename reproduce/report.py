"""The report files: report.md, a self-contained report.html and results.json, beside the figures.

``reproduce(out)`` is ``footlab reproduce --out DIR``: it computes everything
(``reproduce.compute``), draws the figures (``reproduce.figures``) and writes the files.
Every file is written to a temporary name and renamed into place, and results.json last,
so a reader (the web server) never sees a half-written file and knows the report is
complete once results.json is there. While it runs, ``STATUS`` in ``out`` says which stage
it is at.
"""

from __future__ import annotations

import base64
import json
import math
import os
import re
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from markdown_it import MarkdownIt

from footlab.reproduce import DEFAULT_OUT, FIGURES, RESULTS, STATUS
from footlab.reproduce.claim import CASE_NAMES
from footlab.reproduce.compute import STAGES, Reproduction, compute
from footlab.reproduce.figures import cases_figure, robustness_figure, sweep_figure
from footlab.sim.params import BalanceParams

# Which of a claim's numbers the summary table shows (indices into Claim.numbers); default 0-2.
KEY_NUMBERS = {
    "eq4_input_row": (0, 3),
    "eq5_structure": (0, 2, 3),
    "i1_much_less_than_i2": (0, 1, 3),
    "eq8_single_actuator": (0, 1, 2, 6),
    "eq8_printed_step": (0, 1),
    "eq8_conclusion": (1, 2),
    "case2_difference": (1, 2, 3, 4),
    "case3_independent": (0, 1, 2, 3),
    "case4_coupled": (0, 1, 3),
    "single_integrator": (1, 2, 3),
    "eq9_gains": (0, 2),
    "eq10_nominal": (0, 2, 3),
    "eq11_minimum_phase": (0, 2, 5),
    "eq12_13_form": (1, 2),
    "eq12_13_equalities": (0, 3, 5),
    "mediolateral": (1, 2, 7),
    "three_feet": (1, 4),
}


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return "∞" if v > 0 else ("-∞" if v < 0 else "nan")
        return f"{v:.7g}"
    if v is None:
        return "—"
    if isinstance(v, str):
        return v
    if isinstance(v, (list, tuple, np.ndarray)):
        arr = np.asarray(v, dtype=object)
        if arr.ndim == 2:
            return "[" + "; ".join(" ".join(_fmt(x) for x in row) for row in v) + "]"
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def _md_cell(s: str) -> str:
    return s.replace("|", "\\|").replace("\n", " ")


def markdown(rep: Reproduction) -> str:
    """report.md: the summary table, the figures, every claim with its numbers, robustness."""
    res = rep.results()
    counts = res["verdict_counts"]
    out = [
        "# footlab reproduce: *Coordinating Feet in Bipedal Balance*, claim by claim",
        "",
        f"Defaults: Table I (m·l = {BalanceParams().ml} kg m, I = {BalanceParams().inertia} kg m², "
        f"g = {BalanceParams().g} m/s², t_s = {BalanceParams().ts} s), Q = R = I, right-ankle offset −0.5 N m. "
        f"Computed in {rep.seconds:.1f} s. Verdicts: "
        + ", ".join(f"{n} {v}" for v, n in counts.items())
        + ". Each verdict is computed from the numbers shown against the tolerance stated.",
        "",
        "| claim | where | verdict | key numbers |",
        "|---|---|---|---|",
    ]
    for c in rep.claims:
        pick = [c.numbers[i] for i in KEY_NUMBERS.get(c.id, (0, 1, 2)) if i < len(c.numbers)]
        key = "; ".join(f"{n.name} = {_fmt(n.value)} {n.unit}".strip() for n in pick)
        v = c.verdict + (f" (reading: {c.reading_verdict})" if c.reading_verdict else "")
        out.append(f"| [{c.id}](#{c.id}) | {_md_cell(c.where)} | **{v}** | {_md_cell(key)} |")
    out += [
        "",
        "## Figures",
        "",
        "![Fig. 2: the four cases on the linear model](fig2.png)",
        "",
        "*Fig. 2 regenerated: the four cases on the linear model (left foot blue, right orange, "
        "joint/summed black dashed; grey lines: the foot edges at ±5 cm).*",
        "",
        "![Fig. 3: the four cases on the MuJoCo biped](fig3.png)",
        "",
        "*Fig. 3 counterpart: the same gains on the MuJoCo biped; dotted lines mark contact events "
        "(colour of the foot; grey: fall).*",
        "",
        "![sweep](sweep.png)",
        "",
        "*Beyond the paper: |I2|/|I1| against the time step, the weight sizes and the sum/difference "
        "weight ratio.*",
        "",
        "## Claims",
        "",
    ]
    for c in rep.claims:
        out += [
            f"### {c.id}",
            "",
            f"**{c.where}.** {c.claim}",
            "",
            f"**Verdict: {c.verdict}**"
            + (f" — under the reading: **{c.reading_verdict}**" if c.reading_verdict else ""),
            f"(tolerance: {c.tolerance})",
            "",
        ]
        if c.reading:
            out += [f"*Reading used:* {c.reading}.", ""]
        out += ["| quantity | value | unit | note |", "|---|---|---|---|"]
        for n in c.numbers:
            out.append(f"| {_md_cell(n.name)} | {_md_cell(_fmt(n.value))} | {n.unit} | {_md_cell(n.note)} |")
        out += [""]
        if c.notes:
            out += [c.notes, ""]
    rb = rep.robustness
    out += [
        "## Robustness on the MuJoCo biped (beyond the paper)",
        "",
        "![robustness](robustness.png)",
        "",
        rb.field_notes,
        "",
        "| case | max offset survived (N m) | max push survived (N s) | "
        + " | ".join(next(iter(rb.scenarios.values())))
        + " |",
        "|---|---|---|" + "---|" * len(next(iter(rb.scenarios.values()))),
    ]
    for c in rb.cases:
        cells = [
            "flat" if rb.flat_throughout[c][k] else ("stood, rocked" if ok else "fell")
            for k, ok in rb.scenarios[c].items()
        ]
        out.append(
            f"| {CASE_NAMES.get(c, 'Eq. 10')} ({c}) | {rb.max_offset[c]:.3g} | {rb.max_push[c]:.3g} | "
            + " | ".join(cells)
            + " |"
        )
    out += [
        "",
        f"Bisection: {rb.iterations} steps over offsets {rb.offset_range} N m and pushes "
        f"{rb.push_range} N s; a value at the top of its range means 'at least'.",
        "",
    ]
    return "\n".join(out) + "\n"


def _data_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def to_html(md: str, out: Path) -> str:
    """A self-contained page of the report: markdown-it (CommonMark + tables, raw HTML off),
    headings with ids for the summary's links, our figures inlined as data URIs."""
    parser = MarkdownIt("commonmark", {"html": False}).enable("table")
    tokens = parser.parse(md)
    for i, tok in enumerate(tokens):
        if tok.type == "heading_open":
            text = tokens[i + 1].content
            # h3 is a claim: its id is the claim's id, as the summary table links it
            tok.attrSet("id", text if tok.tag == "h3" else re.sub(r"\W+", "-", text.lower()))
        for child in tok.children or ():
            if child.type == "image" and child.attrGet("src") in FIGURES:
                child.attrSet("src", _data_uri(out / str(child.attrGet("src"))))
    style = (
        "body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;line-height:1.45}"
        "table{border-collapse:collapse;margin:.5em 0 1em;font-size:.9em}td,th{border:1px solid #ccc;"
        "padding:3px 6px;vertical-align:top}th{background:#f3f3f3}img{max-width:100%}"
    )
    return (
        '<!doctype html><html lang="en"><head><meta charset="utf-8">'
        "<title>footlab reproduce</title>"
        f"<style>{style}</style></head><body>\n"
        + parser.renderer.render(tokens, parser.options, {})
        + "</body></html>\n"
    )


def _atomic(path: Path, write: Callable[[Path], None]) -> None:
    """``write`` a temporary file beside ``path``, then rename it into place."""
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")  # the suffix: matplotlib reads it
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _text(path: Path, text: str) -> None:
    _atomic(path, lambda p: p.write_text(text, encoding="utf-8"))


def write(rep: Reproduction, out: Path | str = DEFAULT_OUT) -> Path:
    """Write figures, report.md, report.html and (last) results.json into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    figures = {
        "fig2.png": lambda p: cases_figure(
            rep.linear,
            "Fig. 2 regenerated: LQR controllers on the linear model (right ankle offset −0.5 N m)",
            p,
            mujoco=False,
        ),
        "fig3.png": lambda p: cases_figure(
            rep.mujoco,
            "Fig. 3 counterpart: the same gains on the MuJoCo biped (right ankle offset −0.5 N m)",
            p,
            mujoco=True,
        ),
        "sweep.png": lambda p: sweep_figure(rep.sweep, p),
        "robustness.png": lambda p: robustness_figure(rep.robustness, p),
    }
    for name, draw in figures.items():
        _atomic(out / name, draw)
    md = markdown(rep)
    _text(out / "report.md", md)
    _text(out / "report.html", to_html(md, out))
    _text(out / RESULTS, json.dumps(rep.results(), indent=1, allow_nan=False))
    return out


def reproduce(out: Path | str = DEFAULT_OUT) -> Path:
    """``footlab reproduce``: compute every check and write the report into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.time()
    stages = (*STAGES, "the figures and the report files")

    def status(i: int, stage: str) -> None:
        info = {"stage": stage, "step": i + 1, "of": len(stages), "started": started, "pid": os.getpid()}
        _text(out / STATUS, json.dumps(info))

    try:
        rep = compute(progress=status)
        status(len(stages) - 1, stages[-1])
        return write(rep, out)
    finally:
        (out / STATUS).unlink(missing_ok=True)
