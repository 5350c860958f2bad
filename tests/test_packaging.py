"""The README's two commands are the ones CI and the Docker image actually run."""

import json
import re
import shlex
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    block = re.search(r"```(?:sh|bash)\n(.*?)```", text, re.S)
    assert block, "README.md must open with a shell block of set-up commands"
    return [ln.strip() for ln in block.group(1).splitlines() if ln.strip() and not ln.startswith("#")]


def test_readme_opens_with_exactly_two_commands():
    run, test = readme_commands()
    assert run.endswith("footlab serve") and "pip install ." in run
    assert 'pip install ".[test]"' in test and "pytest" in test


def test_ci_runs_the_readme_test_command_verbatim():
    _, test = readme_commands()
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert test in [ln.strip() for ln in ci], f".ci/run does not run the README's test command {test!r}"


def test_docker_image_installs_and_serves_like_the_readme():
    run, _ = readme_commands()
    install, serve = (part.strip() for part in run.split("&&"))
    docker = (ROOT / "Dockerfile").read_text()
    runs = [shlex.split(m) for m in re.findall(r"^RUN (.+)$", docker, re.M)]
    want = [w for w in shlex.split(install) if not w.startswith("-")]
    assert any([w for w in r if not w.startswith("-")] == want for r in runs), f"no RUN {install!r}"
    cmd = re.search(r"^CMD (\[.*\])$", docker, re.M)
    assert cmd and json.loads(cmd.group(1))[:2] == shlex.split(serve), (
        "CMD must be the README's serve command"
    )
    assert "--host" in cmd.group(1) and "0.0.0.0" in cmd.group(1)
    assert re.search(r"^USER (?!root)\w+", docker, re.M), "the image must not run as root"
    assert "HEALTHCHECK" in docker and "/healthz" in docker


def test_the_dockerfile_copies_everything_the_install_needs(tmp_path):
    # No Docker engine here: the build context is laid out as the Dockerfile's COPY lines lay
    # it (files into a folder, folders as named), and its `pip install .` is run as a wheel.
    import shutil
    import subprocess
    import sys

    docker = (ROOT / "Dockerfile").read_text()
    for line in re.findall(r"^COPY (.+)$", docker, re.M):
        *sources, dest = shlex.split(line)
        for src in sources:
            target = tmp_path / dest / src if dest.endswith("/") else tmp_path / dest
            if (ROOT / src).is_dir():
                shutil.copytree(ROOT / src, target, ignore=shutil.ignore_patterns("__pycache__"))
            else:
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy(ROOT / src, target)
    wheel = [sys.executable, "-m", "pip", "wheel", "--no-deps", "-w", str(tmp_path / "dist")]
    r = subprocess.run(
        [*wheel, str(tmp_path)],
        capture_output=True,
        text=True,
    )
    missing = re.findall(r"package directory '(.+?)' does not exist", r.stdout + r.stderr)
    assert r.returncode == 0, f"pip install . fails in the image (missing {missing}): {r.stderr[-500:]}"


def test_every_module_the_code_imports_is_a_runtime_dependency():
    # `pip install .` (the README's first command) must bring everything sim/ and server/
    # import; the test extras must not hide a missing runtime dependency.
    import ast
    import sys
    import tomllib
    from importlib.metadata import packages_distributions

    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    declared = {re.split(r"[<>=!~\[ ;]", d, maxsplit=1)[0].lower().replace("_", "-") for d in deps}
    owners = packages_distributions()
    missing = set()
    for path in [p for d in ("sim", "server", "reproduce") for p in (ROOT / d).glob("*.py")]:
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for name in names:
                top = name.split(".")[0]
                if top in sys.stdlib_module_names or top in ("footlab", "__future__"):
                    continue
                dists = {d.lower().replace("_", "-") for d in owners.get(top, [top])}
                # numpy/scipy etc. by name; starlette/pydantic/anyio come with fastapi
                if not dists & declared and not dists & {"starlette", "pydantic", "pydantic-core", "anyio"}:
                    missing.add(f"{top} ({path.relative_to(ROOT)})")
    assert not missing, f"imported but not in [project] dependencies: {sorted(missing)}"


def test_the_wheel_installs_one_top_level_package_footlab(tmp_path):
    # What `pip install .` puts into site-packages is the wheel's content: footlab/ and its
    # metadata, nothing named sim, server or static that another install could collide with.
    import subprocess
    import sys
    import zipfile

    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(ROOT)],
        check=True,
        capture_output=True,
    )
    (wheel,) = tmp_path.glob("footlab-*.whl")
    tops = {name.split("/")[0] for name in zipfile.ZipFile(wheel).namelist()}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"footlab"}, sorted(tops)
    names = zipfile.ZipFile(wheel).namelist()
    wanted = ("sim/design.py", "server/app.py", "static/index.html", "reproduce/report.py")
    for sub in (f"footlab/{w}" for w in wanted):
        assert sub in names, f"{sub} missing from the wheel"
    # and it imports as footlab from anywhere, with no top-level sim/server/static/reproduce
    target = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(target)
    code = (
        "import importlib.util as u, footlab, footlab.server.app; "
        f"assert footlab.__file__.startswith({str(target)!r}), footlab.__file__; "
        "assert [m for m in ('sim', 'server', 'static', 'reproduce') if u.find_spec(m)] == []"
    )
    subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env={"PYTHONPATH": str(target)}, check=True)


def test_the_public_api_docstring_examples_run():
    import doctest

    import footlab

    # the examples include Eq. 9's gains and case 1's -4.5 mm CoP difference
    result = doctest.testmod(footlab, extraglobs={"footlab": footlab}, optionflags=doctest.ELLIPSIS)
    assert result.attempted >= 8 and result.failed == 0, result


def test_import_footlab_is_light():
    # A notebook's `import footlab` loads no numerics, web server or simulator until used.
    import subprocess
    import sys

    code = (
        "import sys, footlab; heavy = [m for m in ('numba', 'scipy', 'mujoco', 'viser', 'fastapi') "
        "if m in sys.modules]; assert not heavy, heavy; footlab.BalanceParams(); "
        "assert 'footlab.sim.params' in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_the_benchmarks_use_only_names_their_helper_modules_define():
    """Every ``module.name`` a benchmark script reads from another benchmark script it imports
    (``sessions``; not an installed package of the same name, such as ``mujoco``) exists
    there: the benchmarks run outside the suite, and a renamed helper would otherwise break
    one unnoticed (``attack.py`` called a removed ``sessions.decode``)."""
    import ast
    import importlib.util

    bench = ROOT / "benchmarks"
    defined = {}
    for path in bench.glob("*.py"):
        tree = ast.parse(path.read_text())
        names = {
            n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
        }
        for n in ast.walk(tree):
            if isinstance(n, (ast.Import, ast.ImportFrom)):
                names |= {(a.asname or a.name).split(".")[0] for a in n.names}
            elif isinstance(n, ast.Assign):
                names |= {t.id for t in n.targets if isinstance(t, ast.Name)}
            elif isinstance(n, ast.AnnAssign) and isinstance(n.target, ast.Name):
                names.add(n.target.id)
        defined[path.stem] = names
    missing = []
    for path in bench.glob("*.py"):
        tree = ast.parse(path.read_text())
        local = {a.asname or a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        helpers = {m for m in local & set(defined) if importlib.util.find_spec(m) is None}  # not mujoco
        for n in ast.walk(tree):
            if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id in helpers:
                if n.attr not in defined[n.value.id]:
                    missing.append(f"{path.name}: {n.value.id}.{n.attr}")
    assert not missing, missing
