"""``footlab reproduce``: the paper checked claim by claim, figures regenerated, one report.

Numbers come from ``sim.claims`` (pure numerics); this module draws the figures (matplotlib,
headless Agg), writes ``report.md``, a self-contained ``report.html`` (figures as data URIs)
and ``results.json`` (every number in the report), and serves them: ``GET /api/reproduce``
(results.json, computed once per process and cached) and the latest report directory as
static files under ``/reproduction/``.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fastapi import APIRouter
from fastapi.staticfiles import StaticFiles

from footlab.sim import claims as C
from footlab.sim.metrics import Run, summarise
from footlab.sim.params import BalanceParams

DEFAULT_OUT = Path("reproduction")
RUN_XLIM = C.RUN_SECONDS  # s, time axis of Figs. 2 and 3
FILES = ("fig2.png", "fig3.png", "sweep.png", "robustness.png", "report.md", "report.html", "results.json")
LEFT, RIGHT, JOINT = "#1f77b4", "#d62728", "black"  # left foot blue, right foot red, joint black
# The paper's Fig. 2 / Fig. 3 layout: cases 1, 2 on the left, 3, 4 on the right.
PANEL = {"sum": (0, 0), "difference": (1, 0), "independent": (0, 1), "coupled": (1, 1)}
TITLES = {
    "sum": "Case 1: single integrator, sum of torques",
    "difference": "Case 2: single integrator, difference of torques",
    "independent": "Case 3: two integrators, no cross coupling",
    "coupled": "Case 4: two integrators, cross coupled",
}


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


@dataclass(frozen=True)
class Reproduction:
    """Everything the report shows."""

    claims: list
    sweep: C.Sweep
    robustness: C.Robustness
    linear: dict[str, Run]
    mujoco: dict[str, Run]
    seconds: float  # wall time of the computation

    def results(self) -> dict:
        """results.json: every number in the report."""
        counts = {v: sum(c.verdict == v for c in self.claims) for v in C.VERDICTS}
        return {
            "paper": "Coordinating Feet in Bipedal Balance (2006)",
            "params": BalanceParams().to_dict(),
            "verdict_counts": counts,
            "claims": [c.to_dict() for c in self.claims],
            "sweep": self.sweep.to_dict(),
            "robustness": self.robustness.to_dict(),
            "runs": {
                "linear": {c: _summary(r) for c, r in self.linear.items()},
                "mujoco": {c: _summary(r) for c, r in self.mujoco.items()},
            },
            "compute_seconds": self.seconds,
        }


def _summary(r: Run) -> dict:
    s = summarise(r)
    return C._plain({k: s[k] for k in ("duration", "final", "peak", "fell", "events")})


def compute() -> Reproduction:
    """Run every check on the paper's defaults."""
    t0 = time.perf_counter()
    p = BalanceParams()
    linear = C.linear_runs(p)
    sw = C.sweep(p)
    claims = C.all_claims(p, runs=linear, sw=sw)
    mujoco = C.mujoco_runs()
    rob = C.robustness()
    return Reproduction(claims, sw, rob, linear, mujoco, time.perf_counter() - t0)


_CACHE: dict[str, Reproduction] = {}
_LOCK = threading.Lock()
_LATEST: list[Path] = []  # the last directory a report was written to in this process


def cached() -> Reproduction:
    """The defaults' reproduction, computed once per process."""
    with _LOCK:
        if "default" not in _CACHE:
            _CACHE["default"] = compute()
        return _CACHE["default"]


# -- figures ----------------------------------------------------------------------------------


def _plt():
    """pyplot on the headless Agg backend, imported on first use (the web app need not load it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _first_events(r: Run) -> list[dict]:
    """First occurrence of each (kind, foot) up to and including the fall (resets dropped)."""
    seen, out = set(), []
    for e in r.events:
        key = (e["kind"], e["foot"])
        if key in seen or e["kind"] == "reset":
            continue
        seen.add(key)
        out.append(e)
        if e["kind"] == "fall":
            break
    return out


def _events(a1, a2, r: Run) -> None:
    """Dotted lines at contact events (the foot's colour; grey: fall), listed in a box."""
    ev = _first_events(r)
    for e in ev:
        color = {"left": LEFT, "right": RIGHT}.get(e["foot"], "0.35")
        for ax in (a1, a2):
            ax.axvline(e["t"], color=color, ls=":", lw=1.3)
    if not ev:
        a2.text(
            0.99,
            0.04,
            "no contact events: feet flat throughout",
            transform=a2.transAxes,
            fontsize=6.5,
            ha="right",
            va="bottom",
            bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": "0.7"},
        )
    else:
        lines = [
            f"{e['t']:.2f} s  {(e['foot'] or '')} {e['kind'].replace('_', ' ')}".replace("  ", " ")
            for e in ev[:6]
        ]
        a2.text(
            0.99,
            0.04,
            "contact events\n" + "\n".join(lines),
            transform=a2.transAxes,
            fontsize=6.5,
            ha="right",
            va="bottom",
            bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": "0.7"},
        )


def _cases_figure(runs: dict[str, Run], title: str, path: Path, mujoco: bool) -> None:
    plt = _plt()
    fig = plt.figure(figsize=(12, 8.5), constrained_layout=True)
    outer = fig.add_gridspec(2, 2)
    for case, (row, col) in PANEL.items():
        r = runs[case]
        fall = [e["t"] for e in r.events if e["kind"] == "fall"]
        if fall:  # after a fall the motors go limp: show the run up to it only
            keep = r.t <= fall[0]
            r = Run(
                **{
                    **r.__dict__,
                    **{
                        k: getattr(r, k)[keep]
                        for k in ("t", "theta", "theta_dot", "tau", "cop", "cop_joint", "load")
                    },
                }
            )
        inner = outer[row, col].subgridspec(2, 1, hspace=0.05)
        a1 = fig.add_subplot(inner[0])
        a2 = fig.add_subplot(inner[1], sharex=a1)
        half = r.foot_length / 2 * 1e3
        a1.plot(r.t, r.cop[:, 0] * 1e3, color=LEFT, lw=1.3, label="left CoP")
        a1.plot(r.t, r.cop[:, 1] * 1e3, color=RIGHT, lw=1.3, label="right CoP")
        a1.plot(r.t, r.cop_joint * 1e3, color=JOINT, ls="--", lw=1.1, label="joint CoP")
        a1.axhline(half, color="0.6", lw=0.8)
        a1.axhline(-half, color="0.6", lw=0.8)
        finite = np.abs(r.cop[np.isfinite(r.cop)]) * 1e3
        lim = min(1.15 * half, 1.2 * max(float(finite.max()) if finite.size else 1.0, 1.0))
        a1.set_ylim(-lim, lim)
        a1.set_ylabel("CoP fwd of ankle (mm)")
        a1.set_title(TITLES[case], fontsize=10)
        a1.tick_params(labelbottom=False)
        a2.plot(r.t, r.tau[:, 0], color=LEFT, lw=1.3, label="left torque")
        a2.plot(r.t, r.tau[:, 1], color=RIGHT, lw=1.3, label="right torque")
        a2.plot(r.t, r.tau.sum(1), color=JOINT, ls="--", lw=1.1, label="summed torque")
        tmax = np.abs(r.tau[np.isfinite(r.tau)]).max() if np.isfinite(r.tau).any() else 1.0
        edge = r.foot_length / 2 * float(np.nanmean(r.load[0])) * 1.15
        a2.set_ylim(-min(1.2 * tmax, edge * 1.5), min(1.2 * tmax, edge * 1.5))
        a2.set_ylabel("ankle torque (N m)")
        a2.set_xlabel("time (s)")
        for ax in (a1, a2):
            ax.grid(alpha=0.3)
            ax.set_xlim(0, RUN_XLIM)
        if mujoco:
            _events(a1, a2, r)
            if fall:
                a1.set_title(TITLES[case] + f" (fell at {fall[0]:.2f} s)", fontsize=10)
        else:
            for e in r.events[:2]:
                a1.axvline(e["t"], color=LEFT if e["foot"] == "left" else RIGHT, ls=":", lw=1.2)
            if r.events:
                a1.annotate(
                    f"feet reach their edges (±{half:.0f} mm) at {r.events[0]['t']:.2f} s:\n"
                    "beyond, the flat-foot linear model is void",
                    (0.02, 0.72),
                    xycoords="axes fraction",
                    fontsize=7,
                )
        if (row, col) == (0, 0):
            a1.legend(fontsize=7, loc="upper right", ncol=3)
            a2.legend(fontsize=7, loc="upper right", ncol=3)
    fig.suptitle(title, fontsize=12)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _sweep_figure(sw: C.Sweep, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(1, 3, figsize=(13, 4), constrained_layout=True)
    ax[0].loglog(sw.ts * 1e3, sw.ratio_ts, "o-", ms=3, color="tab:purple", label="LQR, Q = R = I")
    ax[0].loglog(
        sw.ts * 1e3, sw.asymptote_ts, "k--", lw=1, label=r"$2/(\omega\, t_s)$, $\omega=\sqrt{mgl/I}$"
    )
    ax[0].axhline(C.MUCH_LESS, color="0.5", lw=0.8)
    ax[0].axvline(1.0, color="0.5", ls=":", lw=0.8)
    ax[0].annotate("Table I: 1 ms", (1.05, sw.ratio_ts.min()), fontsize=8)
    ax[0].set_xlabel("time step $t_s$ (ms)")
    ax[0].set_ylabel("$|I_2| / |I_1|$")
    ax[0].set_title("cross coupling vs time step")
    ax[0].legend(fontsize=8)
    ax[1].semilogx(sw.q_over_r, sw.ratio_qr, "o", ms=4, color="tab:green")
    ax[1].set_ylim(0, 1.2 * sw.ratio_qr.max())
    ax[1].set_xlabel("integrator weight / input weight  q / r")
    ax[1].set_ylabel("$|I_2| / |I_1|$")
    ax[1].set_title("Q = diag(1, 1, q, q), R = r I  ($t_s$ = 1 ms)")
    ax[2].loglog(sw.rho, sw.ratio_rho, "-", color="tab:orange")
    ax[2].axhline(1.0, color="0.5", lw=0.8)
    ax[2].set_xlabel(r"weight on summed / on differenced integrator  $\rho$")
    ax[2].set_ylabel("$|I_2| / |I_1|$")
    ax[2].set_title(r"unequal sum / difference weights ($t_s$ = 1 ms)")
    for a in ax:
        a.grid(alpha=0.3, which="both")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _robustness_figure(rb: C.Robustness, path: Path) -> None:
    plt = _plt()
    from matplotlib.colors import ListedColormap

    cases = list(rb.cases)
    names = [C.CASE_NAMES.get(c, "Eq. 10 robot") + f"\n({c})" for c in cases]
    fig, ax = plt.subplots(
        1, 3, figsize=(14, 4.2), constrained_layout=True, gridspec_kw={"width_ratios": [1, 1, 1.3]}
    )
    x = np.arange(len(cases))
    bars = ax[0].bar(x, [rb.max_offset[c] for c in cases], color="tab:blue")
    ax[0].bar_label(bars, fmt="%.3g", fontsize=8)
    ax[0].set_ylabel("largest right-ankle offset survived (N m)")
    ax[0].set_title(f"miscalibration, {rb.offset_horizon:g} s runs")
    bars = ax[1].bar(x, [rb.max_push[c] for c in cases], color="tab:green")
    ax[1].bar_label(bars, fmt="%.3g", fontsize=8)
    ax[1].set_ylabel("largest forward push survived (N s)")
    ax[1].set_title(f"{rb.push_duration:g} s push at the CoM, {rb.push_horizon:g} s runs")
    for a in ax[:2]:
        a.set_xticks(x, names, fontsize=7)
        a.grid(alpha=0.3, axis="y")
    kinds = list(next(iter(rb.scenarios.values())))
    grid = np.array(
        [
            [
                2 * rb.flat_throughout[c][k] + (rb.scenarios[c][k] and not rb.flat_throughout[c][k])
                for k in kinds
            ]
            for c in cases
        ],
        float,
    )
    cmap = ListedColormap(["#e06666", "#f6c26b", "#93c47d"])
    ax[2].imshow(grid, cmap=cmap, vmin=0, vmax=2, aspect="auto")
    for i in range(len(cases)):
        for j in range(len(kinds)):
            ax[2].text(
                j,
                i,
                ["fell", "stood,\nrocked", "flat"][int(grid[i, j])],
                ha="center",
                va="center",
                fontsize=7,
            )
    ax[2].set_xticks(range(len(kinds)), [k.replace("_", "\n") for k in kinds], fontsize=8)
    ax[2].set_yticks(range(len(cases)), [n.replace("\n", " ") for n in names], fontsize=7)
    ax[2].set_title(f"support change under the right foot at 0.5 s, {rb.scenario_horizon:g} s runs")
    fig.suptitle("MuJoCo biped, paper's offsets (0, -0.5) N m unless varied", fontsize=11)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- text -------------------------------------------------------------------------------------------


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
        "*Fig. 2 regenerated: the four cases on the linear model (left foot blue, right red, joint/summed "
        "black dashed; grey lines: the foot edges at ±5 cm).*",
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
            f"| {C.CASE_NAMES.get(c, 'Eq. 10')} ({c}) | {rb.max_offset[c]:.3g} | {rb.max_push[c]:.3g} | "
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


def _inline_md(text: str) -> str:
    """Escape, then **bold** and *italic* spans of one line of our own markdown."""
    import re

    s = html.escape(text)
    s = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", s)
    s = re.sub(r"\*(.+?)\*", r"<em>\1</em>", s)
    s = re.sub(r"\[([^\]]+)\]\(#([\w-]+)\)", r'<a href="#\2">\1</a>', s)
    return s


def to_html(md: str, out: Path) -> str:
    """A self-contained page of the report (our markdown subset; figures as data URIs)."""
    import re

    body, table = [], []

    def flush():
        if table:
            rows = [r for r in table if not re.fullmatch(r"\|(-+\|)+", r.replace(" ", ""))]
            cells = [[c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", r)[1:-1]] for r in rows]
            h = "".join(f"<th>{_inline_md(c)}</th>" for c in cells[0])
            b = "".join(
                "<tr>" + "".join(f"<td>{_inline_md(c)}</td>" for c in row) + "</tr>" for row in cells[1:]
            )
            body.append(f"<table><thead><tr>{h}</tr></thead><tbody>{b}</tbody></table>")
            table.clear()

    for line in md.splitlines():
        if line.startswith("|"):
            table.append(line)
            continue
        flush()
        if m := re.fullmatch(r"!\[(.*)\]\((.+\.png)\)", line):
            body.append(f'<img alt="{html.escape(m[1])}" src="{_data_uri(out / m[2])}">')
        elif m := re.fullmatch(r"(#{1,3}) (.*)", line):
            n = len(m[1])
            ident = m[2] if n == 3 else re.sub(r"\W+", "-", m[2].lower())
            body.append(f'<h{n} id="{html.escape(ident)}">{_inline_md(m[2])}</h{n}>')
        elif line.strip():
            body.append(f"<p>{_inline_md(line)}</p>")
    flush()
    style = (
        "body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;line-height:1.45}"
        "table{border-collapse:collapse;margin:.5em 0 1em;font-size:.9em}td,th{border:1px solid #ccc;"
        "padding:3px 6px;vertical-align:top}th{background:#f3f3f3}img{max-width:100%}"
    )
    return (
        '<!doctype html><html lang="en"><head><meta charset="utf-8">'
        "<title>footlab reproduce</title>"
        f"<style>{style}</style></head><body>" + "\n".join(body) + "</body></html>\n"
    )


def write(rep: Reproduction, out: Path | str = DEFAULT_OUT) -> Path:
    """Write figures, report.md, report.html and results.json into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _cases_figure(
        rep.linear,
        "Fig. 2 regenerated: LQR controllers on the linear model (right ankle offset −0.5 N m)",
        out / "fig2.png",
        mujoco=False,
    )
    _cases_figure(
        rep.mujoco,
        "Fig. 3 counterpart: the same gains on the MuJoCo biped (right ankle offset −0.5 N m)",
        out / "fig3.png",
        mujoco=True,
    )
    _sweep_figure(rep.sweep, out / "sweep.png")
    _robustness_figure(rep.robustness, out / "robustness.png")
    md = markdown(rep)
    (out / "report.md").write_text(md, encoding="utf-8")
    (out / "report.html").write_text(to_html(md, out), encoding="utf-8")
    res = C._plain(rep.results())
    (out / "results.json").write_text(json.dumps(res, indent=1, allow_nan=False), encoding="utf-8")
    with _LOCK:
        _LATEST[:] = [out.resolve()]
    return out


def reproduce(out: Path | str = DEFAULT_OUT) -> Path:
    """``footlab reproduce``: compute (once per process) and write the report."""
    return write(cached(), out)


# -- web ----------------------------------------------------------------------------------------------


def report_dir() -> Path:
    """The latest report directory: the last one written by this process, else
    $FOOTLAB_REPORT_DIR, else ./reproduction."""
    with _LOCK:
        if _LATEST:
            return _LATEST[0]
    return Path(os.environ.get("FOOTLAB_REPORT_DIR", DEFAULT_OUT)).resolve()


class ReportFiles(StaticFiles):
    """The report directory's own files, looked up at request time (it may appear after the app
    starts); 404 while there is none. StaticFiles keeps every lookup inside that directory."""

    def __init__(self) -> None:
        super().__init__(directory=None, check_dir=False)

    async def check_config(self) -> None:  # the directory may not exist yet: not an error
        return None

    def lookup_path(self, path: str):
        root = report_dir()
        if not root.is_dir():
            return "", None
        self.all_directories = [root]
        return super().lookup_path(path if path.strip("/.") else "report.html")


router = APIRouter()


@router.get("/api/reproduce", tags=["reproduce"], summary="The paper checked claim by claim (results.json)")
def api_reproduce() -> dict:
    """Every claim's verdict and numbers, the sweep and the robustness table, computed once
    per process (the first call takes several seconds) and cached."""
    return C._plain(cached().results())


router.mount("/reproduction", ReportFiles(), name="reproduction")
