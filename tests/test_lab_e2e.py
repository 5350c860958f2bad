"""The lab in a real browser: Debian's chromium, driven by playwright, against the real app,
the real viser server behind the /lab/ proxy and the real MuJoCo sessions.

- Load the landing page, open the lab, change the case and an offset from the page and see
  the server-side session change; a second tab is a second session; closing it frees it.
- At 1366 x 768 and 1920 x 1080: the default view and each case's view are screenshots in
  test-artifacts/, checked automatically: the biped's projected extent (the camera the browser
  reports, the model's geometry) lies inside the canvas, and the canvas is what the panels
  leave free; each foot's CoP colour is on the feet in 3D and in the Force plate; the case
  selector, status and readout stay in view whichever tab is open; no console errors.
- Each Tour lesson's "Set up this experiment", then what the lesson promises, read from the
  page (the readout, the event log, the status line).
- Arrow keys on a focused slider move the slider, not the camera.

One browser and one app for the module; pages run side by side where they can.
"""

from __future__ import annotations

import json
import re
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from lab_client import wait_for
from live_server import live_server

from footlab.server.app import create_app
from footlab.server.camera import View, geom_corners, project
from footlab.server.content import LESSONS
from footlab.server.labcluster import LabConfig
from footlab.server.labworker import Endpoint, LabNode, WorkerConfig
from footlab.server.session import SAMPLE_DT

CHROMIUM = Path("/usr/bin/chromium")
NETWORK_NAME = "lab.test"  # the server as a classroom's machines would name it (RFC 2606's .test)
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
    f"--host-resolver-rules=MAP {NETWORK_NAME} 127.0.0.1",  # a name other machines could use, here on loopback
]
SIZES = ((1366, 768), (1920, 1080))
COLOURS = {"left": (31, 119, 180), "right": (255, 127, 14)}

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        not CHROMIUM.exists(), reason="needs Debian chromium at /usr/bin/chromium (apt-get install chromium)"
    ),
]


def sessions(base: str) -> dict:
    with urllib.request.urlopen(base + "/api/lab/sessions", timeout=5) as r:
        return json.load(r)


def control(page, label: str):
    """The input a viser label points at (element ids are random)."""
    lab = page.locator(f'label:has-text("{label}")').first
    lab.wait_for(timeout=30_000)
    return page.locator(f"[id='{lab.get_attribute('for')}']")


@pytest.fixture(scope="module")
def lab_app():
    """(lab, base URL, browser context): the real app on uvicorn with a lab in this process
    that the test holds (its ``Lab``: the sessions and the cameras the browsers report)."""
    sync_playwright = pytest.importorskip("playwright.sync_api").sync_playwright
    node = LabNode(WorkerConfig(max_sessions=6))
    app = create_app(lab=LabConfig(endpoints=(Endpoint(0, node.control_url, node.token),)))
    try:
        with live_server(app) as base, sync_playwright() as p:
            ctx = p.chromium.launch_persistent_context(
                tempfile.mkdtemp(prefix="footlab-chromium-"),
                executable_path=str(CHROMIUM),
                args=ARGS,
                viewport={"width": 1400, "height": 900},
            )
            try:
                yield node.lab, base, ctx
            finally:
                ctx.close()
    finally:
        node.stop()


class Tab:
    """A lab page, its console errors, and its server-side view (Scene, Panels, session)."""

    def __init__(self, lab, base: str, ctx, size: tuple[int, int]) -> None:
        self.lab, self.size = lab, size
        before = set(lab.views)
        self.page = ctx.new_page()
        self.page.set_viewport_size({"width": size[0], "height": size[1]})
        self.errors: list[str] = []
        self.page.on("console", lambda m: m.type == "error" and self.errors.append(m.text))
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.goto(base + "/lab/")
        self.page.locator("canvas").first.wait_for(timeout=30_000)
        control(self.page, "Controller case")
        self.view = wait_for(lambda: next((v for k, v in lab.views.items() if k not in before), None), 20)
        assert self.view is not None, "the page got no lab session"
        self.session = self.view.session
        # Headless chromium renders WebGL in software, and viser says so in a notification over
        # the canvas; a lecturer's browser has a GPU. Close it so the screenshots show the scene.
        close = self.page.locator(".mantine-Notification-root button")
        if wait_for(lambda: close.count() > 0, 5):
            close.first.click()

    def camera(self) -> tuple[View, int, int]:
        c = self.view.client.camera
        view = View(tuple(c.position), tuple(c.look_at), float(c.fov), tuple(c.up_direction))
        return view, int(c.image_width), int(c.image_height)

    def framed(self) -> bool:
        """The browser's camera is the preset the server set (the view is settled)."""
        v = self.view.panels._view
        if v is None:
            return False
        view, w, h = self.camera()
        return (w, h) == self.view.panels._canvas and np.allclose(view.position, v[1].position, atol=1e-3)

    def rect(self, selector: str) -> dict:
        loc = self.page.locator(selector).first
        loc.wait_for(timeout=10_000)
        return loc.bounding_box()

    def shot(self, name: str) -> np.ndarray:
        from PIL import Image

        ARTIFACTS.mkdir(exist_ok=True)
        path = ARTIFACTS / f"lab-{self.size[0]}-{name}.png"
        self.page.screenshot(path=str(path))
        return np.asarray(Image.open(path).convert("RGB")).astype(int)


def colour_pixels(img: np.ndarray, box: tuple[float, float, float, float], rgb) -> int:
    """Pixels of ``rgb``'s hue (within 15°), strongly saturated, inside ``box`` (x0, y0, x1, y1).
    By hue, not RGB distance: the scene's lighting shades a marker darker or lighter, and the
    feet's pale tints (saturation below 0.45) do not count."""
    import colorsys

    x0, y0, x1, y1 = (int(round(v)) for v in box)
    crop = img[max(0, y0) : max(0, y1), max(0, x0) : max(0, x1)].reshape(-1, 3) / 255.0
    if not len(crop):
        return 0
    mx, mn = crop.max(1), crop.min(1)
    sat = np.where(mx > 0, (mx - mn) / np.maximum(mx, 1e-9), 0)
    r, g, b = crop.T
    d = np.maximum(mx - mn, 1e-9)
    hue = np.where(mx == r, ((g - b) / d) % 6, np.where(mx == g, (b - r) / d + 2, (r - g) / d + 4)) * 60
    h0 = colorsys.rgb_to_hsv(*(np.array(rgb) / 255.0))[0] * 360
    near = np.abs((hue - h0 + 180) % 360 - 180) < 15
    return int((near & (sat > 0.45) & (mx > 0.3)).sum())


def check_view(tab: Tab, img: np.ndarray, what: str) -> None:
    """The whole biped inside the canvas; the canvas between the panels; markers' colours."""
    view, w, h = tab.camera()
    canvas = tab.rect("canvas")
    assert (round(canvas["width"]), round(canvas["height"])) == (w, h), (canvas, w, h)
    left = tab.page.get_by_role("tab", name="Force plate").bounding_box()
    right = tab.page.locator('label:has-text("Controller case")').first.bounding_box()
    assert left["x"] + left["width"] <= canvas["x"] + 1, "the left panel must not cover the canvas"
    assert right["x"] >= canvas["x"] + canvas["width"] - 1, "the control panel must not cover the canvas"
    m, d = tab.session.sim.model, tab.session.sim.data
    px, z = project(geom_corners(m, d, "body"), view, w, h)
    assert (z > 0).all() and px.min() >= 0 and px[:, 0].max() <= w and px[:, 1].max() <= h, (
        f"{what}: the biped spans x {px[:, 0].min():.0f}..{px[:, 0].max():.0f}, y {px[:, 1].min():.0f}.."
        f"{px[:, 1].max():.0f} of a {w} x {h} canvas"
    )
    for j, foot in enumerate(("left", "right")):
        feet, _ = project(geom_corners(m, d, "feet")[8 * j : 8 * j + 8], view, w, h)
        x0, y0 = feet.min(0) + (canvas["x"], canvas["y"]) - 6
        x1, y1 = feet.max(0) + (canvas["x"], canvas["y"]) + 6
        n = colour_pixels(img, (x0, y0, x1, y1), COLOURS[foot])
        assert n >= 20, (
            f"{what}: {foot} foot at ({x0:.0f}, {y0:.0f})-({x1:.0f}, {y1:.0f}): {n} pixels of its CoP colour"
        )
    # The Force plate's CoP dots, read in one go: its SVG is replaced at the plot rate.
    dots = tab.page.evaluate(
        "[...document.querySelectorAll(\"svg[viewBox^='0 0 400'] circle[r='7']\")]"
        ".map(c => { const b = c.getBoundingClientRect(); return [b.x, b.y, b.width, b.height]; })"
    )
    assert len(dots) == 2, f"{what}: {len(dots)} CoP dots on the Force plate"
    for foot, (x, y, bw, bh) in zip(("left", "right"), dots):
        n = colour_pixels(img, (x, y, x + bw, y + bh), COLOURS[foot])
        assert n >= 0.3 * bw * bh, f"{what}: the Force plate's {foot} dot has {n} pixels of its colour"


def test_lab_in_a_real_browser(lab_app):
    _, base, ctx = lab_app
    page = ctx.new_page()
    try:
        page.goto(base + "/")
        page.get_by_role("link", name="Open the lab").click()
        page.wait_for_url("**/lab/")
        page.locator("canvas").first.wait_for(timeout=30_000)
        case = control(page, "Controller case")
        row = wait_for(lambda: sessions(base)["sessions"], 15.0)
        assert len(row) == 1 and row[0]["case"] == "coupled", row
        first = row[0]["id"]

        case.click()
        page.get_by_role("option", name="sum", exact=True).click()
        got = wait_for(lambda: [s for s in sessions(base)["sessions"] if s["case"] == "sum"], 15.0)
        assert got, f"the page's case change did not reach the session: {sessions(base)}"

        thumb = control(page, "Right offset").locator('[role="slider"]')
        assert float(thumb.get_attribute("aria-valuenow")) == -0.5, "the paper's -0.5 N m by default"
        thumb.focus()
        for _ in range(4):  # 4 steps of 0.05 N m: -0.5 -> -0.3 (each key press is a page round trip)
            thumb.press("ArrowRight")
        got = wait_for(
            lambda: [s for s in sessions(base)["sessions"] if abs(s["offsets"][1] + 0.3) < 1e-6], 15.0
        )
        assert got, f"the page's offset did not reach the sim: {sessions(base)}"
        t0 = got[0]["sim_time"]
        assert wait_for(lambda: sessions(base)["sessions"][0]["sim_time"] > t0 + 0.5, 15.0), (
            "the sim must run on"
        )

        other = ctx.new_page()
        other.goto(base + "/lab/")
        control(other, "Controller case")
        rows = wait_for(lambda: len(sessions(base)["sessions"]) == 2 and sessions(base)["sessions"], 15.0)
        assert rows, "a second tab must get a second session"
        second = next(s for s in rows if s["id"] != first)
        assert second["case"] == "coupled" and second["offsets"] == [0.0, -0.5]
        assert next(s for s in rows if s["id"] == first)["case"] == "sum"
        other.close()
        assert wait_for(lambda: len(sessions(base)["sessions"]) == 1, 5.0), "a closed tab frees its session"
    finally:
        page.close()
        wait_for(lambda: not sessions(base)["sessions"], 5)


def test_a_watch_link_follows_the_session_read_only(lab_app):
    """A lecturer opens a session's watch link in a second page: it shows that session's
    scene and readouts live, follows a case change made in the first page, and has no
    controls that would change it."""
    _, base, ctx = lab_app
    page = ctx.new_page()
    watcher = ctx.new_page()
    try:
        page.set_viewport_size({"width": 1366, "height": 768})
        page.goto(base + "/lab/")
        case = control(page, "Controller case")
        row = wait_for(lambda: sessions(base)["sessions"], 15.0)
        assert len(row) == 1, row
        page.get_by_role("tab", name="Display").click()  # the page shows its own watch link
        link = page.locator(f'a[href$="{row[0]["watch_url"]}"]')
        link.first.wait_for(timeout=10_000)
        assert link.first.get_attribute("href") == base + row[0]["watch_url"]
        watcher.set_viewport_size({"width": 1920, "height": 1080})
        watcher.goto(base + row[0]["watch_url"])
        watcher.locator("canvas").first.wait_for(timeout=30_000)
        status = watcher.get_by_text(re.compile(r"case\s+4 coupled"))
        status.first.wait_for(timeout=30_000)
        assert wait_for(lambda: sessions(base)["sessions"][0]["viewers"] == 1, 15.0), sessions(base)
        assert watcher.locator('label:has-text("Controller case")').count() == 0, (
            "a watch page has no controls"
        )

        case.click()
        page.get_by_role("option", name="difference", exact=True).click()
        # First the session, then its watcher: a failure says which of the two did not follow.
        moved = wait_for(lambda: sessions(base)["sessions"][0]["case"] == "difference", 15.0)
        assert moved, f"the page's case change did not reach the session: {sessions(base)}"
        watcher.get_by_text(re.compile(r"case\s+2 difference")).first.wait_for(timeout=30_000)
        close = watcher.locator(".mantine-Notification-root button")  # software WebGL's notice
        if wait_for(lambda: close.count() > 0, 5):
            close.first.click()
        ARTIFACTS.mkdir(exist_ok=True)
        watcher.screenshot(path=str(ARTIFACTS / "lab-1920-watch.png"))
    finally:
        watcher.close()
        page.close()
        wait_for(lambda: not sessions(base)["sessions"], 5)


def test_the_watch_link_and_its_qr_code_name_the_address_the_page_was_opened_at(lab_app):
    """Opened by a name other machines use, the Display tab's watch link is at that name and
    has its QR code; opened at 127.0.0.1 (which on a phone names the phone), the link says
    how to get one that works, and has no QR code."""
    _, base, ctx = lab_app
    port = base.rsplit(":", 1)[1]
    for origin, other_machines in ((f"http://{NETWORK_NAME}:{port}", True), (base, False)):
        page = ctx.new_page()
        try:
            page.set_viewport_size({"width": 1366, "height": 768})
            page.goto(origin + "/lab/")
            control(page, "Controller case")
            page.get_by_role("tab", name="Display").click()
            link = page.locator('a[href*="/lab/watch/"]')
            link.first.wait_for(timeout=15_000)
            assert link.first.get_attribute("href").startswith(origin + "/lab/watch/"), origin
            page.get_by_role("tab", name="Export").wait_for(timeout=15_000)  # built after the link
            note = page.get_by_text("Only this computer can open it")
            assert (note.count() > 0) is not other_machines, origin
            qr = page.locator("svg.segno")
            if other_machines:
                qr.first.wait_for(timeout=15_000)
            assert qr.count() == (1 if other_machines else 0), origin
        finally:
            page.close()
        wait_for(lambda: not sessions(base)["sessions"], 5)


def test_views_and_cases_at_a_projectors_resolutions(lab_app):
    """One page, resized from 1366 x 768 to 1920 x 1080 (the view is framed again for the new
    canvas); at each size the default view, then each paper case after 8 s of sim time;
    case 3 when both feet rock (~3.4 s), since one lifts soon after and the biped falls and
    the lab stops."""
    lab, base, ctx = lab_app
    tab = Tab(lab, base, ctx, SIZES[0])
    s = tab.session
    try:
        for size in SIZES:
            tab.size = size
            tab.page.set_viewport_size({"width": size[0], "height": size[1]})
            assert wait_for(
                lambda: tab.framed() and tab.camera()[1:] == tuple(tab.view.panels._canvas), 15
            ), size
            tab.page.get_by_role("tab", name="Lab").click()
            s.setup("coupled", (0.0, -0.5))
            time.sleep(1.5)
            check_view(tab, tab.shot("default"), f"{size} default")
            in_view(tab)
            for case, seconds in (("sum", 8.0), ("difference", 8.0), ("independent", None), ("coupled", 8.0)):
                control(tab.page, "Controller case").click()
                tab.page.get_by_role("option", name=case, exact=True).click()
                assert wait_for(lambda case=case: s.case == case, 5), case
                # The picture is of a state, not of a pace: the paused session is stepped
                # (as Step does, a plot sample each) to it, not waited for in real time.
                s.reset()
                s.set_paused(True)
                t0 = s.sim.t
                if seconds is None:  # case 3: the moment both feet rock, before one lifts
                    rocking = {"left": "heel", "right": "toe"}
                    while s.frame().contact != rocking and s.sim.t < t0 + 30:
                        s.step(SAMPLE_DT)
                    assert s.frame().contact == rocking, (case, s.frame().contact)
                else:
                    while s.sim.t < t0 + seconds - 1e-9:
                        s.step(SAMPLE_DT)
                time.sleep(0.8)  # the last frames reach the page
                check_view(tab, tab.shot(case), f"{size} {case} at {s.sim.t - t0:.1f} s")
                s.set_paused(False)
        assert not tab.errors, f"console errors {tab.errors}"
    finally:
        tab.page.close()


TOP = """() => {
  const r = e => { if (!e) return null; const b = e.getBoundingClientRect(); return [b.y, b.y + b.height]; };
  return {
    case: r([...document.querySelectorAll('label')].find(l => l.textContent.includes('Controller case'))),
    status: r([...document.querySelectorAll('p')].find(p => p.textContent.startsWith('t = '))),
    readout: r(document.querySelector('.footlab-readout')),
  };
}"""


def in_view(tab: Tab) -> None:
    """The case selector, status and readout in view with every tab of the control panel."""
    for name in ("Lab", "Gains", "Tour", "Display", "Export"):
        tab.page.get_by_role("tab", name=name).click()
        time.sleep(0.3)
        top = wait_for(lambda: (t := tab.page.evaluate(TOP)) and all(t.values()) and t, 5)  # read in one go
        for what, span in top.items():
            assert span and span[0] >= 0 and span[1] <= tab.size[1], (
                f"{tab.size} {name} tab: {what} at {span}"
            )
    tab.page.get_by_role("tab", name="Lab").click()


PROMISES = {  # what each lesson's text says happens, read from the page
    0: ("readout", lambda text, s: re.search(r"left CoP −7\.\d+ mm.*right CoP \+7\.\d+ mm", text, re.S)),
    1: (
        "readout",
        lambda text, s: abs(s.frame().cop["left"] - s.frame().cop["right"]) < 5e-4 and "θ −5.9" in text,
    ),
    2: (
        "events",
        lambda text, s: "left toe lifts (on its heel)" in text and "right heel lifts (on its toe)" in text,
    ),
    3: ("readout", lambda text, s: max(abs(v) for v in s.frame().cop.values()) < 5e-4),
    4: ("events", lambda text, s: "left CoP at its heel edge" in text),
    5: ("status", lambda text, s: "Stopped:" in text and "cannot stand" in text),
}
WITHIN = {0: 8.0, 1: 8.0, 2: 5.0, 3: 8.0, 4: 5.0, 5: 4.0}  # s of sim time
# A settling promise is read once it has had time to settle (right after a reset the CoPs
# are those of quiet stance, before the offsets act).
AFTER = {0: 6.0, 1: 6.0, 3: 6.0}


@pytest.fixture(scope="module")
def tab1366(lab_app):
    """One page at 1366 x 768 for the tests that need no fresh session (a page load is slow)."""
    tab = Tab(*lab_app, SIZES[0])
    yield tab
    tab.page.close()


def test_each_lesson_sets_up_its_experiment_and_the_promise_shows(tab1366):
    tab = tab1366
    page, s = tab.page, tab.session
    s.set_time_scale(2.0)  # the lessons' seconds are sim time: twice as fast as the lecture
    try:
        page.get_by_role("tab", name="Tour").click()
        for i, les in enumerate(LESSONS):
            assert wait_for(lambda les=les: page.get_by_text(les["title"]).count() > 0, 5), les["title"]
            page.get_by_role("button", name="Set up this experiment").click()
            st = les["setup"]
            assert wait_for(lambda st=st: s.case == st["case"] and s.offsets == tuple(st["offsets"]), 5), (
                i,
                s.case,
            )
            t0 = s.sim.t
            where, promise = PROMISES[i]

            def text(where=where) -> str:
                if where == "readout":
                    return page.locator(".footlab-readout").first.inner_text()
                if where == "events":
                    return page.locator("p", has_text="Events (sim time)").first.inner_text()
                return page.locator("p", has_text=re.compile(r"^t = ")).first.locator("xpath=..").inner_text()

            def kept(promise=promise, text=text, t0=t0, i=i) -> bool:
                settled = s.sim.t >= t0 + AFTER.get(i, 0.0)
                return (settled and bool(promise(text(), s))) or s.sim.t > t0 + WITHIN[i] + 1.0

            assert wait_for(kept, 30) and promise(text(), s), (
                f"lesson {i + 1}: {text()!r} at t = {s.sim.t - t0:.1f} s"
            )
            assert s.sim.t <= t0 + WITHIN[i] + 1.0, f"lesson {i + 1}'s promise took {s.sim.t - t0:.1f} s"
            tab.shot(f"lesson-{i + 1}")
            page.get_by_role("button", name="Next lesson").click()
        assert not tab.errors, tab.errors
    finally:
        s.set_time_scale(1.0)
        s.reset()


def test_arrow_keys_on_a_slider_move_the_slider_not_the_camera(tab1366):
    tab = tab1366
    page = tab.page
    page.get_by_role("tab", name="Lab").click()
    tab.view.panels.set_view("Whole body")
    try:
        assert wait_for(tab.framed, 15)
        before = np.array(tab.camera()[0].position)
        thumb = control(page, "Push size").locator('[role="slider"]')
        start = float(thumb.get_attribute("aria-valuenow"))
        thumb.focus()
        for _ in range(4):
            thumb.press("ArrowRight")
        assert wait_for(lambda: float(thumb.get_attribute("aria-valuenow")) == start + 4, 5), "4 steps of 1 N"
        time.sleep(0.8)
        assert np.allclose(tab.camera()[0].position, before, atol=1e-3), "the arrows turned the camera"
        # The same keys on the page (nothing focused) still turn the camera: the check can fail.
        page.evaluate("document.activeElement && document.activeElement.blur()")
        page.keyboard.down("ArrowRight")
        time.sleep(0.4)
        page.keyboard.up("ArrowRight")
        assert wait_for(lambda: not np.allclose(tab.camera()[0].position, before, atol=1e-2), 5), (
            "keys on the page move the view"
        )
    finally:
        tab.view.panels.set_view("Whole body")


def test_the_plots_draw_their_float32_series(tab1366):
    """A plot's data go as float32 (``wire.PLOT_DTYPE``, half of viser's bytes): the browser
    draws the CoP plot's left and right series from them, each in its foot's colour."""
    tab = tab1366
    page, s = tab.page, tab.session
    # Case coupled from rest, with the paper's -0.5 N m on the right ankle: for its first
    # seconds the two CoPs part (then the design brings them together, one line over the other).
    s.set_time_scale(1.0)
    s.setup("coupled", (0.0, -0.5))  # both feet on the ground, reset, running
    page.get_by_role("tab", name="Plots").click()
    try:
        canvases = page.locator(".uplot canvas")
        assert wait_for(lambda: canvases.count() >= 3, 15), "three plots"
        ro = tab.view.panels.readouts
        assert wait_for(lambda: s.sim.t > 1.5 and len(ro.plot_cop.data[0]) > 20, 15), "the plots have data"
        assert all(x.dtype == np.float32 for x in ro.plot_cop.data), [x.dtype for x in ro.plot_cop.data]
        img = tab.shot("plots")
        box = canvases.first.bounding_box()
        corners = (box["x"], box["y"], box["x"] + box["width"], box["y"] + box["height"])
        drawn = {foot: colour_pixels(img, corners, rgb) for foot, rgb in COLOURS.items()}
        assert all(n > 40 for n in drawn.values()), f"series pixels in the CoP plot: {drawn}"
    finally:
        page.get_by_role("tab", name="Force plate").click()
