"""``GET /api/reproduce`` and ``/reproduction/``: the report of ``footlab reproduce``, made in the background.

The report directory is ``$FOOTLAB_REPORT_DIR``, else ``./reproduction``. The report is made
at most once at a time, and never on a request thread: the first request that finds no
report starts ``footlab reproduce --out <report dir>`` as a child process (at lower CPU
priority) and answers at once (202, ``Retry-After``, what is being computed); so does every
request while it runs. Several server processes may share the directory: the child holds an
``fcntl.flock`` on ``.reproduce.lock`` there from before it starts until it exits, so only
one is ever started, whichever process asks. The child writes each file under a temporary
name and renames it into place, results.json last (``footlab.reproduce.report``): the report
is there once results.json is. A child that fails leaves its exit code and the end of its
log, and is not started again for ``RETRY_FAILED`` s.
"""

from __future__ import annotations

import fcntl
import json
import os
import subprocess
import threading
import time
from dataclasses import dataclass
from html import escape
from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response
from pydantic import BaseModel, Field

from footlab.reproduce import DEFAULT_OUT, FILES, RESULTS, STATUS
from footlab.server.labworker import python
from footlab.server.schemas import ErrorOut

LOCK = ".reproduce.lock"  # flock'd by the running child
LOG = ".reproduce.log"  # the child's output
FAILED = ".reproduce-failed.json"  # exit code and log tail of the last child that failed
RETRY_AFTER = 10  # s, told to clients while the report is being made
RETRY_FAILED = 300.0  # s after a failure before a request starts the child again
_MEDIA = {".png": "image/png", ".md": "text/markdown; charset=utf-8", ".html": "text/html; charset=utf-8"}


def report_dir() -> Path:
    """$FOOTLAB_REPORT_DIR, else ./reproduction (absolute)."""
    return Path(os.environ.get("FOOTLAB_REPORT_DIR", DEFAULT_OUT)).resolve()


def command(out: Path) -> list[str]:
    """``footlab reproduce --out <out>``, with this interpreter."""
    return python("-m", "footlab.server.cli", "reproduce", "--out", str(out))


@dataclass(frozen=True)
class State:
    """Where the report of one directory stands."""

    kind: str  # ready | running | missing (not made, not being made) | failed | unwritable
    detail: str  # one sentence for a person
    stage: str | None = None  # running: what is being computed
    step: int | None = None
    of: int | None = None
    elapsed: float | None = None  # s since the child started


def _read_json(path: Path) -> dict | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    tmp.write_text(json.dumps(data), encoding="utf-8")
    os.replace(tmp, path)


def running(out: Path) -> bool:
    """Whether a child holds the lock of ``out`` (i.e. is making its report now)."""
    try:
        fd = os.open(out / LOCK, os.O_RDWR)
    except FileNotFoundError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)  # also releases the lock if this look took it
    return False


def _reap(proc: subprocess.Popen, out: Path) -> None:
    """Wait for the child (no zombie) and record a failure; a child killed by a signal (the
    server stopping) is not a failure."""
    code = proc.wait()
    if code > 0:
        try:
            tail = (out / LOG).read_text(encoding="utf-8", errors="replace").strip().splitlines()[-8:]
            _write_json(out / FAILED, {"returncode": code, "finished": time.time(), "log": tail})
        except OSError:
            pass


def start(out: Path, cmd: list[str] | None = None) -> bool:
    """Start ``cmd`` (default: ``footlab reproduce --out <out>``) as a child process unless one
    is running for ``out`` or its report is there. True if this call started it.

    Raises ``OSError`` when ``out`` cannot be created or written.
    """
    out.mkdir(parents=True, exist_ok=True)
    fd = os.open(out / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False  # running: started by another request or process
        if (out / RESULTS).is_file():
            return False  # made meanwhile
        (out / FAILED).unlink(missing_ok=True)
        (out / STATUS).unlink(missing_ok=True)  # a killed child's last stage is not this one's
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps({"started": time.time()}).encode())
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
        with open(out / LOG, "wb") as log:
            # The child inherits the locked file: the lock is held until the child exits,
            # even if this process ends first.
            proc = subprocess.Popen(
                cmd or command(out), stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                pass_fds=(fd,), env=env, cwd=out,
            )  # fmt: skip
        try:
            # requests first, the report second: 10 nicer than this server
            os.setpriority(os.PRIO_PROCESS, proc.pid, min(19, os.getpriority(os.PRIO_PROCESS, 0) + 10))
        except OSError:
            pass
        threading.Thread(target=_reap, args=(proc, out), name="footlab-reproduce", daemon=True).start()
        return True
    finally:
        os.close(fd)


def state(out: Path, start_if_missing: bool = True) -> State:
    """Where the report in ``out`` stands; with ``start_if_missing``, start making it if it
    is neither there nor being made (nor failed less than ``RETRY_FAILED`` s ago)."""
    if (out / RESULTS).is_file():
        return State("ready", f"the report is in {out}")
    how = f"run `footlab reproduce --out {out}`, or set FOOTLAB_REPORT_DIR to a writable directory"
    try:
        failed = _read_json(out / FAILED) or {}
        finished = failed.get("finished")
        recent = isinstance(finished, (int, float)) and time.time() - finished < RETRY_FAILED
        if recent and not running(out):
            lines = failed.get("log")
            log = " / ".join(map(str, lines if isinstance(lines, list) else []))[-600:]
            return State(
                "failed",
                f"footlab reproduce failed (exit code {failed.get('returncode')}); it is tried again "
                f"{RETRY_FAILED:.0f} s after the failure, or {how}. Its last output: {log}",
            )
        # start() does nothing if a child is making the report already; it fails too if
        # another request only looked at the lock (running()) at that instant: then again.
        if start_if_missing and not start(out) and not running(out):
            start(out)
    except OSError as e:
        return State("unwritable", f"the report directory {out} cannot be written ({e.strerror or e}); {how}")
    if (out / RESULTS).is_file():  # made meanwhile
        return State("ready", f"the report is in {out}")
    if not running(out):
        return State(
            "missing", f"the report has not been made yet; visit /reproduction/ to make it, or {how}"
        )
    status = _read_json(out / STATUS) or {}
    started = status.get("started", (_read_json(out / LOCK) or {}).get("started"))
    elapsed = time.time() - float(started) if isinstance(started, (int, float)) else None
    stage, step, of = status.get("stage"), status.get("step"), status.get("of")
    doing = f"now {stage} (step {step} of {of})" if isinstance(stage, str) else "starting up"
    since = f", started {elapsed:.0f} s ago" if elapsed is not None else ""
    return State(
        "running",
        f"the report is being made by footlab reproduce{since}: {doing}",
        stage if isinstance(stage, str) else None,
        step if isinstance(step, int) else None,
        of if isinstance(of, int) else None,
        elapsed,
    )


class ReportRunning(BaseModel):
    """The report is being made: ask again after ``retry_after_s``."""

    status: str = Field(description="'computing'")
    detail: str = Field(description="what is being computed, for a person")
    stage: str | None = Field(None, description="the stage footlab reproduce is at (none while it starts)")
    step: int | None = Field(None, description="that stage's number, from 1")
    of: int | None = Field(None, description="the number of stages")
    elapsed_s: float | None = Field(None, description="s since it started")
    retry_after_s: int = Field(description="s to wait before asking again (also the Retry-After header)")
    report: str = Field(description="where the report will be served")


router = APIRouter()


@router.get(
    "/api/reproduce",
    tags=["reproduce"],
    summary="The paper checked claim by claim (results.json)",
    responses={
        202: {"model": ReportRunning, "description": "the report is being made; ask again after Retry-After"},
        503: {
            "model": ErrorOut,
            "description": "the report cannot be made here (or the last attempt failed)",
        },
    },
)
def api_reproduce():
    """Every claim's verdict and numbers, the sweep and the robustness table: the report's
    results.json. The first request starts making it in the background and is answered 202
    at once, as is every request until it is ready."""
    out = report_dir()
    st = state(out)
    if st.kind == "ready":
        try:
            return Response((out / RESULTS).read_bytes(), media_type="application/json")
        except OSError:  # removed between the look and the read
            st = state(out)
    if st.kind == "running":
        body = ReportRunning(
            status="computing",
            detail=st.detail,
            stage=st.stage,
            step=st.step,
            of=st.of,
            elapsed_s=None if st.elapsed is None else round(st.elapsed, 1),
            retry_after_s=RETRY_AFTER,
            report="/reproduction/",
        )
        return JSONResponse(body.model_dump(), 202, headers={"Retry-After": str(RETRY_AFTER)})
    return JSONResponse({"detail": st.detail}, 503)


def _page(title: str, text: str, refresh: bool) -> str:
    meta = f'<meta http-equiv="refresh" content="{RETRY_AFTER}">' if refresh else ""
    return (
        f'<!doctype html><html lang="en"><head><meta charset="utf-8">{meta}<title>footlab reproduce</title>'
        "<style>body{font-family:system-ui,sans-serif;max-width:760px;margin:3em auto;padding:0 1em;"
        f"line-height:1.5}}</style></head><body><h1>{escape(title)}</h1><p>{escape(text)}.</p>"
        + (f"<p>This page reloads itself every {RETRY_AFTER} s.</p>" if refresh else "")
        + '<p><a href="/">footlab</a></p></body></html>\n'
    )


@router.get("/reproduction", include_in_schema=False)
def reproduction_root() -> RedirectResponse:
    return RedirectResponse("/reproduction/")


@router.get("/reproduction/{name:path}", include_in_schema=False)
def reproduction(name: str):
    """The latest report's files only (report.html at /reproduction/); while there is none, a
    page saying that it is being made (and the request starts it) or why it cannot be."""
    name = name or "report.html"
    if name not in FILES:
        return JSONResponse({"detail": "Not Found"}, 404)
    out = report_dir()
    st = state(out, start_if_missing=name == "report.html")
    if st.kind == "ready":
        try:
            return Response(
                (out / name).read_bytes(), media_type=_MEDIA.get(Path(name).suffix, "application/json")
            )
        except OSError:
            return JSONResponse({"detail": "Not Found"}, 404)
    if name != "report.html":
        return JSONResponse({"detail": f"Not Found: {st.detail}"}, 404)
    if st.kind == "running":
        return HTMLResponse(_page("The report is being made", st.detail, refresh=True), 202)
    return HTMLResponse(_page("The report cannot be made here", st.detail, refresh=False), 503)
