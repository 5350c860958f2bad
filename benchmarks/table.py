"""Many designs through REST, end to end, against a local control.dlqr loop over the same designs.

    python benchmarks/table.py [--sizes 10000,100000] [--repeats 3] [--loop-sample 300] [--url URL]

Without --url it starts `footlab serve` on a free loopback port and stops it after. For each
size N it sends N random coupled designs (benchmarks/design.py's family: parameters around
Table I, diagonal Q and R over four decades, every one different) as one
POST /api/design/table with fields ["K"], and times the whole exchange as a client sees it:
encoding the JSON body, the request, decoding the answer and making K a numpy array
[N, 2, 4]. The client encodes and decodes with orjson, as a user after speed would.
The baseline is what a user would write instead: a Python loop calling control.dlqr per
design (one BLAS thread). It is too slow to run over 100,000 designs in every repeat, so
each repeat times it on the next --loop-sample designs of the same set and scales the time
per design to N (the output says so). Runs are interleaved, so a busy spell on a shared
machine slows both; figures are medians over repeats, and the ratio is the median of the
per-repeat ratios.

Also: POST /api/design/batch with 1000 per-item designs (each item its own request body:
params, Q_diag, R_diag), the full answer and fields ["K"], against the loop over the same
1000; the server's peak RSS above idle during the largest table request (the largest of its
processes', the API workers included; Linux: VmHWM after resetting it through
/proc/PID/clear_refs, where allowed; else sampled every 2 ms);
and a sample of the table's gains against the 40-digit reference of tests/mp_reference.py
(relative, elementwise, goal <= 1e-8).

Goals (issue 13): table 10,000 >= 30x the loop, 100,000 >= 40x; batch of 1000 >= 10x;
the 100,000-design request peaks < 300 MiB above the idle server.
"""

from __future__ import annotations

import os

SERVER_ENV = dict(os.environ)  # the server runs with the user's environment
# One BLAS thread for the baseline's 12 x 12 LAPACK calls (see benchmarks/design.py).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import contextlib  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import control  # noqa: E402
import httpx  # noqa: E402
import numpy as np  # noqa: E402
import orjson  # noqa: E402
from design import random_designs  # noqa: E402  (benchmarks/design.py, before sessions drops this folder)
from sessions import SERVE, free_port, status_kib  # noqa: E402

from footlab.sim.model import integrator_plant  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from mp_reference import dlqr_mp  # noqa: E402


@contextlib.contextmanager
def server(url: str | None):
    """Yield (url, pid or None): the given server, or `footlab serve` started here on loopback."""
    if url:
        yield url, None
        return
    port = free_port()
    proc = subprocess.Popen(
        [*SERVE, "--host", "127.0.0.1", "--port", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=SERVER_ENV,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            with contextlib.suppress(httpx.TransportError):
                if httpx.get(f"{url}/healthz", timeout=1).status_code == 200:
                    break
            if time.monotonic() > deadline or proc.poll() is not None:
                raise SystemExit("the server did not start within 60 s")
            time.sleep(0.2)
        yield url, proc.pid
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def tree(pid: int) -> list[int]:
    """``pid`` and its descendants: `footlab serve` answers REST in child processes (--api-workers)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        with contextlib.suppress(OSError):
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as f:
                    todo += [int(c) for c in f.read().split()]
    return out


class Peak:
    """The largest peak RSS above its start of any process of the server's tree, over a ``with``
    block (MiB): the request is answered by one of the API worker processes."""

    def __init__(self, pid: int | None):
        self.pid, self.mib, self.how = pid, float("nan"), "unknown (no server pid)"

    def __enter__(self):
        if self.pid is None:
            return self
        self.idle = {p: status_kib(p, "VmRSS") for p in tree(self.pid)}
        try:
            for p in self.idle:
                with open(f"/proc/{p}/clear_refs", "w") as f:
                    f.write("5")  # resets VmHWM to the current RSS
            self.how = f"VmHWM of {len(self.idle)} processes"
        except OSError:
            self.how = f"RSS of {len(self.idle)} processes sampled every 2 ms"
            self.peaks, self.stop = dict(self.idle), threading.Event()
            self.thread = threading.Thread(target=self._sample, daemon=True)
            self.thread.start()
        return self

    def _sample(self):
        while not self.stop.wait(0.002):
            for p in self.peaks:
                with contextlib.suppress(OSError, RuntimeError):
                    self.peaks[p] = max(self.peaks[p], status_kib(p, "VmRSS"))

    def __exit__(self, *exc):
        if self.pid is None:
            return
        if self.how.startswith("VmHWM"):
            peaks = {p: status_kib(p, "VmHWM") for p in self.idle}
        else:
            self.stop.set()
            self.thread.join()
            peaks = self.peaks
        self.mib = max(peaks[p] - self.idle[p] for p in self.idle) / 1024


def table_body(d, rows, fields=("K",)) -> dict:
    ml, inertia, g, ts, Q, R = d
    return {
        "case": "coupled",
        "params": {"ml": ml[rows], "inertia": inertia[rows], "g": 9.81, "ts": ts[rows]},
        "Q_diag": np.ascontiguousarray(np.einsum("kii->ki", Q[rows])),
        "R_diag": np.ascontiguousarray(np.einsum("kii->ki", R[rows])),
        "fields": list(fields),
    }


def post_table(client: httpx.Client, url: str, d, rows) -> tuple[float, np.ndarray, float]:
    """(seconds end to end, K [N, 2, 4], ms inside the server) of one table request."""
    t = time.perf_counter()
    body = orjson.dumps(table_body(d, rows), option=orjson.OPT_SERIALIZE_NUMPY)
    r = client.post(f"{url}/api/design/table", content=body, headers={"content-type": "application/json"})
    if r.status_code != 200:
        raise SystemExit(f"HTTP {r.status_code}: {r.text[:300]}")
    out = orjson.loads(r.content)
    K = np.array(out["K"], dtype=float)
    dt = time.perf_counter() - t
    assert K.shape == (len(rows), 2, 4) and not any(out["errors"]), "benchmark designs must all be solvable"
    return dt, K, float(r.headers["server-timing"].split("dur=")[1])


def post_batch(client: httpx.Client, url: str, d, rows, fields) -> tuple[float, np.ndarray, float]:
    """(seconds end to end, K, ms inside the server) of one POST /api/design/batch of ``rows``."""
    ml, inertia, g, ts, Q, R = d
    t = time.perf_counter()
    items = [
        {
            "case": "coupled",
            "params": {"ml": ml[i], "inertia": inertia[i], "ts": ts[i]},
            "Q_diag": np.diag(Q[i]).copy(),
            "R_diag": np.diag(R[i]).copy(),
        }
        for i in rows
    ]
    body = {"items": items} if fields is None else {"items": items, "fields": fields}
    r = client.post(
        f"{url}/api/design/batch",
        content=orjson.dumps(body, option=orjson.OPT_SERIALIZE_NUMPY),
        headers={"content-type": "application/json"},
    )
    if r.status_code != 200:
        raise SystemExit(f"HTTP {r.status_code}: {r.text[:300]}")
    K = np.array([x["K"] for x in orjson.loads(r.content)["results"]], dtype=float)
    return time.perf_counter() - t, K, float(r.headers["server-timing"].split("dur=")[1])


def loop_per_design(d, rows) -> float:
    """Seconds per design of a Python loop over control.dlqr on ``rows`` (plants not timed)."""
    ml, inertia, g, ts, Q, R = d
    A, B = integrator_plant(ml[rows], inertia[rows], g[rows], ts[rows], np.eye(2))
    t = time.perf_counter()
    for k, i in enumerate(rows):
        control.dlqr(A[k], B[k], Q[i], R[i], method="scipy")
    return (time.perf_counter() - t) / len(rows)


def reference_error(d, K, rows) -> float:
    """Largest relative elementwise deviation of K[rows] from the 40-digit reference."""
    ml, inertia, g, ts, Q, R = d
    A, B = integrator_plant(ml, inertia, g, ts, np.eye(2))
    worst = 0.0
    for i in rows:
        Kd, _, _ = control.dlqr(A[i], B[i], Q[i], R[i], method="scipy")
        Km = dlqr_mp(A[i], B[i], Q[i], R[i], Kd)
        worst = max(worst, float(np.max(np.abs(K[i] - Km) / np.abs(Km))))
    return worst


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--url", help="a running server (default: start one on loopback)")
    ap.add_argument("--sizes", default="10000,100000", help="table sizes (default: 10000,100000)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--loop-sample", type=int, default=300, help="control.dlqr designs timed per repeat")
    ap.add_argument("--batch", type=int, default=1000, help="items of the /api/design/batch run (0 skips)")
    ap.add_argument("--reference-sample", type=int, default=6, help="gains checked against mpmath")
    a = ap.parse_args()
    sizes = [int(s) for s in a.sizes.split(",") if s.strip()]
    d = random_designs(max(sizes + [a.batch]), seed=0)
    rng = np.random.default_rng(1)
    client = httpx.Client(timeout=600)
    with server(a.url) as (url, pid):
        print(f"footlab at {url} (pid {pid or '?'}); {os.cpu_count()} cores; client JSON by orjson")
        post_table(client, url, d, np.arange(100))  # warm-up: the kernels are loaded
        cursor = 0  # the loop times the next designs of the set in each repeat

        def loop_sample() -> float:
            nonlocal cursor
            rows = np.arange(cursor, cursor + a.loop_sample) % len(d[0])
            cursor += a.loop_sample
            return loop_per_design(d, rows)

        for N in sizes:
            rows = np.arange(N)
            rest, server_ms, loop, peaks = [], [], [], []
            for _ in range(a.repeats):
                with Peak(pid if N == max(sizes) else None) as peak:
                    dt, K, ms = post_table(client, url, d, rows)
                rest.append(dt)
                server_ms.append(ms)
                peaks.append(peak)
                loop.append(loop_sample() * N)
            ratio = statistics.median(lp / r for lp, r in zip(loop, rest))
            goal = 40 if N >= 100_000 else 30
            sample = rng.choice(N, size=min(a.reference_sample, N), replace=False)
            err = reference_error(d, K, sample)
            print(f"POST /api/design/table, {N:,} coupled designs, fields K ({a.repeats} repeats):")
            print(
                f"  end to end      : {statistics.median(rest) * 1e3:8.0f} ms"
                f"  ({N / statistics.median(rest):,.0f} designs/s; in the server {statistics.median(server_ms):.0f} ms)"
            )
            print(
                f"  control.dlqr    : {statistics.median(loop) * 1e3:8.0f} ms"
                f"  (a loop over {a.loop_sample} of the designs per repeat, scaled to {N:,})"
            )
            print(f"  ratio           : {ratio:8.1f}x  (goal >= {goal}x)")
            print(
                f"  vs 40 digits    : {err:.2g} worst relative error over {len(sample)} rows (goal <= 1e-8)"
            )
            if N == max(sizes) and pid is not None:
                mib = statistics.median(p.mib for p in peaks)
                print(
                    f"  server memory   : peak {mib:.0f} MiB above idle (median over repeats, {peaks[0].how};"
                    f" goal < 300 MiB for 100,000)"
                )
        if a.batch:
            rows = np.arange(a.batch)
            for fields in (None, ["K"]):
                rest, loop, server_ms = [], [], []
                for _ in range(a.repeats):
                    dt, K, ms = post_batch(client, url, d, rows, fields)
                    rest.append(dt)
                    server_ms.append(ms)
                    loop.append(loop_sample() * a.batch)
                ratio = statistics.median(lp / r for lp, r in zip(loop, rest))
                label = "full answers" if fields is None else "fields K"
                print(f"POST /api/design/batch, {a.batch} per-item designs, {label}:")
                print(
                    f"  end to end {statistics.median(rest) * 1e3:.0f} ms (in the server "
                    f"{statistics.median(server_ms):.0f} ms), control.dlqr "
                    f"{statistics.median(loop) * 1e3:.0f} ms (scaled from {a.loop_sample} per repeat): "
                    f"{ratio:.1f}x  (goal >= 10x)"
                )


if __name__ == "__main__":
    main()
