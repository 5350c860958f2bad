"""Shared test settings."""

import importlib.util
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from hypothesis import settings

# Derandomised: CI explores the same examples every run, so a red build is reproducible.
settings.register_profile("footlab", derandomize=True, print_blob=True)
settings.load_profile("footlab")

# The designer's kernels are compiled on their first use after an install (seconds each)
# and cached on disk. Build every size before any test runs, for the copy of `sim` this
# process imports and for the installed one that `footlab serve` subprocesses import (run
# from outside the checkout, it may be another file), so no test with a deadline pays for
# it. In child processes: compiled here, every size would stay in this process's memory.
ALL_FEET = "from sim.design import MAX_FEET, prepare; prepare(range(1, MAX_FEET + 1))"
ours = str(Path(importlib.util.find_spec("sim").origin).resolve().parent.parent)
with tempfile.TemporaryDirectory() as elsewhere:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    for extra in ({"PYTHONPATH": ours}, {}):
        subprocess.run([sys.executable, "-c", ALL_FEET], cwd=elsewhere, env={**env, **extra}, check=False)
