"""One-way dependencies: sim/ is numerics only, and its light parts load light."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

SIM = Path(__file__).resolve().parent.parent / "sim"
WEB = ("footlab.server", "viser", "fastapi", "starlette", "uvicorn", "httpx", "websockets")


def test_no_sim_module_names_the_server_viser_or_fastapi():
    found = []
    for path in sorted(SIM.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom):
                names = [node.module or ""] if node.level == 0 else ["(relative)"]
            found += [f"{path.name}: {n}" for n in names if n == "(relative)" or n.startswith(WEB)]
    assert not found, f"sim/ must not import the web side: {found}"


def test_importing_every_sim_module_loads_no_web_module():
    # What the AST cannot see (an import through another package): load them all and look.
    mods = [f"footlab.sim.{p.stem}" for p in sorted(SIM.glob("*.py")) if p.stem != "__init__"]
    code = (
        "import importlib, sys\n"
        f"for m in {mods!r}: importlib.import_module(m)\n"
        f"web = sorted(m for m in sys.modules if m.startswith({WEB!r}))\n"
        "assert not web, web\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_import_footlab_sim_params_loads_neither_numba_nor_scipy():
    code = (
        "import sys, footlab.sim.params, footlab.sim.checks, footlab.sim.disturbances, footlab.sim.contact\n"
        "heavy = [m for m in ('numba', 'scipy', 'mujoco', 'matplotlib') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        "import footlab.sim as s; assert callable(s.design) and s.CASES, 'the lazy names still resolve'\n"
        "import footlab.sim.design; from footlab.sim import design; assert callable(design), design\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
