"""The ``footlab`` command: ``serve`` the app, or ``design`` gains as the REST API would.

``footlab design`` builds the same request model as POST /api/design and prints the same
JSON, so the command line and the API cannot drift apart. Bad input: a message on stderr
and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from footlab.server.schemas import (
    TABLE_PARAMS,
    DesignRequest,
    design_response,
    dumps,
    parse_items,
    validation_message,
)
from footlab.sim.checks import FootlabError
from footlab.sim.design import CASES, MAX_FEET, prepare
from footlab.sim.lqr import cores

# What one lab worker (one core) holds in real time with room to spare: benchmarks/sessions.py
# measures it (README, "Lab capacity"); --max-sessions defaults to this many per lab worker.
SESSIONS_PER_WORKER = 20

CHUNK = 500  # designs per vectorised call in a batch; also the progress-bar step


class InputError(Exception):
    """Bad command-line input: reported on stderr with exit code 2."""


def _json_arg(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"not valid JSON ({e.msg}): {text!r}") from None


def _floats(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, e.g. 1,1,1,1; got {text!r}"
        ) from None


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"expected a TCP port from 0 to 65535; got {text!r}")
    return port


def _sessions(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if not 1 <= n <= 1000:
        raise argparse.ArgumentTypeError(f"expected a number of sessions from 1 to 1000; got {text!r}")
    return n


def _count(what: str, most: int):
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            n = 0
        if not 1 <= n <= most:
            raise argparse.ArgumentTypeError(f"expected a number of {what} from 1 to {most}; got {text!r}")
        return n

    return parse


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="footlab", description="Browser lab for 'Coordinating Feet in Bipedal Balance'."
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    serve = sub.add_parser("serve", help="run the web app (REST API at /api, docs at /docs)")
    serve.add_argument(
        "--host", default="127.0.0.1", help="interface to bind (default: 127.0.0.1, this machine only)"
    )
    serve.add_argument("--port", type=_port, default=8000, help="HTTP port (default: 8000)")
    serve.add_argument(
        "--lab-port",
        type=_port,
        default=0,
        help="loopback port of the first lab worker's viser server (the n-th uses this + n), "
        "proxied at /lab/ (default: free ones)",
    )
    serve.add_argument(
        "--lab-workers",
        type=_count("lab workers", 64),
        default=None,
        help=f"processes that run the live lab sessions (default: one per core, here {cores()})",
    )
    serve.add_argument(
        "--api-workers",
        type=_count("API workers", 64),
        default=None,
        help=f"processes that serve the REST API and the pages (default: one per core, here {cores()})",
    )
    serve.add_argument(
        "--max-sessions",
        type=_sessions,
        default=None,
        help=f"live lab sessions at most, in total; more visitors get a 'lab is full' message "
        f"(default: {SESSIONS_PER_WORKER} per lab worker, what one holds in real time)",
    )
    serve.add_argument(
        "--max-viewers",
        type=_count("viewers", 100_000),
        default=500,
        help="read-only viewers of lab sessions (their watch links) per lab worker; more get a "
        "clear message (default: 500)",
    )
    serve.add_argument(
        "--allowed-origins",
        default=None,
        metavar="URL,...",
        help="other sites whose pages may open the lab's WebSocket (default: FOOTLAB_CORS_ORIGINS; "
        "the lab's own origin always may)",
    )

    d = sub.add_parser("design", help="design gains and print the JSON of POST /api/design")
    d.add_argument("--case", help=f"one of {', '.join(CASES)} (default: coupled)")
    for name, unit in (("ml", "kg m"), ("inertia", "kg m^2"), ("g", "m/s^2"), ("ts", "s"), ("mass", "kg")):
        d.add_argument(f"--{name}", type=float, help=f"{unit} (default: the paper's)")
    d.add_argument("--foot-length", type=float, help="m (default: 0.1)")
    d.add_argument("--feet", type=int, help="number of collinear feet (default: 2)")
    d.add_argument("--Q", type=_json_arg, metavar="JSON", help="state weight as a JSON matrix")
    d.add_argument("--R", type=_json_arg, metavar="JSON", help="input weight as a JSON matrix")
    d.add_argument("--Q-diag", type=_floats, metavar="a,b,...", help="diagonal of Q")
    d.add_argument("--R-diag", type=_floats, metavar="a,b,...", help="diagonal of R")
    d.add_argument(
        "--batch",
        metavar="FILE",
        help="design many: FILE is a JSON list of design requests, or JSONL, '-' for stdin; "
        "prints the JSON of POST /api/design/batch (no size limit here)",
    )
    d.add_argument(
        "--table",
        metavar="FILE",
        help="design one case (--case, --feet) over the rows of a CSV file ('-' for stdin): a header of "
        "columns from ml, inertia, g, ts, Q0..Q{n-1} and R0..R{m-1} (diagonals of Q and R), absent "
        "columns at their defaults; prints the JSON of POST /api/design/table, or CSV with --format csv",
    )
    d.add_argument(
        "--format",
        choices=("json", "csv"),
        default="json",
        help="output of --table: json (default) or csv (one line per row: K, P, D, I1, I2, ..., error)",
    )
    d.add_argument(
        "--progress", action="store_true", help="progress bar on stderr even when it is not a terminal"
    )
    rep = sub.add_parser("reproduce", help="check the paper claim by claim; write figures and a report")
    rep.add_argument(
        "--out", default="reproduction", metavar="DIR", help="output directory (default: ./reproduction)"
    )
    return p


_PARAMS = ("ml", "inertia", "g", "ts", "mass", "foot_length")
_FIELDS = ("case", "feet", "Q", "R", "Q_diag", "R_diag")


def _request(args: argparse.Namespace) -> dict:
    """The POST /api/design body of the flags given (absent flags: the API's defaults)."""
    req: dict[str, Any] = {k: getattr(args, k) for k in _FIELDS if getattr(args, k) is not None}
    params = {k: getattr(args, k) for k in _PARAMS if getattr(args, k) is not None}
    return {**req, "params": params} if params else req


def _read_items(path: str) -> list:
    try:
        text = sys.stdin.read() if path == "-" else Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read batch file: {e}") from None
    try:
        items = json.loads(text)
    except json.JSONDecodeError:  # not one JSON document: JSON Lines
        items = []
        for n, line in enumerate(text.splitlines(), 1):
            if line.strip():
                try:
                    items.append(json.loads(line))
                except json.JSONDecodeError as e:
                    raise InputError(f"{path}: line {n} is not valid JSON ({e.msg})") from None
    if isinstance(items, dict):  # the REST body itself, or JSON Lines of one line
        items = items["items"] if set(items) == {"items"} else [items]
    if not isinstance(items, list):
        raise InputError(f"{path}: expected a JSON list of design requests or JSON Lines")
    return items


def _bar(total: int, show: bool):
    """A tqdm progress bar on stderr (a no-op when not shown)."""
    from tqdm import tqdm

    return tqdm(total=total, disable=not show, file=sys.stderr, unit=" designs", desc="designing")


def _read_table(path: str, n: int, m: int) -> dict:
    """The columns of a --table CSV file as ``design_table`` keyword arguments."""
    import csv

    import numpy as np

    try:
        text = sys.stdin.read() if path == "-" else Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read table file: {e}") from None
    rows = [r for r in csv.reader(text.splitlines()) if any(c.strip() for c in r)]
    if not rows:
        raise InputError(f"{path}: empty; expected a CSV header such as ml,ts,Q0,Q1,Q2,Q3")
    header = [h.strip() for h in rows[0]]
    known = [*TABLE_PARAMS, *(f"Q{i}" for i in range(n)), *(f"R{i}" for i in range(m))]
    unknown = [h for h in header if h not in known]
    if unknown or len(set(header)) < len(header):
        what = f"unknown column {unknown[0]!r}" if unknown else "a column named twice"
        raise InputError(f"{path}: {what}; the columns for this case are {', '.join(known)}")
    values = np.empty((len(rows) - 1, len(header)))
    for i, r in enumerate(rows[1:], 2):
        if len(r) != len(header):
            raise InputError(f"{path}: line {i} has {len(r)} fields, the header {len(header)}")
        for j, cell in enumerate(r):
            try:
                values[i - 2, j] = float(cell)
            except ValueError:
                raise InputError(f"{path}: line {i}, column {header[j]}: not a number: {cell!r}") from None
    col = {h: values[:, j] for j, h in enumerate(header)}
    kwargs: dict[str, Any] = {k: col[k] for k in TABLE_PARAMS if k in col}
    for w, size in (("Q", n), ("R", m)):
        given = [f"{w}{i}" for i in range(size) if f"{w}{i}" in col]
        if given and len(given) < size:
            raise InputError(f"{path}: give all of {w}0..{w}{size - 1} (the diagonal of {w}) or none")
        if given:
            kwargs[f"{w}_diag"] = np.column_stack([col[g] for g in given])
    return kwargs


def _table_csv(t) -> str:
    """One CSV line per row of a ``DesignTable``: its gains, structure, stability and error
    (empty cells where a row has no design, or cross_coupling where I1 = 0)."""
    import csv
    import io
    import math

    def cell(v) -> str:
        if isinstance(v, bool):
            return str(v).lower()
        return "" if math.isnan(v) else repr(v)

    K = t.K.reshape(len(t), -1).tolist()
    names = [f"K{i}_{j}" for i in range(t.K.shape[1]) for j in range(t.K.shape[2])]
    cols = {**(t.structure or {}), **({} if t.stable is None else {"stable": t.stable})}
    cols = {k: v.tolist() for k, v in cols.items()}
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["row", *names, *cols, "error"])
    for i, error in enumerate(t.errors):
        values = (
            [""] * (len(names) + len(cols))
            if error
            else [*map(cell, K[i]), *(cell(c[i]) for c in cols.values())]
        )
        w.writerow([i, *values, error or ""])
    return out.getvalue()


def _design_table(args: argparse.Namespace) -> str:
    from footlab.server.api import table_response  # FastAPI is slow to import; --help need not wait
    from footlab.server.schemas import TABLE_FIELDS
    from footlab.sim.design import design_table, weight_shapes

    if set(_request(args)) - {"case", "feet"}:
        raise InputError(
            "--table takes parameters and weights from FILE; give only --case and --feet with it"
        )
    case, feet = args.case or "coupled", 2 if args.feet is None else args.feet
    n, m = weight_shapes(case, feet)
    kwargs = _read_table(args.table, n, m)
    rows = len(next(iter(kwargs.values()))) if kwargs else 0
    with _bar(rows, args.progress or sys.stderr.isatty()) as bar:
        t = design_table(case, feet=feet, **kwargs, progress=lambda done, _: bar.update(done - bar.n))
    if args.format == "csv":
        return _table_csv(t)
    return table_response(t, list(TABLE_FIELDS)).decode() + "\n"


def _design(args: argparse.Namespace) -> dict:
    from footlab.server.api import design_items, design_one  # FastAPI is slow to import; --help need not wait

    if args.batch is None:
        try:
            req = DesignRequest.model_validate(_request(args))
        except ValidationError as e:
            raise InputError(validation_message(e.errors(), "the request")) from None
        return design_response(design_one(req))
    if _request(args):
        raise InputError("--batch takes every request from FILE; give no other design flags with it")
    items = parse_items(_read_items(args.batch))
    results: list[dict] = []
    with _bar(len(items), args.progress or sys.stderr.isatty()) as bar:
        for start in range(0, len(items), CHUNK):
            results += design_items(items[start : start + CHUNK])
            bar.update(len(results) - bar.n)
    return {"results": results}


def child_command(code: str) -> list[str]:
    """The command that runs Python ``code`` in the background: at the lowest priority, in a
    child process that ends with this one (on Linux; ``labworker.die_with_parent``). The
    first start's compile holds a core for a while, which the lab's workers and the API need
    more (a class may start at once), and one left running after its server stopped was seen
    holding that core."""
    from footlab.server.labworker import python

    prefix = f"import os; os.nice(19); from footlab.server.labworker import die_with_parent; die_with_parent({os.getpid()}); "
    return python("-c", prefix + code)


def _prepare_timed(what: str, feet: list[int], child: bool = False) -> None:
    """Build the designer's kernels for ``feet`` (``sim.design.prepare``), saying so if it
    took a compile. ``child``: in a child process, which fills numba's disk cache and exits;
    this process then loads a size from that cache on its first use instead of keeping
    every size in memory and holding the GIL and the compiler's memory meanwhile."""
    t = time.perf_counter()
    if child:
        code = f"from footlab.sim.design import prepare; prepare({feet!r})"
        r = subprocess.run(child_command(code), capture_output=True, text=True)
        if r.returncode:
            last = (r.stderr.strip().splitlines() or ["?"])[-1]
            print(f"footlab: could not build the LQR solver for {what} ({last})", file=sys.stderr)
            return
    else:
        prepare(feet)
    if (dt := time.perf_counter() - t) > 2.0:  # a compile, not numba's cache
        print(
            f"footlab: compiled the LQR solver for {what} in {dt:.0f} s (once per install)", file=sys.stderr
        )


def _serve(args: argparse.Namespace) -> None:
    from footlab.server.serve import ServeSettings, every_interface, listen_socket, run, served_urls

    labs = args.lab_workers or cores()
    settings = ServeSettings(
        host=args.host,
        port=args.port,
        lab_workers=labs,
        api_workers=args.api_workers or cores(),
        max_sessions=args.max_sessions or SESSIONS_PER_WORKER * labs,
        max_viewers=args.max_viewers,
        allowed_origins=tuple(o.strip() for o in (args.allowed_origins or "").split(",") if o.strip()),
    )
    if settings.max_sessions < labs:
        raise InputError(f"--max-sessions ({settings.max_sessions}) must be at least --lab-workers ({labs})")
    sock = listen_socket(settings.host, settings.port)
    here, *network = served_urls(settings.host, sock.getsockname()[1])
    if network:
        where = f"; from other machines on its network: {', '.join(network)}"
    elif every_interface(settings.host):
        where = "; from other machines: this machine's address on their network (ip addr or ifconfig shows it; in a container, the host's)"
    else:
        where = ""
    print(f"footlab serve: {here} (it answers once the lab is up){where}", file=sys.stderr, flush=True)
    # The designer's compiled kernels, built on the first start after an install and cached
    # on disk by numba after that, so that no request waits for a compile (and the workers
    # load them from the cache): the two-foot cases' here before listening, the other foot
    # counts' by a child process in the background.
    _prepare_timed("the two-foot cases", [2])
    others = [f for f in range(1, MAX_FEET + 1) if f != 2]
    threading.Thread(
        target=_prepare_timed,
        args=(f"1 and 3-{MAX_FEET} feet", others, True),
        name="footlab-compile",
        daemon=True,
    ).start()
    try:
        run(settings, lab_port=args.lab_port, sock=sock)
    finally:
        sock.close()


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "serve":
        try:
            _serve(args)
        except (InputError, FootlabError) as e:
            print(f"footlab serve: error: {e}", file=sys.stderr)
            return 2
        return 0
    if args.command == "reproduce":
        from footlab.reproduce.report import reproduce  # matplotlib and MuJoCo load only for this command

        out_dir = reproduce(args.out)
        print(f"footlab reproduce: wrote {out_dir / 'report.html'} and the figures beside it")
        return 0
    if args.table is not None and args.batch is not None:
        print("footlab design: error: give --batch or --table, not both", file=sys.stderr)
        return 2
    try:
        if args.table is not None:
            text = _design_table(args)
        else:
            if args.format != "json":
                raise InputError("--format csv is for --table")
            text = dumps(_design(args)).decode() + "\n"
    except (InputError, FootlabError) as e:
        print(f"footlab design: error: {e}", file=sys.stderr)
        return 2
    try:
        sys.stdout.write(text)
        sys.stdout.flush()
    except BrokenPipeError:  # `footlab design ... | head`: the reader left, not an error
        sys.stdout = open(os.devnull, "w")  # so the flush at exit does not raise again
    return 0


if __name__ == "__main__":
    sys.exit(main())
