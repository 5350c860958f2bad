"""``footlab reproduce``: the report the server makes in the background, and each claim's
numbers checked against a computation that does not share the claim's code.

The one full run (about half a minute of CPU) is made once per module, the way a visitor
makes it: a real server (uvicorn, real HTTP) answers the first GET /api/reproduce with 202
and starts ``footlab reproduce --out <report dir>`` in a child process; meanwhile other
routes are timed; the claims below read the results.json it wrote. References are closed
forms, scipy's Riccati solvers, the 40-digit mpmath reference and plain step-by-step loops,
never a number copied from footlab's output, and not the claim's own threshold on the
claim's own number.
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import threading
import time
import warnings
from concurrent.futures import ThreadPoolExecutor

import httpx
import numpy as np
import pytest
import scipy.linalg as sla
from live_server import live_server
from mp_reference import dlqr_mp

from footlab.reproduce import FIGURES, FILES, RESULTS
from footlab.reproduce.claim import DIFFERS, ILL_POSED, REPRODUCED, Claim
from footlab.reproduce.sec3_cases import claim_eq9_gains
from footlab.server import reproduction
from footlab.server.app import create_app
from footlab.server.labcluster import LabConfig
from footlab.sim.biped import BipedParams
from footlab.sim.design import K_PAPER, K_ROBOT, design
from footlab.sim.params import BalanceParams

with warnings.catch_warnings():
    # Starlette asks for httpx2 at import; the test extras pin httpx, which still works.
    warnings.filterwarnings("ignore", "Using `httpx` with `starlette.testclient`")
    from fastapi.testclient import TestClient

P = BalanceParams()
MGL = P.ml * P.g
W2 = MGL / P.inertia  # (m g l / I), 1/s^2
F = P.foot_load()  # N per foot, point-mass reading
D_R = -0.5  # the paper's right-ankle offset, N m
REPORT_TIMEOUT = 300.0  # s: the whole report on a loaded 2-core machine


def dlqr(A, B, Q, R) -> np.ndarray:
    """u = -K x by scipy's Riccati solver (QZ), independent of footlab's doubling."""
    X = sla.solve_discrete_are(A, B, Q, R)
    return np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)


def pendulum(n_int: int, b: float = P.ts / P.inertia) -> np.ndarray:
    """Eq. 3's A with ``n_int`` integrators."""
    A = np.eye(2 + n_int)
    A[0, 1], A[1, 0] = P.ts, W2 * P.ts
    return A


def eq4_B(row2: float) -> np.ndarray:
    return np.array([[0, 0], [row2, row2], [P.ts, 0], [0, P.ts]])


# -- the report, made by a server in the background -------------------------------------------


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduction")
    old = os.environ.get("FOOTLAB_REPORT_DIR")
    os.environ["FOOTLAB_REPORT_DIR"] = str(out)
    try:
        with live_server(create_app(lab=LabConfig(enabled=False))) as url, httpx.Client(base_url=url) as http:
            t0 = time.monotonic()
            first = http.get("/api/reproduce", timeout=10)
            first_s = time.monotonic() - t0
            page = http.get("/reproduction/", timeout=10)
            # While the child computes: other routes, hammered from 8 threads.
            timings: dict[str, list[float]] = {"/healthz": [], "/api/cases": [], "/reproduction/": []}
            done = threading.Event()

            def hammer(path: str) -> None:
                with httpx.Client(base_url=url) as c:
                    while not done.is_set():
                        s = time.monotonic()
                        c.get(path, timeout=30).raise_for_status()
                        timings[path].append(time.monotonic() - s)
                        time.sleep(0.02)

            with ThreadPoolExecutor(8) as pool:
                futures = [pool.submit(hammer, p) for p in (*timings, *timings, "/healthz", "/healthz")]
                polls = []
                while time.monotonic() - t0 < REPORT_TIMEOUT:
                    s = time.monotonic()
                    r = http.get("/api/reproduce", timeout=10)
                    polls.append((r.status_code, time.monotonic() - s))
                    if r.status_code != 202:
                        break
                    time.sleep(1.0)
                compute_s = time.monotonic() - t0
                done.set()
                for f in futures:
                    f.result()
            final = http.get("/api/reproduce", timeout=10)
            page_done = http.get("/reproduction/", timeout=10)
        yield {
            "out": out,
            "first": first,
            "first_s": first_s,
            "page": page,
            "polls": polls,
            "timings": timings,
            "compute_s": compute_s,
            "final": final,
            "page_done": page_done,
        }
    finally:
        if old is None:
            os.environ.pop("FOOTLAB_REPORT_DIR", None)
        else:
            os.environ["FOOTLAB_REPORT_DIR"] = old


@pytest.fixture(scope="module")
def results(served):
    assert served["final"].status_code == 200, served["final"].text[:500]
    return json.loads((served["out"] / RESULTS).read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def claim(results):
    by_id = {c["id"]: Claim.from_dict(c) for c in results["claims"]}
    return by_id.__getitem__


def test_the_first_request_starts_it_and_is_answered_at_once_202_then_200(served, results):
    first = served["first"]
    assert first.status_code == 202, first.text
    assert served["first_s"] < 5, f"the first GET /api/reproduce took {served['first_s']:.1f} s"
    assert int(first.headers["retry-after"]) > 0
    body = first.json()
    assert body["status"] == "computing" and "footlab reproduce" in body["detail"]
    assert body["report"] == "/reproduction/"
    codes = [c for c, _ in served["polls"]]
    assert set(codes[:-1]) <= {202} and codes[-1] == 200, codes
    assert served["final"].json() == results, "GET /api/reproduce is results.json"


def test_while_it_runs_every_other_route_answers_promptly(served):
    # The stall this replaces: /healthz waited for the whole computation while the first
    # /api/reproduce ran it on a request thread. A route that waits for it takes about as
    # long as the computation; one that does not, a small part of it, however loaded the
    # machine (the suite runs three processes beside the browser; in one CI run a /healthz
    # took 2.5 s). benchmarks/reproduce.py measures the latencies.
    compute = served["compute_s"]
    assert compute > 5, "the report must take long enough for the timing to mean something"
    bound = max(2.0, compute / 4)
    for path, ts in served["timings"].items():
        assert len(ts) > 10, f"{path} was asked only {len(ts)} times during the computation"
        assert max(ts) < bound, f"{path} took {max(ts):.2f} s of the report's {compute:.0f} s"
    assert max(t for _, t in served["polls"]) < bound


def test_a_fresh_server_serves_a_page_saying_the_report_is_being_made(served):
    page = served["page"]
    assert page.status_code == 202 and "text/html" in page.headers["content-type"]
    assert "The report is being made" in page.text and 'http-equiv="refresh"' in page.text
    done = served["page_done"]
    assert done.status_code == 200 and "footlab reproduce" in done.text and "being made" not in done.text


def test_the_cli_child_writes_every_file_and_nothing_else(served):
    out = served["out"]
    for name in FILES:
        f = out / name
        assert f.is_file() and f.stat().st_size > 1000, f"{name} missing or empty"
    for name in FIGURES:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", f"{name} is not a PNG"
    left = {p.name for p in out.iterdir()} - set(FILES)
    assert left <= {reproduction.LOCK, reproduction.LOG}, f"temporary or stray files left behind: {left}"
    assert not (out / "MUJOCO_LOG.TXT").exists()


def test_html_is_self_contained_and_rendered_by_a_markdown_parser(served, results):
    page = (served["out"] / "report.html").read_text(encoding="utf-8")
    assert page.count('src="data:image/png;base64,') == 4, "the four figures are embedded"
    refs = re.findall(r'(?:src|href)="([^"]*)"', page)
    outside = [r for r in refs if not (r.startswith("data:") or r.startswith("#"))]
    assert not outside, f"the page refers to files or hosts outside itself: {outside}"
    assert "<script" not in page
    for c in results["claims"]:  # every summary link has its target
        assert f'href="#{c["id"]}"' in page and f'<h3 id="{c["id"]}">' in page
    assert "<table>" in page and "<strong>" in page and "**" not in page, "markdown left unrendered"


def test_results_json_holds_every_number_of_the_report(served, results):
    md = (served["out"] / "report.md").read_text(encoding="utf-8")
    for c in results["claims"]:
        assert f"### {c['id']}" in md and f"Verdict: {c['verdict']}" in md
        for n in c["numbers"]:
            assert n["name"].replace("|", "\\|") in md, f"{c['id']}: {n['name']} is not in report.md"
    counts = results["verdict_counts"]
    assert sum(counts.values()) == len(results["claims"])
    assert counts == {v: sum(c["verdict"] == v for c in results["claims"]) for v in counts}
    assert set(results["robustness"]["max_offset"]) == set(results["robustness"]["cases"])


def test_the_report_directory_serves_the_report_files_only(served, monkeypatch):
    monkeypatch.setenv("FOOTLAB_REPORT_DIR", str(served["out"]))
    with TestClient(create_app(lab=LabConfig(enabled=False))) as client:
        assert client.get("/reproduction/results.json").json()["claims"][0]["id"] == "eq4_input_row"
        assert client.get("/reproduction/fig2.png").headers["content-type"] == "image/png"
        assert client.get("/reproduction").status_code == 200  # redirected to /reproduction/
        for bad in (
            "/reproduction/../pyproject.toml",
            "/reproduction/%2e%2e/%2e%2e/etc/passwd",
            "/reproduction/nope.png",
            f"/reproduction/{reproduction.LOCK}",
            f"/reproduction/{reproduction.LOG}",
        ):
            assert client.get(bad).status_code == 404, bad


# -- starting it: at most once, across threads and processes -----------------------------------

# A stand-in for `footlab reproduce`: counts its starts, takes a while, writes results.json.
STAND_IN = (
    "import sys, time, pathlib; out = pathlib.Path(sys.argv[1]); "
    "open(out / 'starts', 'a').write('1\\n'); time.sleep(float(sys.argv[2])); "
    "(out / 'results.json').write_text('{}') if sys.argv[3] == '0' else print('boom'); sys.exit(int(sys.argv[3]))"
)


def stand_in(out, seconds=1.5, code=0) -> list[str]:
    return [sys.executable, "-c", STAND_IN, str(out), str(seconds), str(code)]


def wait_until(pred, timeout=30.0) -> None:
    end = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.05)


def test_concurrent_starts_from_threads_and_another_process_compute_once(tmp_path):
    cmd = stand_in(tmp_path, seconds=2.0)
    # Another server process: imported and waiting, it starts when told, with the threads.
    other = (
        "import sys, pathlib; from footlab.server.reproduction import start; print('ready', flush=True); "
        f"sys.stdin.readline(); print(start(pathlib.Path({str(tmp_path)!r}), {cmd!r}))"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", other], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout.readline().strip() == "ready"
    barrier = threading.Barrier(9)

    def go() -> bool:
        barrier.wait()
        return reproduction.start(tmp_path, cmd)

    with ThreadPoolExecutor(9) as pool:
        proc.stdin.write("go\n")
        proc.stdin.flush()
        started = list(pool.map(lambda _: go(), range(9)))
    started.append(proc.communicate(timeout=60)[0].strip() == "True")
    assert sum(started) == 1, f"{sum(started)} of 10 concurrent starts started a computation"
    assert reproduction.state(tmp_path, start_if_missing=False).kind == "running"
    wait_until(lambda: (tmp_path / RESULTS).exists() and not reproduction.running(tmp_path))
    assert (tmp_path / "starts").read_text().splitlines() == ["1"], "computed more than once"
    assert reproduction.state(tmp_path).kind == "ready" and not reproduction.start(tmp_path, cmd)


def test_a_failed_computation_is_reported_and_not_restarted_at_once(tmp_path, monkeypatch):
    assert reproduction.start(tmp_path, stand_in(tmp_path, seconds=0.1, code=3))
    wait_until(lambda: (tmp_path / reproduction.FAILED).exists())
    st = reproduction.state(tmp_path)
    assert st.kind == "failed" and "exit code 3" in st.detail and "boom" in st.detail, st.detail
    assert (tmp_path / "starts").read_text().splitlines() == ["1"], "a failure must not be retried at once"
    monkeypatch.setenv("FOOTLAB_REPORT_DIR", str(tmp_path))
    with TestClient(create_app(lab=LabConfig(enabled=False))) as client:
        r = client.get("/api/reproduce")
        assert r.status_code == 503 and "exit code 3" in r.json()["detail"]
        page = client.get("/reproduction/")
        assert page.status_code == 503 and "cannot be made" in page.text


def test_an_unwritable_report_directory_is_a_clear_503(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    monkeypatch.setenv("FOOTLAB_REPORT_DIR", str(blocker / "reports"))
    with TestClient(create_app(lab=LabConfig(enabled=False))) as client:
        r = client.get("/api/reproduce")
        assert r.status_code == 503 and "cannot be written" in r.json()["detail"]
        assert "FOOTLAB_REPORT_DIR" in r.json()["detail"]
        assert client.get("/healthz").status_code == 200


def test_the_202_is_in_the_openapi_document():
    with TestClient(create_app(lab=LabConfig(enabled=False))) as client:
        op = client.get("/openapi.json").json()["paths"]["/api/reproduce"]["get"]
    assert {"200", "202", "503"} <= set(op["responses"])
    assert "ReportRunning" in json.dumps(op["responses"]["202"])


# -- Sec. II: Eqs. 4-8 ------------------------------------------------------------------------


def test_eq4_as_printed_is_ill_posed_and_ts_over_I_reproduces_eq9(claim):
    c = claim("eq4_input_row")
    for reading, row2 in (("ts/l (as printed)", P.ts / P.length), ("ts/I", P.ts / P.inertia)):
        K = dlqr(pendulum(2), eq4_B(row2), np.eye(4), np.eye(2))
        assert c.number(f"P with B row 2 = {reading}") == pytest.approx(K[0, 0], rel=1e-6), reading
    assert round(c.number("P with B row 2 = ts/l (as printed)")) != 468
    assert round(c.number("P with B row 2 = ts/I")) == 468  # Eq. 9's printed P
    assert c.verdict == ILL_POSED and c.reading_verdict == REPRODUCED


def test_eq5_symmetry_and_signs_against_the_40_digit_reference(claim):
    c = claim("eq5_structure")
    A, B = pendulum(2), eq4_B(P.ts / P.inertia)
    K = dlqr_mp(A, B, np.eye(4), np.eye(2), dlqr(A, B, np.eye(4), np.eye(2)))
    swap = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]])
    np.testing.assert_allclose(K[1], K[0] @ swap, rtol=1e-12, atol=1e-14)  # Eq. 5's mirror rows
    assert c.number("I1") == pytest.approx(K[0, 2], rel=1e-8)
    assert c.number("I2") == pytest.approx(K[0, 3], rel=1e-8)
    assert c.number("I2") < 0 < c.number("I1") and c.verdict == REPRODUCED


def test_i1_much_less_than_i2_and_the_sampling_asymptote(claim, results):
    c = claim("i1_much_less_than_i2")
    omega = math.sqrt(W2)
    assert c.number("|I2|/|I1| at Table I's ts = 1 ms") == pytest.approx(2 / (omega * P.ts), rel=0.02)
    assert abs(c.number("continuous-time LQR (scipy): I1")) < 1e-9, "continuous time: I1 = 0"
    assert c.number("continuous-time LQR (scipy): I2") == pytest.approx(-1.0, abs=1e-9)
    # The ratio falls with the time step, so its minimum over ts <= 10 ms is at 10 ms: scipy there.
    ts = 0.01
    A = pendulum(2)
    A[0, 1], A[1, 0] = ts, W2 * ts
    B = np.array([[0, 0], [ts / P.inertia] * 2, [ts, 0], [0, ts]])
    K = dlqr(A, B, np.eye(4), np.eye(2))
    assert c.number("min |I2|/|I1| over 0.1 ms <= ts <= 10 ms") == pytest.approx(
        abs(K[0, 3] / K[0, 2]), rel=1e-4
    )
    sw = {k: np.array(v) for k, v in results["sweep"].items() if isinstance(v, list)}
    assert np.all(np.diff(sw["ratio_ts"]) < 0), "coarser sampling, weaker cross coupling"
    assert sw["ratio_qr"].min() > 0.99 * sw["ratio_qr"].max(), "the size of the weights does not matter"
    assert max(sw["ratio_rho"][0], sw["ratio_rho"][-1]) < 2, (
        "unequal sum/difference weights break |I1| << |I2|"
    )


def test_eq6_eq7_hold_on_a_plain_closed_loop_iteration(claim):
    c = claim("eq6_eq7")
    K = dlqr(pendulum(2), eq4_B(P.ts / P.inertia), np.eye(4), np.eye(2))
    K[1] = K[0, [0, 1, 3, 2]]  # Eq. 5's mirror rows exactly (scipy's hold them to rounding)
    I1, I2 = K[0, 2], K[0, 3]
    M = pendulum(2) - eq4_B(P.ts / P.inertia) @ K
    x = np.array([0.01, -0.02, 0.3, -0.2])
    for _ in range(500):  # x_{k+1} = (A - B K) x_k, one step at a time
        x1 = M @ x
        d0, d1 = x[2] - x[3], x1[2] - x1[3]
        assert d1 == pytest.approx(d0 * (1 + P.ts * (I2 - I1)), rel=1e-9), "Eq. 6"
        u = -K @ x
        assert u[0] - u[1] == pytest.approx(d0 * (I2 - I1), rel=1e-9), "Eq. 7"
        x = x1
    assert c.number("ts (I2 - I1) of Eq. 9's design") == pytest.approx(P.ts * (I2 - I1), rel=1e-5)
    assert c.number("Eq. 6 residual per step with offsets (0, -0.5) N m") == pytest.approx(P.ts * 0.5)
    assert c.verdict == REPRODUCED


def _sum_mode(P_, D, I1, I2) -> np.ndarray:
    """Poles of Eq. 5's K without the difference mode 1 + ts(I2 - I1), from the 4 x 4 loop."""
    K = np.array([[P_, D, I1, I2], [P_, D, I2, I1]])
    z = np.linalg.eigvals(pendulum(2) - eq4_B(P.ts / P.inertia) @ K)
    return np.delete(z, np.argmin(np.abs(z - (1 + P.ts * (I2 - I1)))))


def test_eq8_the_sum_mode_is_the_single_actuator_loop_and_a_positive_gain_is_unstable(claim):
    c = claim("eq8_single_actuator")
    got, closed = c.number("det(I - A_u + B_u K_u) at k_i = +0.5, computed"), -W2 * P.ts**3 * 0.5
    assert got == pytest.approx(closed, rel=1e-6) and got < 0
    K = design("coupled").K
    P_, D, I1, I2 = K[0]
    # K_u = 2(P, D, I1 + I2) on one actuator whose integrator steps ts/2 per N m (a = a1 = a2)
    Au = pendulum(1)
    Bu = np.array([[0.0], [P.ts / P.inertia], [P.ts / 2]])
    single = np.linalg.eigvals(Au - Bu @ np.array([[2 * P_, 2 * D, 2 * (I1 + I2)]]))
    np.testing.assert_allclose(np.sort_complex(single), np.sort_complex(_sum_mode(P_, D, I1, I2)), atol=1e-9)
    assert c.number("pole mismatch: K_u = 2(P, D, I1+I2) on per-ankle integrator a = a1 = a2") < 1e-9
    for name, (j1, j2) in {
        "largest |pole| of Eq. 9 with I2 -> +|I2| (I1 + I2 > 0)": (I1, abs(I2)),
        "largest |pole| of Eq. 9 with I1 and I2 swapped (I2 - I1 > 0)": (I2, I1),
    }.items():
        Kf = np.array([[P_, D, j1, j2], [P_, D, j2, j1]])
        rad = np.abs(np.linalg.eigvals(pendulum(2) - eq4_B(P.ts / P.inertia) @ Kf)).max()
        assert rad > 1 and c.number(name) == pytest.approx(rad, rel=1e-12), name
    assert c.verdict == REPRODUCED


def test_eq8_printed_step_fails_with_a_counterexample(claim):
    c = claim("eq8_printed_step")
    K = design("coupled").K
    rad = np.abs(_sum_mode(K[0, 0], K[0, 1], -1.0, 0.5)).max()
    assert rad < 1, "I1 = -1, I2 = 0.5: the a1 = a2 behaviour is stable"
    assert c.number("its largest |pole| on a1 = a2 (sum mode)") == pytest.approx(rad, rel=1e-9)
    assert c.verdict == DIFFERS


def test_eq8_conclusion_on_the_grid_by_factoring_the_characteristic_polynomial(claim):
    # Eq. 6 and Eq. 8 factor the loop: the difference mode 1 + ts(I2 - I1) times the cubic of
    # the single-actuator loop in I1 + I2. Stability from those roots, not from eig(A - B K).
    c = claim("eq8_conclusion")
    K = design("coupled").K
    P_, D = K[0, 0], K[0, 1]
    g = np.linspace(-3, 3, 121)
    Au, Bu = pendulum(1), np.array([[0.0], [P.ts / P.inertia], [P.ts / 2]])
    stable, nonneg, viol = 0, 0, 0
    for j1 in g:
        for j2 in g:
            cubic = np.poly(Au - Bu @ np.array([[2 * P_, 2 * D, 2 * (j1 + j2)]]))
            r = max(abs(1 + P.ts * (j2 - j1)), np.abs(np.roots(cubic)).max())
            if r < 1 - 1e-9:
                stable += 1
                nonneg += j2 >= 0
                viol += not j2 < -abs(j1)
    assert stable > 0 and nonneg == 0 and viol == 0
    assert c.number("stable (I1, I2) grid points") == stable
    assert c.number("stable points with I2 >= 0") == 0 and c.verdict == REPRODUCED


# -- Sec. III: the four cases and Eq. 9 ----------------------------------------------------------


def test_eq9_against_the_40_digit_reference_and_the_printed_digits(claim):
    c = claim("eq9_gains")
    A, B = pendulum(2), eq4_B(P.ts / P.inertia)
    K_ref = dlqr_mp(A, B, np.eye(4), np.eye(2), dlqr(A, B, np.eye(4), np.eye(2)))
    np.testing.assert_allclose(np.array(c.number("K (footlab)")), K_ref, rtol=1e-8)
    # The reference itself rounds to Eq. 9's printed digits (half a unit of the last one).
    assert np.all(np.abs(K_ref - K_PAPER) <= [0.5, 0.5, 0.0005, 0.0005])
    assert c.verdict == REPRODUCED


def test_a_verdict_follows_the_numbers_not_a_fixed_string():
    # At ts = 2 ms the same design no longer prints as Eq. 9: its I1 is 0.0028, not 0.001.
    c = claim_eq9_gains(BalanceParams(ts=0.002))
    err, half = (
        np.array(c.number("|K - K_paper|")),
        np.array(c.number("printed rounding (half a last digit)")),
    )
    assert c.verdict == DIFFERS and np.any(err > half)


def test_case1_and_case2_against_closed_forms(claim):
    c1 = claim("case1_sum")
    assert c1.number("final CoP_left - CoP_right") == pytest.approx(D_R / F * 1e3, rel=1e-3)
    assert c1.verdict == REPRODUCED
    # Case 2's proportional gain by scipy on its own plant (one integrator of τL - τR):
    # at equilibrium m g l θ + τL + τR = 0 with τL + τR = -2 P θ + d_R.
    B2 = np.array([[0, 0], [P.ts / P.inertia] * 2, [P.ts, -P.ts]])
    P2 = dlqr(pendulum(1), B2, np.eye(3), np.eye(2))[0, 0]
    theta = D_R / (2 * P2 - MGL)
    c2 = claim("case2_difference")
    assert c2.number("final theta") == pytest.approx(theta, rel=1e-3)
    assert c2.number("final joint CoP") == pytest.approx(P.length * theta * 1e3, rel=1e-3)
    assert c2.verdict == REPRODUCED


def test_case3_growth_and_edge_time_against_scipy_and_a_plain_step_loop(claim):
    # Half a body (m l / 2, I / 2), one actuator and one integrator, designed by scipy, one
    # copy per ankle on its own integrator.
    Bh = np.array([[0.0], [P.ts / (P.inertia / 2)], [P.ts]])
    Ph, Dh, k = dlqr(pendulum(1), Bh, np.eye(3), np.eye(1))[0]
    K = np.array([[Ph, Dh, k, 0.0], [Ph, Dh, 0.0, k]])
    z = 1 - P.ts * k  # τL - τR grows as (d_L - d_R) z^n
    c3 = claim("case3_independent")
    assert c3.number("growth per step of tau_L - tau_R, measured 1-2 s") == pytest.approx(z, rel=1e-9)
    # The first step at which a CoP reaches its foot's edge, by x_{k+1} = (A - B K) x_k + B d.
    B = eq4_B(P.ts / P.inertia)
    M, c = pendulum(2) - B @ K, B @ np.array([0.0, D_R])
    x, n = np.zeros(4), 0
    while np.abs(-(-K @ x + [0.0, D_R]) / F).max() < P.foot_length / 2:
        x, n = M @ x + c, n + 1
    assert c3.number("first foot-edge event") == pytest.approx(n * P.ts, abs=1.5 * P.ts)
    # ~3.1 s (README): where τL - τR alone would reach F L, the summed torque being small.
    assert n * P.ts == pytest.approx(P.ts * math.log(F * P.foot_length / abs(D_R)) / math.log(z), abs=0.02)
    assert c3.number("first two edge events") == ["left toe_lift", "right heel_lift"]
    assert c3.verdict == REPRODUCED


def test_case4_cop_gap_against_a_plain_step_loop(claim):
    K = design("coupled").K
    M = pendulum(2) - eq4_B(P.ts / P.inertia) @ K
    c = eq4_B(P.ts / P.inertia) @ np.array([0.0, D_R])
    x = np.zeros(4)
    for _ in range(int(round(10.0 / P.ts))):
        x = M @ x + c
    tau = -K @ x + [0.0, D_R]
    gap = abs(tau[0] - tau[1]) / F  # m: CoP_i = -τ_i / F
    c4 = claim("case4_coupled")
    assert c4.number("final |CoP_left - CoP_right|") == pytest.approx(gap * 1e6, rel=1e-6)
    assert c4.number("final |CoP_left - CoP_right|") < 1.0, "µm"
    assert c4.verdict == REPRODUCED


def test_one_integrator_cannot_cancel_every_miscalibration(claim):
    c = claim("single_integrator")
    assert c.number("min over mixes of the uncancellable offset (worst of d = (0, -0.5), (-0.5, 0))") > 0.1
    # Closed forms at equilibrium, offset d = 0.5 N m on the right ankle: case 1 holds τ = ±d/2;
    # case 2 holds τL = τR = (m g l / (2P - m g l)) d / 2, P its proportional gain (scipy).
    assert c.number("case 1: largest steady ankle torque after 10 s") == pytest.approx(0.25, rel=1e-3)
    B2 = np.array([[0, 0], [P.ts / P.inertia] * 2, [P.ts, -P.ts]])
    P2 = dlqr(pendulum(1), B2, np.eye(3), np.eye(2))[0, 0]
    want = MGL / (2 * P2 - MGL) * 0.25
    assert c.number("case 2: largest steady ankle torque after 10 s") == pytest.approx(want, rel=1e-3)
    assert c.verdict == REPRODUCED


# -- Sec. IV: Eq. 10 -------------------------------------------------------------------------------


def test_eq10_is_unstable_on_the_nominal_model(claim):
    c = claim("eq10_nominal")
    rad = np.abs(np.linalg.eigvals(pendulum(2) - eq4_B(P.ts / P.inertia) @ K_ROBOT)).max()
    assert rad > 1 and c.number("largest |pole| of Eq. 10 on the nominal linear model") == pytest.approx(rad)
    assert c.verdict == DIFFERS
    # Routh-Hurwitz of the continuous sum loop I s^3 + (I k + 2D) s^2 + (2P - mgl) s - mgl k (k = I1 + I2):
    # stable iff (I k + 2D)(2P - mgl) > -I mgl k.
    k, Pg, I = 0.001 - 0.998, 468.0, P.inertia
    d_routh = (-I * MGL * k / (2 * Pg - MGL) - I * k) / 2
    assert c.number("smallest D stabilising Eq. 10's P, I1, I2 on the nominal model") == pytest.approx(
        d_routh, rel=0.02
    )
    assert math.isfinite(c.number("Eq. 10 on the MuJoCo biped: time of fall"))


# -- Sec. V ------------------------------------------------------------------------------------------


def test_eq11_ill_posed_and_not_cross_coupled_under_the_readings(claim):
    c = claim("eq11_minimum_phase")
    A, B = np.eye(3), np.array([[1.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    conserved = np.array([1.0, -1.0, -1.0])  # θ̇ - a1 - a2: no input moves it, and Q = I weights it
    assert np.allclose(conserved @ B, 0) and np.allclose(conserved @ A, conserved)
    assert c.number("stabilisable as printed") is False
    K = dlqr((1 - 1e-6) * A, B, np.eye(3), np.eye(2))  # reading (2), by scipy here
    assert c.number("|cross gain| / |own gain| = |K[0, a2]| / |K[0, a1]|") == pytest.approx(
        abs(K[0, 2]) / abs(K[0, 1]), rel=1e-4
    )
    assert abs(K[0, 2]) < abs(K[0, 1]), "the own gain is the larger: not cross-coupled"
    assert c.verdict == ILL_POSED and c.reading_verdict == DIFFERS


def test_eq12_13_signs_and_equalities_by_scipy(claim):
    # Eq. 12's plant with Eq. 4's scaling: integrators of the summed and the differenced torque.
    Ba = np.array([[0, 0], [P.ts / P.inertia] * 2, [P.ts, P.ts], [P.ts, -P.ts]])
    Ka = dlqr(pendulum(2), Ba, np.eye(4), np.eye(2))
    I1, I2 = Ka[0, 2], Ka[0, 3]
    assert Ka[1, 2] == pytest.approx(I1, rel=1e-6) and Ka[1, 3] == pytest.approx(-I2, rel=1e-6)  # Eq. 13
    f = claim("eq12_13_form")
    assert f.number("I1 (on the summed integrator)") == pytest.approx(I1, rel=1e-5)
    assert f.number("I2 (on the differenced integrator)") == pytest.approx(I2, rel=1e-5)
    assert I1 < 0 < I2 and f.verdict == DIFFERS, "Eq. 13 says I1 > 0"
    # The sum-only design (one actuator, R on the total torque) and the difference-only one.
    B_sum = np.array([[0.0], [P.ts / P.inertia], [P.ts]])
    k1 = dlqr(pendulum(1), B_sum, np.eye(3), np.eye(1))[0, 2]
    k1_half_r = dlqr(pendulum(1), B_sum, np.eye(3), 0.5 * np.eye(1))[0, 2]
    B_diff = np.array([[0, 0], [P.ts / P.inertia] * 2, [P.ts, -P.ts]])
    k2 = dlqr(pendulum(1), B_diff, np.eye(3), np.eye(2))[0, 2]
    e = claim("eq12_13_equalities")
    assert I2 == pytest.approx(k2, rel=1e-5), "I2 is the difference-only design's gain"
    assert abs(I1 - k1) / abs(k1) > 0.1, "I1 is not case 1's gain with R = 1 on the total torque"
    assert I1 == pytest.approx(k1_half_r / 2, rel=1e-5), "it is half case 1's gain with R = 1/2"
    assert e.verdict == DIFFERS and e.reading_verdict == REPRODUCED


def test_three_collinear_feet_by_scipy(claim):
    n = 5
    B = np.zeros((n, 3))
    B[1, :] = P.ts / P.inertia
    B[2:, :] = P.ts * np.eye(3)
    K = dlqr(pendulum(3), B, np.eye(n), np.eye(3))
    c = claim("three_feet")
    G = np.array(c.number("integral block of K (3 feet)"))
    np.testing.assert_allclose(G, K[:, 2:], rtol=1e-5, atol=1e-8)
    assert np.all(K[:, 2:][~np.eye(3, dtype=bool)] < 0), "every cross gain negative"
    assert np.abs(K[:, 2:][~np.eye(3, dtype=bool)]).min() > np.abs(np.diag(K[:, 2:])).max()
    assert c.number("continuous-time LQR (scipy) vs I1 = (N-2)/N, I2 = -2/N: max difference") < 1e-9
    assert c.verdict == REPRODUCED


# -- the MuJoCo biped ---------------------------------------------------------------------------------


def test_mediolateral_passive_stability(claim):
    c = claim("mediolateral")
    # Statics: a roll moment carried by vertical load transfer alone shifts ±M / w between the
    # feet; the rest goes to sideways CoP shifts within each 8 cm foot, so the share is <= 1.
    # (test_mujoco.py shoves the biped sideways itself.)
    assert (
        0.5 < c.number("share of the roll moment carried by vertical load transfer between the feet") <= 1.0
    )
    assert math.isfinite(c.number("no ankle torque, 1 mrad forward lean: falls at"))
    assert c.verdict == REPRODUCED


def test_robustness_is_bounded_by_the_feet(results):
    rb = results["robustness"]
    bp = BipedParams()
    load = (bp.body_mass / 2 + bp.foot_mass) * bp.balance.g
    # Case 1 holds τL - τR = d apart, τL + τR = 0: a CoP reaches its edge once d / 2 = load L / 2.
    step = (rb["offset_range"][1] - rb["offset_range"][0]) / 2 ** rb["iterations"]
    assert rb["max_offset"]["sum"] <= load * bp.foot_length + step
    assert rb["max_offset"]["coupled"] > rb["max_offset"]["independent"]
    assert all(not rb["scenarios"][c]["removed_support"] for c in rb["cases"]), (
        "one sagittal hinge tips sideways"
    )
    assert all(rb["scenarios"][c]["none"] for c in ("sum", "difference", "independent", "coupled"))
