"""The ``footlab`` command: as a subprocess for start-up, exit codes and ``serve``; through
``main()`` in-process for the many flag cases (same code path, no second of start-up each)."""

from __future__ import annotations

import contextlib
import json
import os
import queue
import socket
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import httpx
import numpy as np
import pytest

from footlab.server.app import create_app
from footlab.server.cli import main
from footlab.sim.design import K_PAPER

with warnings.catch_warnings():
    warnings.filterwarnings("ignore", "Using `httpx` with `starlette.testclient`")
    from fastapi.testclient import TestClient

_SCRIPT = Path(sys.executable).with_name("footlab")
FOOTLAB = [str(_SCRIPT)] if _SCRIPT.exists() else [sys.executable, "-P", "-m", "footlab.server.cli"]


def footlab(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([*FOOTLAB, *args], input=stdin, capture_output=True, text=True, timeout=60)


@pytest.fixture(scope="module")
def client():
    with TestClient(create_app()) as c:
        yield c


def test_help_lists_commands():
    r = footlab("--help")
    assert r.returncode == 0 and "serve" in r.stdout and "design" in r.stdout


def run_main(capsys, *args: str) -> tuple[int, str, str]:
    """``footlab ARGS`` in this process: the same code path, without a second of start-up."""
    try:
        code = main(list(args))
    except SystemExit as e:  # argparse errors and --help
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


def test_design_prints_the_rest_json(client):
    r = footlab("design")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out == client.post("/api/design", json={}).json()
    np.testing.assert_array_equal(np.round(np.array(out["K"])[:, :2]), K_PAPER[:, :2])


def test_design_flags_map_to_the_request(client, capsys):
    args = "--case coupled --feet 3 --ml 30 --mass 25 --Q-diag 1,1,2,2,2 --R-diag 1,1,1".split()
    code, out, err = run_main(capsys, "design", *args)
    assert code == 0, err
    body = {"feet": 3, "params": {"ml": 30, "mass": 25}, "Q_diag": [1, 1, 2, 2, 2], "R_diag": [1, 1, 1]}
    assert json.loads(out) == client.post("/api/design", json=body).json()

    code, out, err = run_main(
        capsys, "design", "--case", "sum", "--Q", "[[1,0,0],[0,1,0],[0,0,1]]", "--R", "[[2]]"
    )
    assert code == 0, err
    assert json.loads(out)["native"]["R"] == [[2.0]]


def test_bad_flag_exits_2_with_a_message():
    r = footlab("design", "--bogus")
    assert r.returncode == 2 and r.stdout == ""
    assert "unrecognized arguments: --bogus" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["design", "--Q-diag", "1,x"], ["--Q-diag", "comma-separated numbers"]),
        (["design", "--Q", "[[1,"], ["--Q", "not valid JSON"]),
        (["design", "--feet", "two"], ["--feet", "invalid int"]),
        (["design", "--Q-diag", "1,1,1"], ["Q diagonal", "length 4"]),
        (["design", "--ml", "nan"], ["params.ml", "finite"]),
        (["design", "--ts", "-1"], ["ts", "> 0"]),
        (["design", "--case", "nope"], ["unknown case 'nope'"]),
        (["design", "--Q-diag", "0,0,0,0"], ["not detectable"]),
        (["design", "--Q", "[[1]]", "--Q-diag", "1,1,1,1"], ["Q or Q_diag"]),
        (["design", "--batch", "/nonexistent/batch.json"], ["cannot read batch file"]),
        (["design", "--batch", "-", "--case", "sum"], ["--batch", "no other design flags"]),
        (["design", "--table", "/nonexistent/t.csv"], ["cannot read table file"]),
        (["design", "--table", "-", "--batch", "-"], ["--batch or --table"]),
        (["design", "--table", "-", "--ml", "3"], ["--table", "only --case and --feet"]),
        (["design", "--format", "csv"], ["--format csv is for --table"]),
        (["serve", "--port", "99999"], ["--port", "0 to 65535"]),
        (["frobnicate"], ["invalid choice", "frobnicate"]),
    ],
)
def test_bad_input_exits_2_with_a_message(capsys, args, words):
    code, out, err = run_main(capsys, *args)
    assert code == 2 and out == "", (out, err)
    assert "Traceback" not in err
    for w in words:
        assert w in err, f"{w!r} not in {err!r}"


def test_batch_jsonl_from_stdin_with_progress(client):
    items = [{"case": "coupled", "Q_diag": [1, 1, 1, 1 + i / 1000]} for i in range(1200)]
    items[600] = {"case": "coupled", "Q": [[1]]}
    r = footlab("design", "--batch", "-", "--progress", stdin="\n".join(map(json.dumps, items)))
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)["results"]
    assert len(res) == 1200 and "(4, 4)" in res[600]["error"]
    one = client.post("/api/design", json=items[1199]).json()
    # a stack of 1 and a stack of 500 take different (equally checked) inverse paths
    assert res[1199].keys() == one.keys() and res[1199]["stable"] == one["stable"]
    np.testing.assert_allclose(res[1199]["K"], one["K"], rtol=1e-9, atol=1e-12)
    assert "500/1200" in r.stderr and "1200/1200" in r.stderr  # chunks of 500


def test_batch_json_list_file(tmp_path, client, capsys):
    items = [{}, {"case": "sum"}, {"params": {"ml": "x"}}, 7]
    path = tmp_path / "batch.json"
    path.write_text(json.dumps(items))
    code, out, err = run_main(capsys, "design", "--batch", str(path))
    assert code == 0, err
    assert json.loads(out) == client.post("/api/design/batch", json={"items": items}).json()
    assert "a batch item must be a JSON object" in json.loads(out)["results"][3]["error"]
    assert err == ""  # no progress bar when stderr is not a terminal


def test_batch_accepts_the_rest_body_and_one_line(tmp_path, capsys):
    path = tmp_path / "one.jsonl"
    for text, n in (('{"items": [{}, {"case": "sum"}]}', 2), ('{"case": "sum"}\n', 1)):
        path.write_text(text)
        code, out, err = run_main(capsys, "design", "--batch", str(path))
        assert code == 0, err
        assert len(json.loads(out)["results"]) == n
    path.write_bytes(b"\xff\xfe[]")
    code, _, err = run_main(capsys, "design", "--batch", str(path))
    assert code == 2 and "cannot read batch file" in err


def test_bad_jsonl_line_names_the_line(tmp_path, capsys):
    path = tmp_path / "batch.jsonl"
    path.write_text('{"case": "sum"}\n{"case": \n')
    code, _, err = run_main(capsys, "design", "--batch", str(path))
    assert code == 2 and "line 2" in err


SHADOWS = ("mujoco", "numpy", "viser")  # modules a lecturer's own folder may hold a file of


def shadowing(folder: Path) -> Path:
    """``folder`` with a ``mujoco.py``, ``numpy.py`` and ``viser.py`` that fail on import."""
    for name in SHADOWS:
        (folder / f"{name}.py").write_text(f"raise ImportError('the {name}.py of the current directory')\n")
    return folder


def test_serve_answers_healthz(tmp_path):
    """``--port 0``: the port footlab serve found free is the one it prints and answers on
    (a port a test picks and footlab binds seconds later could be taken meanwhile). Started
    from a folder with its own ``mujoco.py`` and ``numpy.py``: the lab workers import the
    real ones (they once took the folder's and exited at their start)."""
    proc = subprocess.Popen(
        [*FOOTLAB, "serve", "--host", "127.0.0.1", "--port", "0"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        cwd=shadowing(tmp_path),
    )
    lines: queue.Queue[str] = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(x) for x in proc.stderr], daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 60  # a start, not its speed: other tests may hold the cores
        seen = []
        while not (shown := [x for x in seen if x.startswith("footlab serve: http://127.0.0.1:")]):
            assert proc.poll() is None, f"footlab serve exited: {seen}"
            with contextlib.suppress(queue.Empty):
                seen.append(lines.get(timeout=max(0.01, deadline - time.monotonic())))
            assert time.monotonic() < deadline, f"footlab serve printed no URL within 60 s: {seen}"
        base = shown[0].split()[2].rstrip("/")
        assert int(base.rsplit(":", 1)[1]) > 0, shown
        while True:
            assert proc.poll() is None, f"footlab serve exited: {seen}"
            try:
                r = httpx.get(f"{base}/healthz", timeout=1)
                break
            except httpx.TransportError:
                assert time.monotonic() < deadline, "footlab serve did not answer within 60 s"
                time.sleep(0.1)
        assert r.status_code == 200 and r.json() == {"status": "ok"}
        d = httpx.post(f"{base}/api/design", json={"case": "sum"}, timeout=10)
        assert d.status_code == 200 and d.json()["case"] == "sum"
        lab = httpx.get(f"{base}/api/lab/sessions", timeout=10).json()
        assert lab["running"] and all(w["running"] for w in lab["workers"]), lab
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
        reader.join(10)  # to the pipe's end, which the server's exit closes
        proc.stderr.close()


def test_a_server_on_every_interface_names_this_machines_addresses(tmp_path, monkeypatch):
    """``--host 0.0.0.0`` is no address a browser elsewhere can open: ``footlab serve`` prints
    this machine's own URL first, then its address on its network (one this machine has: a
    socket binds to it), and none in a container, where it would be the container's. A host
    given by name or number is printed as given."""
    from footlab.server import serve

    assert serve.served_urls("127.0.0.1", 8000) == ["http://127.0.0.1:8000/"]
    assert serve.served_urls("::1", 8000) == ["http://[::1]:8000/"]
    assert serve.served_urls("10.1.2.3", 80) == ["http://10.1.2.3:80/"]
    assert serve.served_urls("localhost", 80) == ["http://localhost:80/"]
    monkeypatch.setattr(serve, "CONTAINER_MARKS", (str(tmp_path / "no-such-file"),))
    for wildcard in ("0.0.0.0", "", "::", "::0"):
        here, *network = serve.served_urls(wildcard, 8000)
        assert here == ("http://[::1]:8000/" if ":" in wildcard else "http://127.0.0.1:8000/"), wildcard
        assert len(network) <= 1, network
        for url in network:
            host = url.removeprefix("http://").removesuffix(":8000/")
            assert not host.startswith("127."), url
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.bind((host, 0))  # OSError unless the address is this machine's
    (tmp_path / "containerenv").touch()
    monkeypatch.setattr(
        serve, "CONTAINER_MARKS", (str(tmp_path / "no-such-file"), str(tmp_path / "containerenv"))
    )
    assert serve.served_urls("0.0.0.0", 8000) == ["http://127.0.0.1:8000/"]


def test_serve_on_a_port_in_use_says_so_at_once():
    """Before any kernel build or lab worker: the port, and what to do."""
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        r = footlab("serve", "--host", "127.0.0.1", "--port", str(port))
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert f"cannot listen on 127.0.0.1:{port}" in r.stderr and "--port" in r.stderr, r.stderr
    assert "lab worker" not in r.stderr and "compiled" not in r.stderr, r.stderr


@pytest.mark.skipif(sys.platform != "linux", reason="PR_SET_PDEATHSIG is Linux's")
def test_the_background_compile_runs_at_low_priority_and_ends_with_the_server(tmp_path):
    """The first start's background compile (a child process, minutes of a core) runs at
    the lowest priority and does not outlive the server, even one killed outright: here a
    process that starts a child as ``serve`` does, from a thread, and then dies without any
    clean-up."""
    pid_file = tmp_path / "child.pid"
    child = f"import os, time; open('{pid_file}.new', 'w').write(str(os.getpid())); os.rename('{pid_file}.new', '{pid_file}'); time.sleep(60)"
    server = (
        "import os, subprocess, threading, time\n"
        "from footlab.server.cli import child_command\n"
        f"threading.Thread(target=subprocess.run, args=(child_command({child!r}),), daemon=True).start()\n"
        f"while not os.path.exists({str(pid_file)!r}): time.sleep(0.05)\n"
        f"pid = open({str(pid_file)!r}).read()\n"
        "print(open(f'/proc/{pid}/stat').read().rsplit(')', 1)[1].split()[16], flush=True)\n"  # its nice
        "os._exit(0)\n"
    )
    r = subprocess.run([sys.executable, "-c", server], timeout=60, check=True, capture_output=True, text=True)
    assert r.stdout.split() == ["19"], "the background compile runs at the lowest priority"
    pid = int(pid_file.read_text())
    deadline = time.monotonic() + 10
    while Path(f"/proc/{pid}").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not Path(f"/proc/{pid}").exists(), "the compile's child outlived its server"


def test_child_processes_import_the_real_modules_whatever_the_current_directory_holds(tmp_path):
    """Every child footlab starts (lab workers, the background compile, the reproduction)
    runs ``labworker.python``'s command: from a folder with its own ``mujoco.py``,
    ``numpy.py`` and ``viser.py``, ``-m`` and ``-c`` still import the installed ones."""
    from footlab.server.cli import child_command
    from footlab.server.labworker import python
    from footlab.server.reproduction import command

    code = "import mujoco, numpy, viser; print(mujoco.__file__, numpy.__file__, viser.__file__)"
    for cmd in (python("-c", code), child_command(code)):
        r = subprocess.run(cmd, cwd=shadowing(tmp_path), capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        files = r.stdout.split()
        assert len(files) == 3 and not any(f.startswith(str(tmp_path)) for f in files), r.stdout
    out = tmp_path / "report"
    r = subprocess.run(
        [*command(out)[:-2], "--help"], cwd=tmp_path, capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0 and "--out" in r.stdout, r.stderr


def test_dying_with_the_parent_is_asked_of_linux_only(monkeypatch):
    """Off Linux ``die_with_parent`` does nothing (no prctl; on Windows ``ctypes.CDLL(None)``
    raises TypeError), so the compile child and the lab workers start there too."""
    import ctypes

    from footlab.server import labworker

    def no_libc(*args, **kwargs):
        raise TypeError("argument of type 'NoneType' is not iterable")  # Windows' CDLL(None)

    monkeypatch.setattr(ctypes, "CDLL", no_libc)
    monkeypatch.setattr(sys, "platform", "win32")
    labworker.die_with_parent(os.getppid())  # returns: nothing asked, the parent is alive


# --- footlab design --table: CSV in, JSON or CSV out ----------------------------------------

TABLE_CSV = "ml,ts,Q0,Q1,Q2,Q3,R0,R1\n34.29,0.001,1,1,1,1,1,1\n30,0.002,1,1,0,0,1,1\n40,0.005,1,1,10,10,2,2\n"


def test_table_csv_round_trip_is_the_rest_table(tmp_path, client):
    path = tmp_path / "sweep.csv"
    path.write_text(TABLE_CSV)
    r = footlab("design", "--table", str(path), "--progress")
    assert r.returncode == 0, r.stderr
    body = {
        "params": {"ml": [34.29, 30, 40], "ts": [0.001, 0.002, 0.005]},
        "Q_diag": [[1, 1, 1, 1], [1, 1, 0, 0], [1, 1, 10, 10]],
        "R_diag": [[1, 1], [1, 1], [2, 2]],
    }
    assert json.loads(r.stdout) == client.post("/api/design/table", json=body).json()
    assert "3/3" in r.stderr  # tqdm's bar


def test_table_csv_out_has_a_line_per_row(capsys, client):
    import csv
    import io

    import footlab.server.cli as cli

    code, out, err = run_main_stdin(capsys, cli, TABLE_CSV, "design", "--table", "-", "--format", "csv")
    assert code == 0, err
    rows = list(csv.DictReader(io.StringIO(out)))
    assert [r["row"] for r in rows] == ["0", "1", "2"]
    one = client.post("/api/design", json={}).json()
    assert [float(rows[0][f"K{i}_{j}"]) for i in range(2) for j in range(4)] == sum(one["K"], [])
    assert float(rows[0]["I2"]) == one["structure"]["I2"] and rows[0]["stable"] == "true"
    assert rows[1]["K0_0"] == "" and "not detectable" in rows[1]["error"]
    assert rows[2]["error"] == "" and err == ""  # no bar when stderr is not a terminal


def run_main_stdin(capsys, cli, text: str, *args: str):
    import io

    old = sys.stdin
    sys.stdin = io.StringIO(text)
    try:
        return run_main(capsys, *args)
    finally:
        sys.stdin = old


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("", ["empty"]),
        ("ml,x\n1,2\n", ["unknown column 'x'", "Q0, Q1, Q2, Q3"]),
        ("ml,ml\n1,2\n", ["a column named twice"]),
        ("ml,ts\n30,0.001\n31\n", ["line 3 has 1 fields"]),
        ("ml,ts\n30,fast\n", ["line 2, column ts", "'fast'"]),
        ("Q0,Q1\n1,1\n", ["Q0..Q3"]),
        ("ml\n30\n-1\n", ["ml row 1", "> 0"]),
        ("Q0,Q1,Q2,Q3\n1,1,1,-1\n", ["Q must be positive semidefinite"]),
    ],
)
def test_bad_table_exits_2_with_a_message(capsys, text, words):
    import footlab.server.cli as cli

    code, out, err = run_main_stdin(capsys, cli, text, "design", "--table", "-")
    assert code == 2 and out == "", (out, err)
    assert "Traceback" not in err
    for w in words:
        assert w in err, f"{w!r} not in {err!r}"
