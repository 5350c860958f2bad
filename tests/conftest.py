"""Shared test settings."""

import os
import subprocess
import sys
import tempfile

from hypothesis import settings

from sim.design import MAX_FEET, prepare

# Derandomised: CI explores the same examples every run, so a red build is reproducible.
settings.register_profile("footlab", derandomize=True, print_blob=True)
settings.load_profile("footlab")

# The designer's kernels are compiled on their first use after an install (seconds each)
# and cached on disk. Build every size before any test runs, here and for the installed
# copy that `footlab serve` subprocesses import (run from outside the checkout, it may be a
# different file than this process's `sim`), so no test with a deadline pays for it.
ALL_FEET = "from sim.design import MAX_FEET, prepare; prepare(range(1, MAX_FEET + 1))"
prepare(range(1, MAX_FEET + 1))
with tempfile.TemporaryDirectory() as elsewhere:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    subprocess.run([sys.executable, "-c", ALL_FEET], cwd=elsewhere, env=env, check=False)
