"""``footlab reproduce``: each verdict follows from its numbers, and the report is complete.

The one full run (about 15 s) is made once per module, through the CLI; the API test then
reads the same cached computation.
"""

from __future__ import annotations

import json
import math
import re
import warnings

import numpy as np
import pytest

from footlab.server import report
from footlab.server.app import create_app
from footlab.server.cli import main
from footlab.sim import claims as C
from footlab.sim.biped import BipedParams
from footlab.sim.design import K_PAPER, design
from footlab.sim.params import BalanceParams

with warnings.catch_warnings():
    # Starlette asks for httpx2 at import; the test extras pin httpx, which still works.
    warnings.filterwarnings("ignore", "Using `httpx` with `starlette.testclient`")
    from fastapi.testclient import TestClient

P = BalanceParams()
MGL = P.ml * P.g


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    d = tmp_path_factory.mktemp("reproduction")
    assert main(["reproduce", "--out", str(d)]) == 0
    return d


@pytest.fixture(scope="module")
def rep(out):
    return report.cached()


@pytest.fixture(scope="module")
def claim(rep):
    by_id = {c.id: c for c in rep.claims}
    return by_id.__getitem__


# -- the files ---------------------------------------------------------------------------------


def test_cli_writes_every_file(out):
    for name in report.FILES:
        f = out / name
        assert f.is_file() and f.stat().st_size > 1000, f"{name} missing or empty"
    for name in ("fig2.png", "fig3.png", "sweep.png", "robustness.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", f"{name} is not a PNG"


def test_html_is_self_contained(out):
    page = (out / "report.html").read_text(encoding="utf-8")
    assert page.count('src="data:image/png;base64,') == 4, "the four figures are embedded"
    refs = re.findall(r'(?:src|href)="([^"]*)"', page)
    outside = [r for r in refs if not (r.startswith("data:") or r.startswith("#"))]
    assert not outside, f"the page refers to files or hosts outside itself: {outside}"
    assert "<script" not in page


def test_results_json_holds_every_number_of_the_report(out, rep):
    res = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert [c["id"] for c in res["claims"]] == [c.id for c in rep.claims]
    md = (out / "report.md").read_text(encoding="utf-8")
    for c, j in zip(rep.claims, res["claims"], strict=True):
        assert j["verdict"] == c.verdict
        assert [n["name"] for n in j["numbers"]] == [n.name for n in c.numbers]
        assert f"### {c.id}" in md and f"Verdict: {c.verdict}" in md
    assert sum(res["verdict_counts"].values()) == len(rep.claims)
    for case in C.ROBUST_CASES:
        assert res["robustness"]["max_offset"][case] == rep.robustness.max_offset[case]


# -- the verdicts, from their numbers ----------------------------------------------------------


def test_eq9_reproduced_within_printed_rounding(claim):
    c = claim("eq9_gains")
    err = np.array(c.number("|K - K_paper|"))
    half = np.array(c.number("printed rounding (half a last digit)"))
    assert np.all(err <= half) and c.verdict == C.REPRODUCED, f"|K - K_paper| = {err}"
    K = np.array(c.number("K (footlab)"))
    np.testing.assert_allclose(K, np.array(c.number("K (scipy solve_discrete_are)")), rtol=1e-5)
    np.testing.assert_array_equal(np.round(K[:, :2]), K_PAPER[:, :2])


def test_a_verdict_follows_the_numbers_not_a_fixed_string():
    # At ts = 2 ms the same design no longer prints as Eq. 9: its I1 is 0.0028, not 0.001.
    c = C.claim_eq9_gains(BalanceParams(ts=0.002))
    err, half = (
        np.array(c.number("|K - K_paper|")),
        np.array(c.number("printed rounding (half a last digit)")),
    )
    assert c.verdict == C.DIFFERS and np.any(err > half)


def test_eq4_as_printed_is_ill_posed_and_ts_over_I_reproduces_eq9(claim):
    c = claim("eq4_input_row")
    assert abs(c.number("P with B row 2 = ts/l (as printed)") - 468) > 400
    assert abs(c.number("P with B row 2 = ts/I") - 468) <= 0.5
    assert c.verdict == C.ILL_POSED and c.reading_verdict == C.REPRODUCED


def test_eq5_symmetry(claim):
    c = claim("eq5_structure")
    assert c.number("max mirror asymmetry / max|K| (Q = R = I)") < 1e-9
    assert c.number("I2") < 0 < c.number("I1") and c.verdict == C.REPRODUCED


def test_i1_much_less_than_i2_and_the_sampling_asymptote(claim, rep):
    c = claim("i1_much_less_than_i2")
    omega = math.sqrt(MGL / P.inertia)
    assert c.number("|I2|/|I1| at Table I's ts = 1 ms") == pytest.approx(2 / (omega * P.ts), rel=0.02)
    assert abs(c.number("continuous-time LQR (scipy): I1")) < 1e-9, "continuous time: I1 = 0"
    assert c.number("continuous-time LQR (scipy): I2") == pytest.approx(-1.0, abs=1e-9)
    assert c.number("min |I2|/|I1| over 0.1 ms <= ts <= 10 ms") >= C.MUCH_LESS
    assert c.verdict == C.REPRODUCED
    sw = rep.sweep
    assert np.all(np.diff(sw.ratio_ts) < 0), "coarser sampling, weaker cross coupling"
    assert sw.ratio_qr.min() > 0.99 * sw.ratio_qr.max(), "the size of the weights does not matter"
    assert max(sw.ratio_rho[0], sw.ratio_rho[-1]) < 2, "unequal sum/difference weights break |I1| << |I2|"


def test_eq6_eq7_are_identities(claim):
    c = claim("eq6_eq7")
    assert c.number("max residual of Eq. 6 / max|a1-a2| (closed loop, no offsets)") < 1e-9
    assert c.number("max residual of Eq. 7 / (max|a1-a2| |I2-I1|)") < 1e-9
    assert -2 < c.number("ts (I2 - I1) of Eq. 9's design") < 0 and c.verdict == C.REPRODUCED
    assert c.number("Eq. 6 residual per step with offsets (0, -0.5) N m") == pytest.approx(P.ts * 0.5)


def test_eq8_positive_integral_gain_is_unstable_for_any_P_and_D(claim):
    c = claim("eq8_single_actuator")
    got, closed = c.number("det(I - A_u + B_u K_u) at k_i = +0.5, computed"), -MGL / P.inertia * P.ts**3 * 0.5
    assert got == pytest.approx(closed, rel=1e-6) and got < 0
    assert c.number("largest |pole| of Eq. 9 with I2 -> +|I2| (I1 + I2 > 0)") > 1
    assert c.number("largest |pole| of Eq. 9 with I1 and I2 swapped (I2 - I1 > 0)") > 1
    assert c.number("pole mismatch: K_u = 2(P, D, I1+I2) on per-ankle integrator a = a1 = a2") < 1e-9
    assert c.number("pole mismatch: K_u = 2(P, D, I1+I2) on case 1's summed-torque integrator") > 1e-4
    assert c.verdict == C.REPRODUCED


def test_eq8_printed_step_fails_with_a_counterexample(claim):
    c = claim("eq8_printed_step")
    assert c.number("its largest |pole| on a1 = a2 (sum mode)") < 1, "I1 = -1, I2 = 0.5: sum mode stable"
    assert c.verdict == C.DIFFERS


def test_eq8_conclusion_on_the_grid(claim):
    c = claim("eq8_conclusion")
    assert c.number("stable (I1, I2) grid points") > 0
    assert c.number("stable points with I2 >= 0") == 0 and c.number("stable points violating I2 < -|I1|") == 0
    assert c.verdict == C.REPRODUCED


def test_four_cases_against_closed_forms(claim):
    F = P.foot_load()
    c1 = claim("case1_sum")
    assert c1.number("final CoP_left - CoP_right") == pytest.approx(-0.5 / F * 1e3, rel=1e-3)
    assert c1.verdict == C.REPRODUCED
    c2 = claim("case2_difference")
    assert c2.number("final theta") == pytest.approx(
        c2.number("closed form theta = (d_L + d_R) / (2P - m g l)"), rel=1e-3
    )
    assert c2.verdict == C.REPRODUCED
    c3 = claim("case3_independent")
    assert c3.number("growth per step of tau_L - tau_R, measured 1-2 s") > 1
    assert c3.number("first foot-edge event") == pytest.approx(3.10, abs=0.02)
    assert c3.verdict == C.REPRODUCED
    c4 = claim("case4_coupled")
    assert c4.number("final |CoP_left - CoP_right|") < 1.0, "µm"
    assert c4.verdict == C.REPRODUCED


def test_eq10_is_unstable_on_the_nominal_model(claim):
    c = claim("eq10_nominal")
    assert c.number("largest |pole| of Eq. 10 on the nominal linear model") > 1 and c.verdict == C.DIFFERS
    # Routh-Hurwitz of the continuous sum loop I s^3 + (I k + 2D) s^2 + (2P - mgl) s - mgl k (k = I1 + I2):
    # stable iff (I k + 2D)(2P - mgl) > -I mgl k.
    k, Pg, I = 0.001 - 0.998, 468.0, P.inertia
    d_routh = (-I * MGL * k / (2 * Pg - MGL) - I * k) / 2
    assert c.number("smallest D stabilising Eq. 10's P, I1, I2 on the nominal model") == pytest.approx(
        d_routh, rel=0.02
    )
    assert math.isfinite(c.number("Eq. 10 on the MuJoCo biped: time of fall"))


def test_eq11_ill_posed_and_not_cross_coupled_under_the_readings(claim):
    c = claim("eq11_minimum_phase")
    assert c.number("stabilisable as printed") is False and c.number(
        "scipy solve_discrete_are fails as printed"
    )
    assert c.number("max difference of the two readings") < 1e-5
    assert c.number("|cross gain| / |own gain| = |K[0, a2]| / |K[0, a1]|") < 1
    assert c.verdict == C.ILL_POSED and c.reading_verdict == C.DIFFERS


def test_eq12_13_signs_and_equalities(claim):
    f = claim("eq12_13_form")
    assert f.number("deviation from Eq. 13's form") < 1e-9
    assert f.number("I1 (on the summed integrator)") < 0 < f.number("I2 (on the differenced integrator)")
    assert f.verdict == C.DIFFERS, "Eq. 13 says I1 > 0"
    e = claim("eq12_13_equalities")
    assert e.number("I2 (alternate) vs case 2's integral gain: relative difference") < 1e-9
    assert e.number("I1 vs case 1's gain: relative difference") > 0.1
    assert e.number("I1 vs half case 1's gain designed with R = 1/2: relative difference") < 1e-9
    assert e.verdict == C.DIFFERS and e.reading_verdict == C.REPRODUCED


def test_mediolateral_passive_stability(claim):
    c = claim("mediolateral")
    assert c.number("roll stiffness of the stance") > 10 * MGL
    assert (
        0.5 < c.number("share of the roll moment carried by vertical load transfer between the feet") <= 1.0
    )
    assert c.number("60 N x 0.1 s sideways push: a foot lifts") and not c.number("... and it falls")
    assert c.verdict == C.REPRODUCED


def test_three_collinear_feet(claim):
    c = claim("three_feet")
    G = np.array(c.number("integral block of K (3 feet)"))
    assert np.all(G[~np.eye(3, dtype=bool)] < 0) and c.number("min |cross gain| / max |own gain|") > 1
    assert c.number("continuous-time LQR (scipy) vs I1 = (N-2)/N, I2 = -2/N: max difference") < 1e-9
    assert c.verdict == C.REPRODUCED


def test_robustness_is_bounded_by_the_feet(rep):
    rb = rep.robustness
    bp = BipedParams()
    load = (bp.body_mass / 2 + bp.foot_mass) * bp.balance.g
    # Case 1 holds τL - τR = d apart, τL + τR = 0: a CoP reaches its edge once d / 2 = load L / 2.
    step = (rb.offset_range[1] - rb.offset_range[0]) / 2**rb.iterations
    assert rb.max_offset["sum"] <= load * bp.foot_length + step
    assert rb.max_offset["coupled"] > rb.max_offset["independent"]
    assert all(not rb.scenarios[c]["removed_support"] for c in rb.cases), "one sagittal hinge tips sideways"
    assert all(rb.scenarios[c]["none"] for c in C.FOUR_CASES)


# -- the web ------------------------------------------------------------------------------------


def test_api_reproduce_and_the_report_directory(out, rep):
    client = TestClient(create_app())
    r = client.get("/api/reproduce")
    assert r.status_code == 200
    body = r.json()
    assert [c["verdict"] for c in body["claims"]] == [c.verdict for c in rep.claims]
    page = client.get("/reproduction/")
    assert page.status_code == 200 and "footlab reproduce" in page.text
    assert client.get("/reproduction/results.json").json()["claims"][0]["id"] == rep.claims[0].id
    for bad in (
        "/reproduction/../pyproject.toml",
        "/reproduction/%2e%2e/%2e%2e/etc/passwd",
        "/reproduction/nope.png",
    ):
        assert client.get(bad).status_code == 404, bad


def test_one_integrator_cannot_cancel_every_miscalibration(claim):
    c = claim("single_integrator")
    assert c.number("min over mixes of the uncancellable offset (worst of d = (0, -0.5), (-0.5, 0))") > 0.1
    # Closed forms at equilibrium, offset d = 0.5 N m on the right ankle: case 1 holds τ = ±d/2;
    # case 2 holds τL = τR = (m g l / (2P - m g l)) d / 2, P its proportional gain.
    assert c.number("case 1: largest steady ankle torque after 10 s") == pytest.approx(0.25, rel=1e-3)
    P2 = design("difference").K[0, 0]
    want = MGL / (2 * P2 - MGL) * 0.25
    assert c.number("case 2: largest steady ankle torque after 10 s") == pytest.approx(want, rel=1e-3)
    assert c.verdict == C.REPRODUCED


def test_no_report_directory_is_a_404(tmp_path, monkeypatch, rep):
    monkeypatch.setattr(report, "_LATEST", [])
    monkeypatch.setenv("FOOTLAB_REPORT_DIR", str(tmp_path / "none"))
    client = TestClient(create_app())
    assert client.get("/reproduction/").status_code == 404
    assert client.get("/reproduction/report.html").status_code == 404
