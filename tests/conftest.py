"""Shared test settings."""

import subprocess
import sys
from collections import Counter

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


# pytest-xdist (addopts: three processes, --dist loadgroup, groups handed out in collection
# order): each file is one group, so its module fixtures are made once. The longest are
# collected first, so that none of them starts last and finishes alone. The browser's file
# (it mostly waits on the page, while software WebGL keeps a core busy) is the longest and
# shares its process with the fairness bars, which run after it, once the other two
# processes have most likely finished: their real-time factors want the cores to themselves.
LONGEST_FIRST = ("test_lab_e2e.py", "test_lab_fairness.py", "test_reproduce.py", "test_deploy_nginx.py")
TOGETHER = {"test_lab_e2e.py": "browser", "test_lab_fairness.py": "browser"}


def pytest_collection_modifyitems(config, items):
    # pytest-xdist schedules by node id: of several items with one id, it runs one, silently.
    dupes = sorted(i for i, n in Counter(item.nodeid for item in items).items() if n > 1)
    if dupes:
        raise pytest.UsageError(f"tests share a node id (pytest-xdist would run one of each): {dupes}")
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: a file's order stays
    for item in items:
        name = item.path.name
        item.add_marker(pytest.mark.xdist_group(TOGETHER.get(name, name)))
