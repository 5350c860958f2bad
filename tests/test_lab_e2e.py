"""The lab in a real browser: Debian's chromium, driven by playwright, against the real app,
the real viser server behind the /lab/ proxy and the real MuJoCo sessions.

Load the landing page, open the lab, see the 3D canvas and the GUI, change the case and an
offset from the page and see the server-side session change; a second tab is a second,
independent session; closing it frees it. A screenshot is saved in test-artifacts/.
"""

from __future__ import annotations

import json
import tempfile
import time
import urllib.request
from pathlib import Path

import pytest
from live_server import live_server

from footlab.server.app import create_app
from footlab.server.lab import LabConfig

CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = Path(__file__).resolve().parent.parent / "test-artifacts"
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        not CHROMIUM.exists(), reason="needs Debian chromium at /usr/bin/chromium (apt-get install chromium)"
    ),
]


def sessions(base: str) -> dict:
    with urllib.request.urlopen(base + "/api/lab/sessions", timeout=5) as r:
        return json.load(r)


def poll(fn, timeout: float = 15.0):
    """fn() until it returns something truthy (then that), or the last value at timeout."""
    end = time.monotonic() + timeout
    while True:
        v = fn()
        if v or time.monotonic() > end:
            return v
        time.sleep(0.1)


def control(page, label: str):
    """The input a viser label points at (element ids are random)."""
    lab = page.locator(f'label:has-text("{label}")').first
    lab.wait_for(timeout=30_000)
    return page.locator(f"[id='{lab.get_attribute('for')}']")


def test_lab_in_a_real_browser():
    sync_playwright = pytest.importorskip("playwright.sync_api").sync_playwright
    app = create_app(lab=LabConfig(max_sessions=4))
    with live_server(app) as base, sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            tempfile.mkdtemp(prefix="footlab-chromium-"),
            executable_path=str(CHROMIUM),
            args=ARGS,
            viewport={"width": 1400, "height": 900},
        )
        try:
            page = ctx.new_page()
            page.goto(base + "/")
            page.get_by_role("link", name="Open the lab").click()
            page.wait_for_url("**/lab/")
            page.locator("canvas").first.wait_for(timeout=30_000)
            case = control(page, "Controller case")
            row = poll(lambda: sessions(base)["sessions"])
            assert len(row) == 1 and row[0]["case"] == "coupled", row
            first = row[0]["id"]

            case.click()
            page.get_by_role("option", name="sum", exact=True).click()
            got = poll(lambda: [s for s in sessions(base)["sessions"] if s["case"] == "sum"])
            assert got, f"the page's case change did not reach the session: {sessions(base)}"

            thumb = control(page, "Right offset").locator('[role="slider"]')
            assert float(thumb.get_attribute("aria-valuenow")) == -0.5, "the paper's -0.5 N m by default"
            thumb.focus()
            for _ in range(20):  # 20 steps of 0.05 N m: -0.5 -> +0.5
                thumb.press("ArrowRight")
            got = poll(lambda: [s for s in sessions(base)["sessions"] if abs(s["offsets"][1] - 0.5) < 1e-6])
            assert got, f"the page's offset did not reach the sim: {sessions(base)}"
            t0 = got[0]["sim_time"]
            assert poll(lambda: sessions(base)["sessions"][0]["sim_time"] > t0 + 0.5), "the sim must run on"

            # A second tab: its own session, untouched by the first tab's settings.
            other = ctx.new_page()
            other.goto(base + "/lab/")
            control(other, "Controller case")
            rows = poll(lambda: len(sessions(base)["sessions"]) == 2 and sessions(base)["sessions"])
            assert rows, "a second tab must get a second session"
            second = next(s for s in rows if s["id"] != first)
            assert second["case"] == "coupled" and second["offsets"] == [0.0, -0.5]
            assert next(s for s in rows if s["id"] == first)["case"] == "sum"

            page.bring_to_front()
            time.sleep(1.0)  # a few scene updates after the changes
            ARTIFACTS.mkdir(exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "lab-e2e.png"))

            other.close()
            assert poll(lambda: len(sessions(base)["sessions"]) == 1, timeout=5.0), (
                "a closed tab frees its session"
            )
        finally:
            ctx.close()
