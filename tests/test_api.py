"""The REST API through the real app (TestClient): contract, paper values, bad input."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from footlab.server.app import MAX_BODY, create_app
from footlab.server.schemas import MAX_BATCH, MAX_POINTS, BatchOut, CasesOut, DesignOut, SimulateOut
from footlab.sim.design import ANY_FEET, CASES, K_PAPER, native, weight_shapes
from footlab.sim.linear_sim import MAX_STEPS
from footlab.sim.params import BalanceParams

with warnings.catch_warnings():
    # Starlette asks for httpx2 at import; the test extras pin httpx, which still works.
    warnings.filterwarnings("ignore", "Using `httpx` with `starlette.testclient`")
    from fastapi.testclient import TestClient


@pytest.fixture(scope="module")
def app():
    return create_app()


@pytest.fixture(scope="module")
def client(app):
    with TestClient(app) as c:  # runs the lifespan
        yield c


@pytest.fixture(autouse=True)
def _no_unexpected_errors(app):
    yield
    # Every input in this file is handled on purpose; none may reach the catch-all handler.
    assert app.state.unexpected_errors == 0


def strict_json(text: str):
    def refuse(name):
        raise AssertionError(f"non-JSON constant {name} in the response")

    return json.loads(text, parse_constant=refuse)


def post(client, url: str, body=None, *, raw: bytes | None = None):
    if raw is not None:
        return client.post(url, content=raw, headers={"content-type": "application/json"})
    return client.post(url, json=body)


# --- the contract -------------------------------------------------------------------------


def test_healthz(client):
    r = client.get("/healthz")
    assert r.status_code == 200 and r.json() == {"status": "ok"}


def test_cases_lists_every_case_with_its_native_problem(client):
    body = CasesOut.model_validate(client.get("/api/cases").json()).model_dump()
    assert [c["name"] for c in body["cases"]] == list(CASES)
    for c in body["cases"]:
        n, m = weight_shapes(c["name"])
        assert c["description"] == CASES[c["name"]] and "\n" not in c["description"]
        assert c["states"] == native(c["name"]).states
        assert (c["Q_shape"], c["R_shape"]) == ((n, n), (m, m))
        assert c["any_feet"] == (c["name"] in ANY_FEET)
    assert {"sum", "difference", "independent", "coupled", "alternate", "robot"} <= set(CASES)


def test_default_design_is_eq9(client):
    r = client.post("/api/design", json={})
    assert r.status_code == 200
    d = r.json()
    DesignOut.model_validate(d)  # the documented schema
    K = np.array(d["K"])
    # Eq. 9 prints 468, 185, 0.001, -0.998: compare at the digits the paper printed.
    printed = np.column_stack([K[:, 0].round(0), K[:, 1].round(0), K[:, 2:].round(3)])
    np.testing.assert_array_equal(printed, K_PAPER, err_msg=f"K = {K} does not round to Eq. 9")
    assert d["case"] == "coupled" and d["feet"] == 2
    assert d["states"] == ["theta", "theta_dot", "a_left", "a_right"]
    assert d["native"]["states"] == d["states"] and d["native"]["K"] == d["K"]
    assert d["native"]["Q"] == np.eye(4).tolist() and d["native"]["R"] == np.eye(2).tolist()
    assert d["params"] == BalanceParams().to_dict()
    s = d["structure"]
    assert s["P"] == pytest.approx(K[0, 0]) and s["D"] == pytest.approx(K[0, 1])
    assert s["I1"] == pytest.approx(K[0, 2]) and s["I2"] == pytest.approx(K[0, 3])
    # Each ankle listens ~790x more to the other ankle's integrator than to its own.
    assert s["cross_coupling"] == pytest.approx(abs(K[0, 3] / K[0, 2])) and s["cross_coupling"] > 500
    assert s["symmetric"] is True
    mags = np.hypot(*np.array(d["poles"]).T)
    assert len(d["poles"]) == 4 and d["hidden"] == [False] * 4
    assert s["stability_margin"] == pytest.approx(mags.max()) == pytest.approx(s["spectral_radius"])
    assert d["stable"] is True and s["stability_margin"] < 1


def test_design_cases_have_their_gain_structure(client):
    def design(**body):
        r = client.post("/api/design", json=body)
        assert r.status_code == 200, r.text
        return r.json()

    s = design(case="sum")
    assert s["native"]["states"] == ["theta", "theta_dot", "a_sum"] and len(s["native"]["K"]) == 1
    assert s["structure"]["I1"] == pytest.approx(s["structure"]["I2"])  # one gain spread over a_L + a_R
    # Case 1's a_left - a_right is seen by nothing: a hidden pole at z = 1.
    assert sum(s["hidden"]) == 1
    dif = design(case="difference")
    assert dif["structure"]["I1"] == pytest.approx(-dif["structure"]["I2"])
    ind = design(case="independent")
    assert ind["structure"]["I2"] == 0 and ind["structure"]["cross_coupling"] == 0
    assert ind["stable"] is False  # case 3's torque difference runs away
    alt = design(case="alternate")
    assert alt["native"]["states"] == ["theta", "theta_dot", "a_sum", "a_diff"]
    rob = design(case="robot")
    assert rob["K"] == [[468.0, 1.0, 0.001, -0.998], [468.0, 1.0, -0.998, 0.001]]  # Eq. 10
    assert rob["native"]["Q"] is None
    three = design(case="coupled", feet=3)
    assert np.shape(three["K"]) == (3, 5) and three["states"][2:] == ["a_1", "a_2", "a_3"]
    assert three["structure"]["symmetric"] is True


def test_diagonal_shortcut_equals_full_matrix(client):
    q = [1.0, 2.0, 3.0, 4.0]
    full = client.post("/api/design", json={"Q": np.diag(q).tolist(), "R": [[2, 0], [0, 2]]}).json()
    short = client.post("/api/design", json={"Q_diag": q, "R_diag": [2, 2]}).json()
    assert short == full


def test_params_change_the_design(client):
    d = client.post("/api/design", json={"params": {"ml": 40.0, "mass": 30.0, "foot_length": 0.2}}).json()
    assert d["params"]["ml"] == 40.0 and d["params"]["mass"] == 30.0 and d["params"]["foot_length"] == 0.2
    assert d["K"][0][0] != pytest.approx(K_PAPER[0, 0], abs=1)


def test_batch_keeps_order_and_isolates_bad_items(client):
    items = [
        {},
        {"Q": np.eye(3).tolist()},  # mis-sized for 'coupled'
        {"params": {"ml": "34.29"}},  # a string for a number
        {"case": "sum"},
        {"case": "nope"},
        {"Q": np.zeros((4, 4)).tolist()},  # not detectable
        {"params": {"g": 1e300}},  # numerically absurd
        {"case": "coupled", "feet": 3},
        {"Q": [[1e300] * 4] * 4},  # weighs a_left + a_right, never a_left - a_right; overflows
        {"case": "difference"},
    ]
    r = client.post("/api/design/batch", json={"items": items})
    assert r.status_code == 200
    BatchOut.model_validate(r.json())
    res = r.json()["results"]
    assert len(res) == len(items)
    assert res[0] == client.post("/api/design", json={}).json()
    assert "(4, 4)" in res[1]["error"] and "Q" in res[1]["error"]
    assert "params.ml" in res[2]["error"] and "valid number" in res[2]["error"]
    assert res[3]["case"] == "sum"
    assert "unknown case 'nope'" in res[4]["error"]
    assert "not detectable" in res[5]["error"]
    assert set(res[6]) == {"error"}
    assert res[7]["feet"] == 3
    # Q = c·11' puts no weight on a_left - a_right (Q·[0, 0, 1, -1] = 0), a mode of A at z = 1:
    # (A, Q) is not detectable, whatever c.
    assert res[8] == {
        "error": "case 'coupled': (A, Q) is not detectable: Q puts no weight on the mode at z = 1 "
        "(1·a_left -1·a_right), so nothing makes LQR stabilise it; give it weight in Q"
    }
    assert res[9] == client.post("/api/design", json={"case": "difference"}).json()


def test_batch_limit(client):
    r = client.post("/api/design/batch", json={"items": [{}] * MAX_BATCH})
    assert r.status_code == 200 and len(r.json()["results"]) == MAX_BATCH
    r = client.post("/api/design/batch", json={"items": [{}] * (MAX_BATCH + 1)})
    assert r.status_code == 413 and str(MAX_BATCH) in r.json()["detail"]
    assert client.post("/api/design/batch", json={"items": []}).json() == {"results": []}


def test_limits_are_documented(client):
    spec = client.get("/openapi.json").json()
    assert str(MAX_BATCH) in spec["paths"]["/api/design/batch"]["post"]["description"]
    assert str(MAX_POINTS) in spec["paths"]["/api/simulate"]["post"]["description"]
    assert (
        str(MAX_STEPS) in spec["info"]["description"] and str(MAX_BODY // 1024) in spec["info"]["description"]
    )
    assert client.get("/docs").status_code == 200


# --- simulation: Section III, Fig. 2 ----------------------------------------------------------


def simulate(client, **body):
    r = client.post("/api/simulate", json=body)
    assert r.status_code == 200, r.text
    return strict_json(r.text)


def test_simulate_contract(client):
    out = simulate(client, case="coupled", duration=2.0, offsets=[0.0, -0.5], x0=[0.01, 0.0], max_points=100)
    SimulateOut.model_validate(out)
    keys = {"theta", "tau_left", "tau_right", "cop_left", "cop_right", "cop_joint"}
    assert set(out["summary"]["final"]) >= keys
    keys.add("t")
    assert set(out["series"]) >= keys
    assert len({len(out["series"][k]) for k in keys}) == 1 and len(out["series"]["t"]) <= 100
    assert out["series"]["t"][0] == 0 and out["series"]["t"][-1] == pytest.approx(2.0)
    assert out["series"]["theta"][0] == pytest.approx(0.01)
    assert out["design"] == client.post("/api/design", json={"case": "coupled"}).json()
    assert out["summary"]["stable"] is True and out["engine"] == "linear"
    assert len(simulate(client)["series"]["t"]) <= 1000  # default decimation


def test_case1_sum_joint_cop_zero_feet_apart(client):
    out = simulate(client, case="sum")
    f = out["summary"]["final"]
    p = BalanceParams()
    load = p.foot_load(2)
    assert abs(f["cop_joint"]) < 1e-5, (
        f"joint CoP should return to the ankle, is {f['cop_joint'] * 1e3:.3f} mm"
    )
    # The steady state by a linear solve rather than stepping, with A, B of Eqs. 3-4 (row 2 of
    # B = ts / I) written out here: x + δ h = (A - B K) x + B d. Case 1 never sees
    # h = a_left - a_right (K h = 0, a mode at z = 1), which drifts by δ per step while
    # everything else holds still; any solution gives the same torques.
    K = np.array(out["design"]["K"])
    w2 = p.ml * p.g / p.inertia
    A = np.array([[1, p.ts, 0, 0], [w2 * p.ts, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    B = np.array([[0, 0], [p.ts / p.inertia] * 2, [p.ts, 0], [0, p.ts]])
    d, h = np.array([0.0, -0.5]), np.array([0.0, 0.0, 1.0, -1.0])
    M = A - B @ K
    assert np.abs(M @ h - h).max() < 1e-12, "a_left - a_right is case 1's hidden mode"
    sol, *_ = np.linalg.lstsq(np.column_stack([np.eye(4) - M, h]), B @ d, rcond=None)
    x, drift = sol[:4], sol[4]
    assert np.abs(M @ x + B @ d - x - drift * h).max() < 1e-12, "no steady state"
    tau = d - K @ x
    gap = (tau[1] - tau[0]) / load  # cop_left - cop_right, cop_i = -τ_i / load
    assert f["cop_left"] - f["cop_right"] == pytest.approx(gap, rel=1e-3), (
        f"feet CoPs {(f['cop_left'] - f['cop_right']) * 1e3:.3f} mm apart after 10 s, "
        f"{gap * 1e3:.3f} mm in the steady state"
    )
    # The miscalibration stays whole as a torque difference (equal rows of K): 0.5 N m / load.
    assert gap == pytest.approx(-0.5 / load, rel=1e-9)
    assert round(gap * 1e3, 1) == -4.5, "the README's case table says -4.5 mm"


def test_case2_difference_equal_torques_joint_offset(client):
    out = simulate(client, case="difference")
    f = out["summary"]["final"]
    p = BalanceParams()
    assert f["tau_left"] == pytest.approx(f["tau_right"], abs=1e-4), "torque difference should vanish"
    # At rest θ̇ = 0 and the torques hold the lean, Στ = -m g l θ; the difference integrator
    # makes them equal, so Στ = d_L + d_R - 2 P θ (K's rows [P, D, ±I, ∓I]):
    # θ = (d_L + d_R) / (2 P - m g l), and the joint CoP -Στ / (m g) = l θ.
    P, mgl = out["design"]["structure"]["P"], p.ml * p.g
    theta = -0.5 / (2 * P - mgl)
    assert f["theta"] == pytest.approx(theta, rel=1e-3), "the steady lean"
    assert f["cop_joint"] == pytest.approx(p.length * theta, rel=1e-3), "the joint CoP of that lean"
    # the README's case table: a lean of -1.5 mrad, the joint CoP 2.3 mm behind the ankles
    assert (round(theta * 1e3, 1), round(p.length * theta * 1e3, 1)) == (-1.5, -2.3)


def test_case3_independent_torques_diverge_body_upright(client):
    out = simulate(client, case="independent")
    f = out["summary"]["final"]
    p = BalanceParams()
    # K = [[P, D, k, 0], [P, D, 0, k]]: e = τL - τR = Δd - k (a_L - a_R), so each step
    # e <- (1 - k ts) e from e = 0.5 N m; k < 0 makes it grow.
    k = out["design"]["K"][0][2]
    z = 1 - k * p.ts
    steps = round(10.0 / p.ts)
    assert f["tau_left"] - f["tau_right"] == pytest.approx(0.5 * z**steps, rel=1e-6), (
        f"torques should run apart as 0.5·{z:.7f}^k N m, are {f['tau_left']}, {f['tau_right']}"
    )
    assert f["tau_left"] > 0 > f["tau_right"], "in opposite directions"
    assert round(z, 6) == 1.000997, "the README's case table: 0.5·1.000997^k N m"
    assert abs(f["theta"]) < 1e-4, f"body should stay upright, leans {f['theta']} rad"
    assert out["summary"]["stable"] is False


def test_case4_coupled_everything_to_zero(client):
    out = simulate(client, case="coupled")
    f = out["summary"]["final"]
    for k in ("tau_left", "tau_right"):
        assert abs(f[k]) < 1e-3, f"{k} = {f[k]} N m should vanish"
    for k in ("theta", "cop_left", "cop_right", "cop_joint"):
        assert abs(f[k]) < 1e-5, f"{k} = {f[k]} should vanish"
    assert out["summary"]["stable"] is True


def test_push_moves_the_body(client):
    quiet = simulate(client, offsets=[0, 0], duration=3)
    pushed = simulate(client, offsets=[0, 0], duration=3, pushes=[{"t": 0.5, "duration": 0.2, "force": 20.0}])
    assert quiet["summary"]["peak"]["theta"] == 0
    assert pushed["summary"]["peak"]["theta"] > 1e-4


def test_custom_gain(client):
    out = simulate(client, case="sum", K=K_PAPER.tolist(), duration=5)
    assert out["design"]["case"] == "custom" and out["design"]["K"] == K_PAPER.tolist()
    assert out["design"]["native"]["Q"] is None and out["summary"]["stable"] is True
    three = simulate(
        client, K=[[500, 190, 0, -0.5, -0.5], [500, 190, -0.5, 0, -0.5], [500, 190, -0.5, -0.5, 0]]
    )
    assert three["design"]["feet"] == 3 and "tau_3" in three["series"]
    # No integral gain at all: I1 == 0, so the cross-coupling ratio is undefined.
    pd_only = simulate(client, K=[[500, 190, 0, 0], [500, 190, 0, 0]], duration=1)
    assert pd_only["design"]["structure"]["cross_coupling"] is None


def test_diverging_custom_gain_gives_nulls_not_500(client):
    out = simulate(client, K=[[-1e6, 0, 0, 0], [-1e6, 0, 0, 0]], duration=10, max_points=50)
    SimulateOut.model_validate(out)
    assert out["summary"]["final"]["theta"] is None and out["summary"]["finite"] is False
    assert None in out["series"]["theta"] and out["design"]["stable"] is False
    assert out["summary"]["fell"] is True


# --- bad input ------------------------------------------------------------------------------

BAD = [
    # (endpoint, json body or raw bytes, words the message must contain)
    ("design", {"Q": [[1, 0, 0], [0, 1, 0]]}, ["Q", "(4, 4)", "(2, 3)"]),
    ("design", {"Q": np.eye(3).tolist()}, ["Q", "(4, 4)", "(3, 3)"]),
    ("design", {"case": "sum", "Q": np.eye(4).tolist()}, ["Q", "(3, 3)", "a_sum"]),
    ("design", {"R": np.eye(3).tolist()}, ["R", "(2, 2)"]),
    ("design", {"Q": [[1, 2], [3]]}, ["Q", "equal length"]),
    ("design", b'{"Q": [[NaN, 0, 0, 0]]}', ["Q[0][0]", "finite"]),
    ("design", b'{"params": {"ml": Infinity}}', ["params.ml", "finite"]),
    ("design", b'{"R_diag": [1, -Infinity]}', ["R_diag[1]", "finite"]),
    ("simulate", b'{"duration": NaN}', ["duration", "finite"]),
    ("design", {"Q": [[1, 2, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}, ["Q", "symmetric"]),
    ("design", {"Q_diag": [-1, 1, 1, 1]}, ["Q", "positive semidefinite"]),
    ("design", {"R": [[0, 0], [0, 0]]}, ["R", "positive definite"]),
    ("design", {"R_diag": [1, 0]}, ["R", "positive definite"]),
    ("design", {"Q_diag": [1, 1, 1]}, ["Q diagonal", "length 4"]),
    ("design", {"Q": np.zeros((4, 4)).tolist()}, ["not detectable", "Q"]),
    ("design", {"Q_diag": [1, 1, 1, 1], "Q": np.eye(4).tolist()}, ["Q or Q_diag"]),
    ("design", {"case": "bogus"}, ["unknown case 'bogus'", "coupled"]),
    ("design", {"case": 4}, ["case", "valid string"]),
    ("design", {"feet": 0}, ["feet", "1 to 8"]),
    ("design", {"feet": 99}, ["feet", "1 to 8"]),
    ("design", {"feet": 2.5}, ["feet", "valid integer"]),
    ("design", {"feet": "2"}, ["feet", "valid integer"]),
    ("design", {"case": "difference", "feet": 3}, ["difference", "2 feet only"]),
    ("design", {"case": "robot", "Q_diag": [1, 1, 1, 1]}, ["robot", "do not apply"]),
    ("design", {"params": {"ml": "34.29"}}, ["params.ml", "valid number", "'34.29'"]),
    ("design", {"params": {"g": True}}, ["params.g", "valid number"]),
    ("design", {"params": {"ml": -1}}, ["ml", "> 0"]),
    ("design", {"params": {"ts": 0.5}}, ["ts", "0.1"]),
    ("design", {"params": {"mass": 0}}, ["mass", "> 0"]),
    ("design", {"params": {"length": 1}}, ["params.length", "Extra inputs"]),
    ("design", {"params": [1, 2]}, ["params", "valid dictionary"]),
    ("design", {"Q": "eye"}, ["Q", "valid list"]),
    ("design", {"Qdiag": [1, 1, 1, 1]}, ["Qdiag", "Extra inputs"]),
    ("design", b"", ["JSON object"]),
    ("design", b"[1, 2]", ["JSON object"]),
    ("design", b'"coupled"', ["JSON object"]),
    ("design", b'{"case": "sum",', ["invalid JSON"]),
    ("design", b"\xff\xfe", ["invalid JSON"]),
    ("design/batch", {}, ["items", "required"]),
    ("design/batch", {"items": {}}, ["items", "valid list"]),
    ("simulate", {"duration": MAX_STEPS * 0.001 + 1}, ["steps", str(MAX_STEPS)]),
    ("simulate", {"duration": 1e306}, ["duration", "less than or equal"]),
    (
        "simulate",
        {"pushes": [{"t": 1e306, "duration": 1, "force": 1}]},
        ["pushes[0].t", "less than or equal"],
    ),
    ("simulate", {"duration": -1}, ["duration", "> 0"]),
    ("simulate", {"offsets": [0, 0, 0]}, ["offsets", "length 2"]),
    ("simulate", {"x0": [0, 0, 0]}, ["x0", "length"]),
    ("simulate", {"x0": "up"}, ["x0", "valid list"]),
    ("simulate", {"pushes": [{"t": 1, "duration": 0, "force": 1}]}, ["push duration", "> 0"]),
    ("simulate", {"pushes": [{"t": -1, "duration": 1, "force": 1}]}, ["push t", ">= 0"]),
    ("simulate", {"pushes": [{"t": 1, "force": 1}]}, ["pushes[0].duration", "required"]),
    ("simulate", {"max_points": MAX_POINTS + 1}, ["max_points", str(MAX_POINTS)]),
    ("simulate", {"max_points": 1}, ["max_points", "greater than or equal to 2"]),
    ("simulate", {"K": [[1, 2, 3, 4, 5]], "feet": 2}, ["K", "(2, 4)", "(1, 5)"]),
    ("simulate", {"K": []}, ["K", "rows"]),
    ("simulate", {"K": [[1.0] * 12] * 10}, ["K", "1 to 8"]),
    ("simulate", {"K": K_PAPER.tolist(), "Q_diag": [1, 1, 1, 1]}, ["custom K", "Q_diag"]),
    ("simulate", b'{"K": [[468, 185, 0.001, NaN], [468, 185, -0.998, 0.001]]}', ["K[0][3]", "finite"]),
]


@pytest.mark.parametrize(
    ("endpoint", "body", "words"), BAD, ids=[f"{e}-{i}" for i, (e, _, _) in enumerate(BAD)]
)
def test_bad_input_is_a_422_naming_the_problem(client, endpoint, body, words):
    raw = body if isinstance(body, bytes) else None
    r = post(client, f"/api/{endpoint}", None if raw is not None else body, raw=raw)
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert isinstance(detail, str) and "Traceback" not in detail
    for w in words:
        assert w in detail, f"{w!r} not in {detail!r}"
    assert client.get("/healthz").json() == {"status": "ok"}  # still serving


def test_body_size_limit(client):
    big = {"Q_diag": [1.0] * (MAX_BODY // 4)}
    r = client.post("/api/design", json=big)
    assert r.status_code == 413 and str(MAX_BODY) in r.json()["detail"]

    def chunks():  # streamed without Content-Length: the bytes are counted as they come
        for _ in range(MAX_BODY // 65536 + 2):
            yield b" " * 65536

    r = client.post("/api/design", content=chunks(), headers={"content-type": "application/json"})
    assert r.status_code == 413 and "limit" in r.json()["detail"]
    r = client.post(
        "/api/design", content=b"{}", headers={"content-type": "application/json", "content-length": "x"}
    )
    assert r.status_code == 400 and "Content-Length" in r.json()["detail"]
    assert client.post("/api/design", json={}).status_code == 200


LEAF = st.none() | st.booleans() | st.integers(-10, 10) | st.floats(-1e6, 1e6) | st.sampled_from(list(CASES))
KEY = st.sampled_from(["ml", "g", "ts", "t", "duration", "force"])
FIELDS = st.sampled_from(
    ["case", "feet", "Q", "R", "Q_diag", "R_diag", "params", "K", "duration", "x0", "pushes"]
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    st.dictionaries(
        FIELDS,
        st.recursive(
            LEAF, lambda inner: st.lists(inner, max_size=5) | st.dictionaries(KEY, inner), max_leaves=30
        ),
    ),
    st.sampled_from(["design", "simulate", "design/batch"]),
)
def test_arbitrary_json_never_500(client, body, endpoint):
    """Whatever JSON arrives, the answer is a result or a 422, in strict JSON."""
    if endpoint == "simulate":
        body.setdefault("duration", 0.5)
    r = client.post(f"/api/{endpoint}", json={"items": [body, {}]} if endpoint == "design/batch" else body)
    assert r.status_code in (200, 422), r.text
    out = strict_json(r.text)
    if endpoint == "design/batch":  # the good item survives whatever the other one was
        assert r.status_code == 200 and out["results"][1]["case"] == "coupled"


def test_unexpected_errors_are_json_without_traceback():
    app = create_app()

    @app.get("/boom")
    def boom():
        raise RuntimeError("secret internals")

    with TestClient(app, raise_server_exceptions=False) as c:
        r = c.get("/boom")
        assert r.status_code == 500 and "RuntimeError" in r.json()["detail"]
        assert "secret" not in r.text and "Traceback" not in r.text
        assert c.get("/healthz").status_code == 200
    assert app.state.unexpected_errors == 1


def test_landing_page(client):
    r = client.get("/")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    page = r.text
    for word in ("/api/design", "/api/cases", "/docs", "sum", "difference", "independent", "coupled"):
        assert word in page
    assert "http://" not in page and "https://" not in page, "no CDN: the page must work offline"
    assert client.get("/static/index.html").text == page
    assert client.get("/static/__init__.py").status_code == 404


def test_docs_work_offline(client):
    # /docs is Swagger UI from static/vendor (FastAPI's default pulls it from a CDN)
    page = client.get("/docs").text
    assert "cdn." not in page and "https://" not in page
    for asset in (
        "/static/vendor/swagger-ui/swagger-ui-bundle.js",
        "/static/vendor/swagger-ui/swagger-ui.css",
    ):
        assert asset in page and client.get(asset).status_code == 200
    assert client.get("/openapi.json").json()["info"]["title"] == "footlab"


def test_server_timing_header(client):
    r = post(client, "/api/simulate", {"case": "coupled"})
    name, dur = r.headers["server-timing"].split(";dur=")
    assert name == "app" and 0 < float(dur) < 60_000


# --- the MuJoCo engine ----------------------------------------------------------------------


def test_mujoco_engine_same_fields_plus_events_and_contacts(client):
    lin = post(client, "/api/simulate", {"case": "independent", "duration": 5}).json()
    r = post(
        client, "/api/simulate", {"case": "independent", "engine": "mujoco", "duration": 5, "max_points": 500}
    )
    assert r.status_code == 200, r.text
    out = strict_json(r.text)
    assert set(out["summary"]["final"]) == set(lin["summary"]["final"])
    assert set(out["series"]) == set(lin["series"]) | {"contact_left", "contact_right"}
    kinds = {(e["kind"], e["foot"]) for e in out["summary"]["events"]}
    # case 3 on the robot: the left foot rocks back onto its heel, the right onto its toe
    assert {("toe_lift", "left"), ("heel_lift", "right")} <= kinds, kinds
    assert {"heel", "toe"} <= set(out["series"]["contact_left"]) | set(out["series"]["contact_right"])


def test_mujoco_engine_coupled_aligns_the_feet(client):
    body = {"case": "coupled", "engine": "mujoco", "duration": 10, "max_points": 100}
    f = post(client, "/api/simulate", body).json()["summary"]["final"]
    assert abs(f["cop_left"] - f["cop_right"]) < 1e-3 and abs(f["theta"]) < 1e-3


@pytest.mark.parametrize(
    "body, words",
    [
        ({"engine": "mujoco", "duration": 61}, "limit of 60 s"),
        ({"engine": "mujoco", "feet": 3}, "the biped has 2 feet"),
        ({"engine": "mujoco", "scenarios": [{"kind": "nope"}]}, "unknown scenario 'nope'"),
        ({"engine": "linear", "scenarios": [{"kind": "short_foot"}]}, "scenarios need engine 'mujoco'"),
        ({"engine": "mujoco", "torque_limit": -1}, "torque_limit must be finite and > 0"),
        ({"engine": "quantum"}, "unknown engine 'quantum': choose one of 'linear', 'mujoco'"),
    ],
)
def test_mujoco_engine_bad_input(client, body, words):
    r = post(client, "/api/simulate", body)
    assert r.status_code == 422 and words in r.json()["detail"], r.text


def test_mujoco_scenario_and_torque_limit(client):
    body = {
        "engine": "mujoco",
        "duration": 3,
        "torque_limit": 50.0,
        "scenarios": [{"kind": "short_foot", "foot": "right", "t": 1.0, "heel_cut": 0.02}],
        "max_points": 50,
    }
    r = post(client, "/api/simulate", body)
    assert r.status_code == 200 and not r.json()["summary"]["fell"], r.text


def test_undecodable_body_is_a_422(client):
    r = post(client, "/api/design", raw=b"\xff\xfe{not json")
    assert r.status_code == 422 and "not valid JSON" in r.json()["detail"]


def test_cors_is_closed_by_default_and_opens_only_to_listed_origins(client, monkeypatch):
    pre = {"Origin": "https://evil.example", "Access-Control-Request-Method": "POST"}
    r = client.options("/api/design", headers=pre)
    assert "access-control-allow-origin" not in r.headers
    assert (
        "access-control-allow-origin"
        not in client.get("/healthz", headers={"Origin": "https://evil.example"}).headers
    )
    monkeypatch.setenv("FOOTLAB_CORS_ORIGINS", "https://class.example, https://demo.example")
    with TestClient(create_app()) as c:
        ok = c.options("/api/design", headers={**pre, "Origin": "https://demo.example"})
        assert ok.headers["access-control-allow-origin"] == "https://demo.example"
        bad = c.options("/api/design", headers=pre)
        assert "access-control-allow-origin" not in bad.headers


@pytest.mark.parametrize(
    "failure, status",
    [
        (np.linalg.LinAlgError("SVD did not converge"), 422),
        (OverflowError("math range error"), 422),
        (ValueError("too many values to unpack"), 500),
        (TypeError("bad operand"), 500),
    ],
)
def test_only_numerical_failures_are_422_anything_else_a_counted_500(monkeypatch, failure, status):
    import footlab.server.api as api

    def broken(*args, **kwargs):
        raise failure

    app = create_app()
    with TestClient(app, raise_server_exceptions=False) as c:
        monkeypatch.setattr(api, "design_groups", broken)
        r = c.post("/api/design/batch", json={"items": [{}]})
        monkeypatch.setattr(api, "design_table", broken)
        t = c.post("/api/design/table", json={})
        monkeypatch.setattr(api, "simulate", broken)
        s = c.post("/api/simulate", json={"K": K_PAPER.tolist()})
    name = type(failure).__name__
    if status == 422:  # bad input: a batch answers it in the item's place
        assert r.status_code == 200 and f"failed numerically ({name}" in r.json()["results"][0]["error"]
    for resp in (t, s) if status == 422 else (r, t, s):
        assert resp.status_code == status, resp.text
        if status == 422:
            assert f"failed numerically ({name}" in resp.json()["detail"]
        else:
            assert f"internal error ({name})" in resp.json()["detail"]
    assert app.state.unexpected_errors == (3 if status == 500 else 0)


def test_batch_fields_keep_only_those_keys_with_the_same_values(client):
    items = [{}, {"case": "sum", "Q_diag": [1, 1, 10]}, {"case": "nope"}, {"Q_diag": [1, 1, 0, 0]}]
    full = client.post("/api/design/batch", json={"items": items}).json()["results"]
    for fields in (["K"], ["K", "stable"], ["structure", "params"], []):
        r = client.post("/api/design/batch", json={"items": items, "fields": fields})
        assert r.status_code == 200, r.text
        BatchOut.model_validate(r.json())
        for got, want in zip(r.json()["results"], full, strict=True):
            assert got == ({"error": want["error"]} if "error" in want else {k: want[k] for k in fields})
    r = client.post("/api/design/batch", json={"items": items, "fields": ["gains"]})
    assert r.status_code == 422 and "fields[0]" in r.json()["detail"]


def test_a_simulation_is_parsed_checked_and_run_off_the_event_loop(client, monkeypatch):
    # A large body of pushes held the event loop while it was validated (benchmarks/attack.py): the
    # body's validation and the run happen in a worker thread, and a bad body still gets
    # FastAPI's own error from the route.
    import asyncio

    from footlab.server import api

    threads = []
    validate = api.SimulateRequest.model_validate_json

    def spy(body, *a, **k):
        try:
            asyncio.get_running_loop()
            threads.append("loop")
        except RuntimeError:
            threads.append("worker")
        return validate(body, *a, **k)

    monkeypatch.setattr(api.SimulateRequest, "model_validate_json", spy)
    pushes = [{"t": i * 0.002, "duration": 0.001, "force": 1} for i in range(2000)]
    r = client.post("/api/simulate", json={"duration": 5, "pushes": pushes})
    assert r.status_code == 200, r.text
    assert threads == ["worker"], threads
    bad = client.post("/api/simulate", json={"duration": "long"})
    assert bad.status_code == 422 and "duration" in bad.text, bad.text
