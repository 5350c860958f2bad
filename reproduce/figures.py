"""The report's figures: Fig. 2 and Fig. 3 regenerated, the cross-coupling sweep, robustness.

Drawn with matplotlib on the headless Agg backend, imported on first use. The feet have the
lab's and the README's colours everywhere: left blue, right orange, joint / summed black.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from footlab.reproduce.claim import CASE_NAMES, RUN_SECONDS
from footlab.reproduce.robustness import PUSH_AT, Robustness
from footlab.reproduce.sec2_model import MUCH_LESS, Sweep
from footlab.sim.metrics import Run

LEFT, RIGHT, JOINT = "#1f77b4", "#ff7f0e", "black"  # left foot blue, right foot orange, joint black
STUDY = "#6a3d9a"  # plots that are not about one foot (purple: neither foot's colour)
# The paper's Fig. 2 / Fig. 3 layout: cases 1, 2 on the left, 3, 4 on the right.
PANEL = {"sum": (0, 0), "difference": (1, 0), "independent": (0, 1), "coupled": (1, 1)}
TITLES = {
    "sum": "Case 1: single integrator, sum of torques",
    "difference": "Case 2: single integrator, difference of torques",
    "independent": "Case 3: two integrators, no cross coupling",
    "coupled": "Case 4: two integrators, cross coupled",
}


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


def cases_figure(runs: dict[str, Run], title: str, path: Path, mujoco: bool) -> None:
    """Fig. 2 / Fig. 3's layout: per case the CoPs (with the foot edges) over the ankle torques."""
    plt = _plt()
    fig = plt.figure(figsize=(12, 8.5), constrained_layout=True)
    outer = fig.add_gridspec(2, 2)
    for case, (row, col) in PANEL.items():
        r = runs[case]
        fall = [e["t"] for e in r.events if e["kind"] == "fall"]
        if fall:  # after a fall the motors go limp: show the run up to it only
            keep = r.t <= fall[0]
            r = replace(
                r,
                **{
                    k: getattr(r, k)[keep]
                    for k in ("t", "theta", "theta_dot", "tau", "cop", "cop_joint", "load")
                },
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
            ax.set_xlim(0, RUN_SECONDS)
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


def sweep_figure(sw: Sweep, path: Path) -> None:
    """|I2|/|I1| against the time step, the weights' size and the sum/difference weight ratio."""
    plt = _plt()
    fig, ax = plt.subplots(1, 3, figsize=(13, 4), constrained_layout=True)
    ax[0].loglog(sw.ts * 1e3, sw.ratio_ts, "o-", ms=3, color=STUDY, label="LQR, Q = R = I")
    ax[0].loglog(
        sw.ts * 1e3, sw.asymptote_ts, "k--", lw=1, label=r"$2/(\omega\, t_s)$, $\omega=\sqrt{mgl/I}$"
    )
    ax[0].axhline(MUCH_LESS, color="0.5", lw=0.8)
    ax[0].axvline(1.0, color="0.5", ls=":", lw=0.8)
    ax[0].annotate("Table I: 1 ms", (1.05, sw.ratio_ts.min()), fontsize=8)
    ax[0].set_xlabel("time step $t_s$ (ms)")
    ax[0].set_ylabel("$|I_2| / |I_1|$")
    ax[0].set_title("cross coupling vs time step")
    ax[0].legend(fontsize=8)
    ax[1].semilogx(sw.q_over_r, sw.ratio_qr, "o", ms=4, color=STUDY)
    ax[1].set_ylim(0, 1.2 * sw.ratio_qr.max())
    ax[1].set_xlabel("integrator weight / input weight  q / r")
    ax[1].set_ylabel("$|I_2| / |I_1|$")
    ax[1].set_title("Q = diag(1, 1, q, q), R = r I  ($t_s$ = 1 ms)")
    ax[2].loglog(sw.rho, sw.ratio_rho, "-", color=STUDY)
    ax[2].axhline(1.0, color="0.5", lw=0.8)
    ax[2].set_xlabel(r"weight on summed / on differenced integrator  $\rho$")
    ax[2].set_ylabel("$|I_2| / |I_1|$")
    ax[2].set_title(r"unequal sum / difference weights ($t_s$ = 1 ms)")
    for a in ax:
        a.grid(alpha=0.3, which="both")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def robustness_figure(rb: Robustness, path: Path) -> None:
    """Per case: largest offset and push survived, and the support changes stood through."""
    plt = _plt()
    from matplotlib.colors import ListedColormap

    cases = list(rb.cases)
    names = [CASE_NAMES.get(c, "Eq. 10 robot") + f"\n({c})" for c in cases]
    fig, ax = plt.subplots(
        1, 3, figsize=(14, 4.2), constrained_layout=True, gridspec_kw={"width_ratios": [1, 1, 1.3]}
    )
    x = np.arange(len(cases))
    bars = ax[0].bar(x, [rb.max_offset[c] for c in cases], color=STUDY)
    ax[0].bar_label(bars, fmt="%.3g", fontsize=8)
    ax[0].set_ylabel("largest right-ankle offset survived (N m)")
    ax[0].set_title(f"miscalibration, {rb.offset_horizon:g} s runs")
    bars = ax[1].bar(x, [rb.max_push[c] for c in cases], color=STUDY)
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
    ax[2].set_title(f"support change under the right foot at {PUSH_AT:g} s, {rb.scenario_horizon:g} s runs")
    fig.suptitle("MuJoCo biped, paper's offsets (0, -0.5) N m unless varied", fontsize=11)
    fig.savefig(path, dpi=110)
    plt.close(fig)
