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
    for path in [*(ROOT / "sim").glob("*.py"), *(ROOT / "server").glob("*.py")]:
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for name in names:
                top = name.split(".")[0]
                if top in sys.stdlib_module_names or top in ("sim", "server", "static", "__future__"):
                    continue
                dists = {d.lower().replace("_", "-") for d in owners.get(top, [top])}
                # numpy/scipy etc. by name; starlette/pydantic/anyio come with fastapi
                if not dists & declared and not dists & {"starlette", "pydantic", "pydantic-core", "anyio"}:
                    missing.add(f"{top} ({path.relative_to(ROOT)})")
    assert not missing, f"imported but not in [project] dependencies: {sorted(missing)}"
