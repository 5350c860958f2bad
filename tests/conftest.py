"""Shared test settings."""

import subprocess
import sys

import pytest
from hypothesis import settings

# Derandomised: CI explores the same examples every run, so a red build is reproducible.
settings.register_profile("footlab", derandomize=True, print_blob=True)
settings.load_profile("footlab")

# The designer's kernels are compiled on their first use after an install (seconds each)
# and cached on disk. Build every size before any test runs, so that no test with a
# deadline pays for it, in a child process: compiled here, every size would stay in this
# process's memory. A failed build fails the run here, with its own message.
ALL_FEET = "from footlab.sim.design import MAX_FEET, prepare; prepare(range(1, MAX_FEET + 1))"
subprocess.run([sys.executable, "-c", ALL_FEET], check=True)


# pytest-xdist (addopts: two processes, --dist loadgroup): each file is one group, so its
# module fixtures are made once; the files that need the machine to themselves, the browser
# (software WebGL keeps a core busy), the fairness bars and the report's timings, share one
# group and so run one after the other, never beside each other.
MACHINE = {"test_lab_e2e.py", "test_lab_fairness.py", "test_reproduce.py"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        name = item.path.name
        item.add_marker(pytest.mark.xdist_group("machine" if name in MACHINE else name))
