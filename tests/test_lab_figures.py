"""What the lab draws, checked against closed forms and independent references: axis
ranges and ticks, the CoP markers' mapping onto the soles, the camera's projection and
framing, the force plate's positions, the gain map's points, the modes, warnings and gain
ranges of the Gains readout (python-control as the independent reference)."""

from __future__ import annotations

import math
import re

import control
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from footlab.server import gains
from footlab.server.camera import PRESETS, View, frame, geom_corners, inside, project
from footlab.server.content import MAP_C, MAP_LIM, gain_map_svg
from footlab.server.forceplate import PX_PER_MM, PlateTrail, forceplate_svg
from footlab.server.plots import axis, decimate, extent, extents, options
from footlab.server.scene import marker_offset
from footlab.server.session import LabSession, Ring
from footlab.sim.design import design
from footlab.sim.model import plant
from footlab.sim.params import BalanceParams

finite = st.floats(-1e4, 1e4, allow_nan=False)


# -- axis ranges and ticks -------------------------------------------------------------------


@given(finite, finite, st.sampled_from([1.0, 0.1]))
def test_an_axis_holds_the_data_and_its_minimum_span_with_distinct_whole_ticks(a, b, m):
    lo, hi = min(a, b), max(a, b)
    ax = axis(lo, hi, m)
    assert ax.lo <= min(lo, -m) and ax.hi >= max(hi, m), (lo, hi, ax)
    assert len(set(ax.labels)) == len(ax.labels), f"two ticks read the same: {ax.labels}"
    assert 3 <= len(ax.ticks) <= 12, ax
    assert all(ax.lo - 1e-9 <= t <= ax.hi + 1e-9 for t in ax.ticks)
    for t, label in zip(ax.ticks, ax.labels):  # each label is its tick, rounded to the step
        assert float(label.replace("−", "-")) == pytest.approx(t, abs=1e-9 + 1e-6 * abs(t))
    step = np.diff(ax.ticks)
    mantissa = step[0] / 10 ** math.floor(math.log10(step[0]) + 1e-9)
    assert np.allclose(step, step[0]) and min(abs(mantissa - m) for m in (1, 2, 5)) < 1e-9, step


def test_noise_about_a_settled_value_is_not_blown_up():
    """Case 4 settled: every sample within 1e-5 mm of zero. The axis stays at ±1 mm (the
    issue: ticks read 0 and -0 while the noise was drawn as large oscillations)."""
    ax = axis(-1e-5, 2e-5, 1.0)
    assert (ax.lo, ax.hi) == (-1.0, 1.0) and ax.labels == ("−1.0", "−0.5", "0.0", "0.5", "1.0")
    assert "−0" not in [lab for lab in ax.labels if float(lab.replace("−", "-")) == 0]


def test_a_range_is_kept_while_the_data_fill_it_and_fixed_ranges_are_exact():
    first = axis(-7.3, 7.3, 1.0)
    assert axis(-7.0, 7.1, 1.0, current=first) is first, "no flicker between two nearby ranges"
    assert axis(-1e-5, 1e-5, 1.0, current=first) != first, "a range shrinks once the data leave most of it"
    fixed = axis(-1e-5, 1e-5, 1.0, fixed=(-55.0, 55.0))
    assert (fixed.lo, fixed.hi) == (-55.0, 55.0)
    assert extent(np.array([np.nan, 1.0, -2.0]), np.array([])) == (-2.0, 1.0)
    assert all(math.isnan(v) for v in extent(np.array([np.nan])))


def test_uplot_options_are_json_with_the_ticks_labels_and_the_foot_edges():
    ax = axis(-60.0, 10.0, 1.0)
    opts = options(ax, "mm", 12, ((-50.0, "heel"), (50.0, "toe")))
    assert opts["scales"]["y"]["range"] == [ax.lo, ax.hi]
    y, edges = opts["axes"][1], opts["axes"][2]
    assert y["splits"] == list(ax.ticks) and y["values"] == list(ax.labels) and y["label"] == "mm"
    assert y["size"] >= max(len(s) for s in ax.labels) * 0.62 * 12, "labels fit their axis"
    assert edges["splits"] == [-50.0] and edges["values"] == ["heel"], "only the edge in range is drawn"
    import json

    json.dumps(opts)  # no functions: it must travel as JSON


# -- markers on their soles ------------------------------------------------------------------


def test_a_plot_is_thinned_to_its_width_with_the_same_samples_as_it_scrolls():
    dt = 0.02
    t = np.arange(0, 501) * dt + 3.0  # a full 10 s window, 3 s into the run
    y = np.sin(t)
    td, yd = decimate(t, (y,), 260, dt)
    assert 240 <= len(td) <= 260 and td[-1] == t[-1] and np.array_equal(yd, np.sin(td))
    later = decimate(t + dt, (y,), 260, dt)[0]  # one sample on: the kept ones stay kept
    common = np.intersect1d(np.round(td / dt), np.round(later / dt))
    assert len(common) >= len(td) - 2
    assert len(decimate(t[:100], (y[:100],), 260, dt)[0]) == 100  # short enough: every sample


def test_a_trail_cleared_while_it_is_drawn_is_drawn_afresh_next_time():
    """A Reset clears the trail on the actions thread, possibly while the scheduler thread
    draws it: the next drawing must not keep the points formatted before the clear."""
    from collections import deque

    trail = PlateTrail()
    for i in range(5):
        trail.add({"left": (i * 1e-3, 0.0), "right": (0.0, 0.0)})
    trail.drawn("left", 100.0, 120.0, 1700.0)
    trail.add({"left": (9e-3, 0.0), "right": (0.0, 0.0)})

    class ClearedMidway(deque):  # the Reset lands as the drawing reads the new points
        armed = True

        def __iter__(self):
            if self.armed:
                self.armed = False
                trail.clear()
            return super().__iter__()

    trail.points["left"] = ClearedMidway(trail.points["left"], maxlen=trail.points["left"].maxlen)
    trail.drawn("left", 100.0, 120.0, 1700.0)
    for i in range(3):
        trail.add({"left": (-i * 1e-3, 1e-3), "right": (0.0, 0.0)})
    want = [f"{100.0 - lat * 1700.0:.1f},{120.0 - fwd * 1700.0:.1f}" for fwd, lat in trail.points["left"]]
    assert trail.drawn("left", 100.0, 120.0, 1700.0) == want


def test_the_ranges_of_many_series_at_once_are_each_series_own():
    rng = np.random.default_rng(7)
    for _ in range(200):
        series = rng.normal(0, 10, (7, int(rng.integers(2, 40))))
        for row in rng.choice(7, int(rng.integers(0, 4)), replace=False):  # airborne, or worse
            cells = rng.random(series.shape[1]) < rng.choice([0.3, 1.0])
            series[row, cells] = rng.choice([np.nan, np.inf, -np.inf])
        lo, hi = extents(series)
        for j, row in enumerate(series):
            want = extent(row)
            assert (lo[j], hi[j]) == want or (np.isnan(want[0]) and np.isnan(lo[j]) and np.isnan(hi[j]))


def test_a_doubled_ring_reads_as_the_plain_one_and_as_the_last_samples():
    """The plots' ring writes each row twice so its window is one block; it must read as the
    plain ring and as a list of the last ``n`` rows, through wrap-arounds and clears."""
    rng = np.random.default_rng(11)
    plain, doubled, rows = Ring(5, 3), Ring(5, 3, doubled=True), []
    for i in range(200):
        if rng.random() < 0.03:
            plain.clear(), doubled.clear(), rows.clear()
        row = (float(i), *rng.normal(size=2))
        plain.push(row), doubled.push(row), rows.append(row)
        want = np.array(rows[-5:])
        assert np.array_equal(doubled.view(), want) and np.array_equal(plain.view(), want), i


@given(st.floats(-0.2, 0.2), st.sampled_from([1.0, 5.0, 20.0, 50.0]))
def test_a_cop_marker_stays_on_its_sole_and_reaches_the_edge_with_the_cop(cop, mag):
    heel, toe = -0.02, 0.05  # a sole cut at the heel
    x = marker_offset(cop, heel, toe, mag)
    assert heel <= x <= toe
    assert marker_offset(heel, heel, toe, mag) == pytest.approx(heel)
    assert marker_offset(toe, heel, toe, mag) == pytest.approx(toe)
    assert marker_offset(cop + 1e-4, heel, toe, mag) >= x - 1e-12, "monotonic"


def test_the_marker_magnification_is_its_slope_at_the_ankle():
    h = 1e-10
    for mag in (5.0, 20.0, 50.0):
        slope = (marker_offset(h, -0.05, 0.05, mag) - marker_offset(-h, -0.05, 0.05, mag)) / (2 * h)
        assert slope == pytest.approx(mag, rel=1e-4)


# -- the camera ------------------------------------------------------------------------------


def test_the_projection_is_the_pinhole_of_a_vertical_field_of_view():
    v = View((0.0, -5.0, 1.0), (0.0, 0.0, 1.0), math.radians(60))
    fov_edge = (0.0, 0.0, 1.0 + 5.0 * math.tan(math.radians(30)))  # on the top edge of the view
    right = (5.0 * math.tan(math.radians(30)) * 800 / 600, 0.0, 1.0)  # on the right edge
    px, z = project(np.array([(0.0, 0.0, 1.0), fov_edge, right]), v, 800, 600)
    assert px[0] == pytest.approx((400, 300)) and z[0] == pytest.approx(5.0)
    assert px[1] == pytest.approx((400, 0), abs=1e-9)
    assert px[2] == pytest.approx((800, 300), abs=1e-9)


@pytest.mark.parametrize("size", [(574, 768), (1122, 1080), (300, 900)])
@pytest.mark.parametrize("name", list(PRESETS))
def test_each_preset_frames_its_subject_as_close_as_it_fits(name, size):
    s = LabSession("cam")
    preset = PRESETS[name]
    pts = geom_corners(s.sim.model, s.sim.data, preset.subject)
    v = frame(pts, preset, *size)
    assert inside(pts, v, *size, margin=preset.margin - 1e-3), f"{name} at {size}: not all inside"
    target = np.array(v.look_at)
    closer = View(tuple(target + 0.97 * (np.array(v.position) - target)), v.look_at, v.fov)
    assert not inside(pts, closer, *size, margin=preset.margin), f"{name} at {size}: it could be closer"


# -- the force plate ---------------------------------------------------------------------------


def test_the_force_plate_draws_each_cop_where_it_is_true_to_scale():
    trail = PlateTrail()
    cop = {"left": (0.012, 0.003), "right": (-0.0195, -0.001)}
    trail.add(cop)
    svg = forceplate_svg(
        0.10,
        0.08,
        {"left": (-0.05, 0.05), "right": (-0.02, 0.05)},
        cop,
        -0.004,
        {"left": "flat", "right": "heel"},
        trail,
    )
    dots = [(float(x), float(y)) for x, y in re.findall(r'<circle cx="([\d.]+)" cy="([\d.]+)" r="7"', svg)]
    axis_y = float(re.search(r'<line x1="4" y1="([\d.]+)"', svg).group(1))
    s = PX_PER_MM * 1e3
    centres = (400 * 0.25, 400 * 0.75)
    for (x, y), foot, c in zip(dots, ("left", "right"), centres):
        fwd, lat = cop[foot]
        assert y == pytest.approx(axis_y - fwd * s, abs=0.06), (
            f"{foot}: forward is up, {PX_PER_MM} units per mm"
        )
        assert x == pytest.approx(c - lat * s, abs=0.06), f"{foot}: the person's left is on the left"
    assert "L +12.0 mm" in svg and "R −19.5 mm" in svg and "joint CoP −4.0 mm" in svg
    assert "at its heel edge" in svg and 'stroke="#f0b400"' in svg, "the foot at its edge is marked"
    region = re.findall(r'<rect x="[\d.]+" y="([\d.]+)" width="[\d.]+" height="([\d.]+)" fill="#ffe8d2"', svg)
    y0, h = map(float, region[0])
    assert y0 + h == pytest.approx(axis_y + 0.02 * s, abs=0.06), "the cut heel's edge is at -20 mm"


def test_the_trail_has_a_fixed_length_whatever_the_runs_length():
    trail = PlateTrail()
    for i in range(10_000):
        trail.add({"left": (i * 1e-6, 0.0), "right": (0.0, 0.0)})
    assert len(trail.points["left"]) == 30
    trail.add({"left": (math.nan, math.nan), "right": (0.0, 0.0)})
    assert len(trail.points["left"]) == 0, "an airborne foot's trail restarts"


def test_the_trail_s_drawn_points_are_its_points_where_the_drawing_puts_them():
    """``PlateTrail.drawn`` formats each point once; whatever was added, cleared or zoomed
    since, it reads as every point formatted afresh."""
    rng = np.random.default_rng(3)
    trail = PlateTrail()

    def fresh(foot, cx, cy, s):
        return [f"{cx - lat * s:.1f},{cy - fwd * s:.1f}" for fwd, lat in trail.points[foot]]

    layouts = [(100.0, 120.0, 1700.0), (300.0, 120.0, 1700.0), (100.0, 140.5, 3400.0)]
    for step in range(400):
        r = rng.random()
        if r < 0.03:
            trail.clear()
        else:
            left = (math.nan, math.nan) if r < 0.06 else tuple(rng.normal(0, 0.02, 2))
            for _ in range(int(rng.integers(1, 40)) if r > 0.97 else 1):  # now and then a burst
                trail.add({"left": left, "right": tuple(rng.normal(0, 0.02, 2))})
        if step % 3:  # not drawn every time a point comes: some are formatted in arrears
            cx, cy, s = layouts[0 if rng.random() < 0.8 else int(rng.integers(1, 3))]
            for foot in ("left", "right"):
                assert trail.drawn(foot, cx, cy, s) == fresh(foot, cx, cy, s), step


# -- the gain map ------------------------------------------------------------------------------


def test_the_gain_map_places_each_case_at_its_designed_i1_i2():
    s = LabSession("map")
    pts = s.gain_map()
    svg = gain_map_svg(pts)
    size, font = 360, 12
    pad = font * 3.0
    span, lim = size - 2 * pad, math.copysign(math.log10(1 + MAP_LIM / MAP_C), 1)

    def inverse(px: float) -> float:  # the map's symmetric log, undone
        u = (px - pad) / span * 2 * lim - lim
        return math.copysign(MAP_C * (10 ** abs(u) - 1), u)

    circles = re.findall(r'<circle cx="([\d.]+)" cy="([\d.]+)" r="5" fill="(#[0-9a-f]+)"', svg)
    assert len(circles) == 5
    colours = {
        "#d62728": "sum",
        "#9467bd": "difference",
        "#8c564b": "independent",
        "#2ca02c": "coupled",
        "#7f7f7f": "robot",
    }
    for cx, cy, col in circles:
        case = colours[col]
        st = design(case).structure
        i1, i2 = inverse(float(cx)), inverse(size - float(cy))
        for got, want in ((i1, st.I1), (i2, st.I2)):
            # 0.05 px of rounding in the SVG, in the map's log units
            tol = 0.06 / span * 2 * lim * math.log(10) * (abs(want) + MAP_C)
            assert got == pytest.approx(want, abs=tol), (
                f"{case}: ({i1}, {i2}) drawn, ({st.I1}, {st.I2}) designed"
            )
    labels = re.findall(
        r'<text x="([\d.]+)" y="([\d.]+)" text-anchor="(\w+)" fill="#[0-9a-f]+">(\w+)</text>', svg
    )
    boxes = []
    for x, y, anchor, name in labels:
        w = len(name) * 0.6 * font
        x0 = float(x) - (w if anchor == "end" else w / 2 if anchor == "middle" else 0)
        boxes.append((x0, float(y) - font, x0 + w, float(y) + 2))
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            assert not (a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]), (
                f"labels overlap: {labels}"
            )
    assert re.search(r'<circle [^>]*r="9"', svg), "the running controller's ring"


def test_the_gain_map_keeps_its_range_whatever_the_weights():
    s = LabSession("map")
    before = re.findall(r"<text[^>]*>([^<]*)</text>", gain_map_svg(s.gain_map()))
    s.set_weights(Q=[1, 1, 1e4, 1e4])
    after = re.findall(r"<text[^>]*>([^<]*)</text>", gain_map_svg(s.gain_map()))
    ticks = [t for t in before if t in ("10³", "1", "0", "−1", "−10³")]
    assert ticks and ticks == [t for t in after if t in ("10³", "1", "0", "−1", "−10³")]


# -- the Gains readout ---------------------------------------------------------------------------


@pytest.mark.parametrize("case", ["coupled", "sum", "difference", "robot"])
def test_modes_are_the_poles_in_continuous_time_as_python_control_converts_them(case):
    s = LabSession("g", case=case)
    A, B = plant(s.params.balance, 2)
    ms = gains.modes(s.design, A, B, s.params.balance.ts)
    sys = control.ss(A - B @ s.design.K, np.zeros((4, 1)), np.eye(4), 0, dt=s.params.balance.ts)
    with np.errstate(invalid="ignore", divide="ignore"):  # a hidden mode at z = 1 has wn = 0
        wn, zeta, poles = control.damp(sys, doprint=False)
    want = sorted(np.log(poles.astype(complex)) / s.params.balance.ts, key=lambda v: (v.real, v.imag))
    got = sorted((m.s for m in ms), key=lambda v: (v.real, v.imag))
    assert np.allclose(got, want, atol=1e-6)
    for m in ms:  # python-control's natural frequency and damping of the same poles
        k = int(np.argmin(np.abs(poles - m.z)))
        assert abs(m.s) == pytest.approx(wn[k], rel=1e-6, abs=1e-9)
        if abs(m.s) > 1e-9:
            assert -m.s.real / abs(m.s) == pytest.approx(zeta[k], abs=1e-6)
        assert m.tau == (math.inf if m.s.real == 0 else pytest.approx(-1 / m.s.real))


def test_hidden_modes_are_case_1s_difference_and_case_2s_sum():
    for case, combo in (("sum", "a_left − a_right"), ("difference", "a_left + a_right")):
        s = LabSession("h", case=case)
        A, B = plant(s.params.balance, 2)
        ms = gains.modes(s.design, A, B, s.params.balance.ts)
        hidden = [m for m in ms if m.hidden]
        assert len(hidden) == 1 and hidden[0].z == pytest.approx(1.0, abs=1e-12)
        assert combo in gains.hidden_sentence(s.design, A, B)
        svg = gains.pole_plot_svg(ms)
        assert svg.count('stroke-dasharray="3 2"') == 1, "one hollow ring for the hidden mode"
    s = LabSession("h")
    assert gains.hidden_sentence(s.design, *plant(s.params.balance, 2)) is None


def test_a_nearly_free_integrator_warns_of_its_slow_mode():
    """A pure integrator with weight q and input cost r has the LQR pole -sqrt(q / r): with
    Q on a2 = 1e-6 its time constant is ~1000 s, far beyond 30 s."""
    s = LabSession("w")
    d = s.set_weights(Q=[1, 1, 1, 1e-6])
    A, B = plant(s.params.balance, 2)
    warn = gains.warnings(d, A, B, s.params.balance.ts)
    slow = [w for w in warn if w.startswith("**Slow mode**")]
    assert len(slow) == 1, warn
    tau = float(re.search(r"time constant ([\d.e+]+) s", slow[0]).group(1))
    assert tau == pytest.approx(1 / math.sqrt(1e-6), rel=0.05)
    assert not [w for w in gains.warnings(s.set_weights(Q=[1, 1, 1, 1]), A, B, 0.001) if "Slow" in w]


def test_an_asymmetric_k_warns_and_shows_both_rows():
    s = LabSession("a")
    d = s.set_weights(Q=[1, 1, 1e6, 1], R=[1e-6, 1])
    A, B = plant(s.params.balance, 2)
    assert any("not symmetric" in w for w in gains.warnings(d, A, B, 0.001))
    rows = gains.rows_markdown(d).splitlines()[2:]
    for i, row in enumerate(rows):
        cells = [float(c) for c in row.split("|")[2:6]]
        own, other = d.K[i, 2 + i], d.K[i, 3 - i]
        assert cells == pytest.approx([d.K[i, 0], d.K[i, 1], own, other], rel=1e-3)
    assert abs(d.K[0, 0] - d.K[1, 0]) > 100, "the two ankles' P differ by two orders"


def test_the_gain_range_matches_python_controls_gain_margin_of_the_loop_broken_at_an_ankle():
    """Case 4's loop broken at the left ankle (the right one closed): python-control's gain
    margin (its frequency-grid method here, so a few per cent) is the lowest factor that keeps
    it stable; the eigenvalue scan must agree, and the loop's poles must cross there."""
    s = LabSession("m")
    p = BalanceParams()
    A, B = plant(p, 2)
    K = s.design.K
    sys = control.ss(A - B[:, [1]] @ K[[1], :], B[:, [0]], K[[0], :], 0, dt=p.ts)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm = control.stability_margins(sys)[0]
    ranges = gains.gain_range(s.design, A, B)
    assert ranges[0][0] == pytest.approx(gm, rel=0.1), (ranges, gm)
    assert ranges[0] == ranges[1], "Eq. 5's symmetry: both ankles the same"
    lo, hi = ranges[0]
    for k, stable in ((lo * 0.98, False), (lo * 1.02, True), (hi * 0.99, True), (hi * 1.01, False)):
        Kk = K.copy()
        Kk[0] *= k
        z = np.linalg.eigvals(A - B @ Kk)
        assert (np.abs(z).max() < 1) == stable, f"k = {k}: max |z| = {np.abs(z).max()}"
    assert gains.gain_range(LabSession("i", case="independent").design, A, B) == [None, None], (
        "unstable as it is"
    )
