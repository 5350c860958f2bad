"""POST /api/design/table through the real app: columns, broadcasting, every refusal, and
answers equal to POST /api/design's for the same designs, row by row."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from footlab.server.app import MAX_BODY, create_app
from footlab.server.schemas import MAX_TABLE, MAX_TABLE_BODY, TABLE_FIELDS, TableOut
from footlab.sim.params import BalanceParams

with warnings.catch_warnings():
    warnings.filterwarnings("ignore", "Using `httpx` with `starlette.testclient`")
    from fastapi.testclient import TestClient


@pytest.fixture(scope="module")
def app():
    return create_app()


@pytest.fixture(scope="module")
def client(app):
    with TestClient(app) as c:
        yield c


@pytest.fixture(autouse=True)
def _no_unexpected_errors(app):
    yield
    assert app.state.unexpected_errors == 0


def table(client, body: dict) -> dict:
    r = client.post("/api/design/table", json=body)
    assert r.status_code == 200, r.text
    out = json.loads(r.text, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    TableOut.model_validate(out)
    return out


def design(client, body: dict) -> dict:
    r = client.post("/api/design", json=body)
    return r.json() if r.status_code == 200 else {"error": r.json()["detail"]}


def row(out: dict, i: int) -> dict:
    """Row i of a table answer, in the form of POST /api/design's answer."""
    got = {"K": out["K"][i], "stable": out["stable"][i], "native_K": out["native_K"][i]}
    got["poles"] = out["poles"][i]
    got["hidden"] = out["hidden"][i]
    got["structure"] = {k: v[i] for k, v in out["structure"].items()}
    return got


def same_as_design(out: dict, i: int, single: dict) -> None:
    got = row(out, i)
    assert got["K"] == single["K"], f"row {i}: K"
    assert got["native_K"] == single["native"]["K"]
    assert got["stable"] == single["stable"] and got["hidden"] == single["hidden"]
    assert got["poles"] == single["poles"], f"row {i}: poles"
    assert got["structure"] == single["structure"], f"row {i}: structure"


def test_rows_equal_the_single_designs_bit_for_bit(client):
    rng = np.random.default_rng(3)
    N = 40
    ml = rng.uniform(20, 50, N)
    inertia = ml * rng.uniform(1.2, 2.0, N)
    ts = 10 ** rng.uniform(-3.3, -2, N)
    q = 10 ** rng.uniform(-2, 2, (N, 4))
    r = 10 ** rng.uniform(-2, 2, (N, 2))
    body = {"params": {"ml": ml.tolist(), "inertia": inertia.tolist(), "ts": ts.tolist(), "g": 9.81}}
    out = table(client, {**body, "Q_diag": q.tolist(), "R_diag": r.tolist()})
    assert out["count"] == N and out["errors"] == [None] * N
    assert out["states"] == ["theta", "theta_dot", "a_left", "a_right"]
    for i in range(N):
        params = {"ml": ml[i], "inertia": inertia[i], "ts": ts[i], "g": 9.81}
        single = design(client, {"params": params, "Q_diag": q[i].tolist(), "R_diag": r[i].tolist()})
        same_as_design(out, i, single)


@pytest.mark.parametrize(
    "case, feet, Q",
    [
        ("sum", 2, [1, 1, 10]),
        ("difference", 2, [1, 2, 3]),
        ("independent", 2, None),
        ("alternate", 2, None),
        ("coupled", 3, [1, 1, 1, 1, 1]),
        ("robot", 2, None),
    ],
)
def test_every_case_and_full_weights(client, case, feet, Q):
    ts = [0.001, 0.002, 0.005]
    body = {"case": case, "feet": feet, "params": {"ts": ts}}
    if Q is not None:
        body["Q"] = [np.diag(Q).tolist()] * 3  # [N][n][n]
    out = table(client, body)
    assert out["count"] == 3
    for i in range(3):
        single = {"case": case, "feet": feet, "params": {"ts": ts[i]}}
        if Q is not None:
            single["Q"] = np.diag(Q).tolist()
        same_as_design(out, i, design(client, single))


def test_scalars_and_one_row_apply_to_every_row(client):
    ml = [30.0, 34.29, 40.0, 45.0]
    out = table(client, {"params": {"ml": ml, "ts": 0.002}, "Q_diag": [1, 1, 10, 10], "R_diag": [[2, 2]]})
    assert out["count"] == 4
    for i, m in enumerate(ml):
        body = {"params": {"ml": m, "ts": 0.002}, "Q_diag": [1, 1, 10, 10], "R_diag": [2, 2]}
        same_as_design(out, i, design(client, body))
    # one-row columns and no columns at all: N = 1, the paper's design
    assert table(client, {})["K"][0] == design(client, {})["K"]
    assert table(client, {"params": {"ml": [34.29]}})["count"] == 1


def test_fields_pick_the_columns(client):
    out = table(client, {"params": {"ts": [0.001, 0.002]}, "fields": ["K"]})
    assert set(out) == {"case", "feet", "count", "states", "native_states", "K", "errors"}
    out = table(client, {"params": {"ts": [0.001, 0.002]}, "fields": ["stable", "structure"]})
    assert "K" not in out and out["stable"] == [True, True] and len(out["structure"]["I2"]) == 2
    out = table(client, {"fields": []})
    assert set(out) == {"case", "feet", "count", "states", "native_states", "errors"}
    assert set(table(client, {})) >= set(TABLE_FIELDS)


def test_unsolvable_rows_get_nulls_and_a_reason_while_the_rest_are_answered(client):
    Q = [[1, 1, 1, 1], [1, 1, 0, 0], [1, 1, 5, 5], [1, 1, 0, 0]]
    body = {"params": {"inertia": [52.39, 52.39, 1e-310, 52.39]}, "Q_diag": Q}
    out = table(client, body)
    assert [e is None for e in out["errors"]] == [True, False, False, False]
    assert "not detectable" in out["errors"][1] and "a_left" in out["errors"][1]
    assert "not finite in double precision" in out["errors"][2]
    for i in (1, 2, 3):
        assert out["K"][i] is None and out["stable"][i] is None and out["poles"][i] is None
        assert all(out["structure"][k][i] is None for k in out["structure"])
    same_as_design(out, 0, design(client, {}))
    # the error is the one /api/design gives the same design
    assert out["errors"][1] == design(client, {"Q_diag": [1, 1, 0, 0]})["error"]
    single = design(client, {"params": {"inertia": 1e-310}, "Q_diag": [1, 1, 5, 5]})
    assert out["errors"][2] == single["error"]


def test_cross_coupling_is_null_where_there_is_no_integral_gain(client):
    out = table(client, {"case": "independent", "params": {"ts": [0.001, 0.002]}})
    assert out["structure"]["cross_coupling"] == [0.0, 0.0]
    assert out["structure"]["I2"] == [0.0, 0.0]


BAD = [
    (
        {"params": {"ml": [30, 40], "ts": [0.001, 0.002, 0.003]}},
        ["columns of different lengths", "ml has 2 rows", "ts has 3"],
    ),
    ({"params": {"ml": [30, 40]}, "Q_diag": [[1, 1, 1, 1]] * 3}, ["ml has 2 rows", "Q_diag has 3"]),
    ({"Q_diag": [[1, 1, 1, -1], [1, 1, 1, 1]]}, ["Q_diag row 0", "positive semidefinite", "-1"]),
    (
        {"Q": [np.eye(4).tolist(), [[1, 2, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]]},
        ["Q row 1", "symmetric", "Q[0][1] = 2"],
    ),
    ({"R_diag": [[1, 0]]}, ["R", "positive definite"]),
    ({"params": {"ml": [30, -1, -2]}}, ["ml row 1", "finite and > 0", "1 more row"]),
    ({"params": {"ts": [0.001, 0.5]}}, ["ts row 1", "0.1"]),
    ({"params": {"ts": 0}}, ["ts must be finite and > 0"]),
    ({"params": {"ml": "x"}}, ["params.ml", "got `str`"]),
    ({"params": {"ml": [1, True]}}, ["params.ml[1]", "got `bool`"]),
    ({"params": {"mass": 3}}, ["params.mass", "Extra inputs"]),
    ({"Qdiag": [1, 1, 1, 1]}, ["Qdiag", "Extra inputs"]),
    ({"Q_diag": [1, 1, 1]}, ["Q diagonal", "length 4"]),
    ({"Q_diag": [[1, 1, 1, 1], [1, 1]]}, ["Q_diag", "rectangular"]),
    ({"Q": [[], [0.0]]}, ["Q", "rectangular"]),  # found by the OpenAPI fuzz: was a 500
    ({"Q": [[1, 0], [0, 1]]}, ["Q matrix", "(4, 4)", "(2, 2)"]),
    ({"Q": [[[[1]]]]}, ["Q[0][0][0]", "Expected `float`"]),
    ({"Q": np.eye(4).tolist(), "Q_diag": [1, 1, 1, 1]}, ["Q or Q_diag"]),
    ({"fields": ["K", "gains"]}, ["fields", "'gains'", "K, native_K"]),
    ({"fields": "K"}, ["fields", "got `str`"]),
    ({"case": "nope"}, ["unknown case 'nope'"]),
    ({"case": "difference", "feet": 3}, ["2 feet only"]),
    ({"case": "robot", "Q_diag": [1, 1, 1, 1]}, ["robot", "do not apply"]),
    ({"feet": True}, ["feet", "got `bool`"]),
    (b'{"params": {"ml": [1, NaN]}}', ["invalid JSON"]),
    (b'{"params": {"ml": 1e400}}', ["params.ml", "out of range"]),
    (b'{"case": ', ["invalid JSON"]),
    (b"[1, 2]", ["JSON object"]),
    (b"", ["JSON object"]),
]


@pytest.mark.parametrize("body, words", BAD, ids=[f"bad-{i}" for i in range(len(BAD))])
def test_bad_input_is_a_422_naming_the_problem(client, body, words):
    if isinstance(body, bytes):
        r = client.post("/api/design/table", content=body, headers={"content-type": "application/json"})
    else:
        r = client.post("/api/design/table", json=body)
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    for w in words:
        assert w in detail, f"{w!r} not in {detail!r}"


def test_row_messages_are_the_scalar_checkers(client):
    # the same words as BalanceParams and POST /api/design give for that row alone
    for params in ({"ts": 0.5}, {"ml": -1.0}, {"inertia": 0.0}):
        ((name, value),) = params.items()
        with pytest.raises(ValueError) as alone:
            BalanceParams(**params)
        r = client.post(
            "/api/design/table", json={"params": {name: [BalanceParams().to_dict()[name], value]}}
        )
        assert r.json()["detail"] == f"{name} row 1: {alone.value}"


def test_size_limits_are_413_and_stated(client):
    r = client.post("/api/design/table", json={"params": {"ts": [0.001] * (MAX_TABLE + 1)}})
    assert r.status_code == 413 and str(MAX_TABLE) in r.json()["detail"]
    r = client.post(
        "/api/design/table", content=b" " * (MAX_TABLE_BODY + 1), headers={"content-type": "application/json"}
    )
    assert r.status_code == 413 and str(MAX_TABLE_BODY) in r.json()["detail"]
    # its limit is its own: the other routes keep 1 MiB
    big = json.dumps({"params": {"ts": [0.001] * 200_000}})
    assert MAX_BODY < len(big) < MAX_TABLE_BODY
    r = client.post("/api/design", content=big, headers={"content-type": "application/json"})
    assert r.status_code == 413 and str(MAX_BODY) in r.json()["detail"]
    r = client.post("/api/design/table", content=big, headers={"content-type": "application/json"})
    assert r.status_code == 413 and "200000 designs" in r.json()["detail"]


def test_a_large_table_is_answered(client):
    N = 20_000
    ts = np.linspace(0.0005, 0.01, N)
    out = table(client, {"params": {"ts": ts.tolist()}, "fields": ["K", "stable"]})
    assert out["count"] == N and all(out["stable"]) and out["errors"] == [None] * N
    for i in (0, 7777, N - 1):
        assert out["K"][i] == design(client, {"params": {"ts": ts[i]}})["K"]


def test_documented_in_the_openapi_schema(client):
    spec = client.get("/openapi.json").json()
    op = spec["paths"]["/api/design/table"]["post"]
    assert str(MAX_TABLE) in op["description"] and f"{MAX_TABLE_BODY >> 20} MiB" in op["description"]
    schema = op["requestBody"]["content"]["application/json"]["schema"]
    assert {"case", "params", "Q_diag", "R_diag", "Q", "R", "fields", "feet"} <= set(schema["properties"])
    assert "TableOut" in json.dumps(op["responses"]["200"])
