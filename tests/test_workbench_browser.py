"""A real browser (Debian's chromium through Playwright) on the served workbench: the scene is drawn,
moving the plate-speed slider in the page changes the simulation's plate speed, and a reloaded page
gets the current scene back. Saves the screenshot as docs/screenshot.png."""
from __future__ import annotations

import io
import os
import socket
import time
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run"]
# the README's screenshot: ARRESTER_SCREENSHOT=docs/screenshot.png python -m pytest tests/test_workbench_browser.py
SCREENSHOT_ENV = "ARRESTER_SCREENSHOT"

pytestmark = pytest.mark.skipif(not os.path.exists(CHROMIUM), reason=f"chromium not found at {CHROMIUM}")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def canvas_variance(page) -> float:
    """Pixel variance of the 3-D canvas (0 for a blank canvas)."""
    import cv2
    bb = page.locator("canvas").first.bounding_box()
    png = page.screenshot(clip={"x": bb["x"], "y": bb["y"], "width": min(bb["width"], 900),
                                "height": bb["height"]})
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)
    return float(img.astype(np.float64).var())


def wait_drawn(page, timeout=30.0) -> float:
    end = time.monotonic() + timeout
    var = 0.0
    while time.monotonic() < end:
        var = canvas_variance(page)
        if var > 50.0:
            return var
        time.sleep(0.5)
    return var


def test_page_draws_scene_and_slider_reaches_simulation(tmp_path):
    playwright = pytest.importorskip("playwright.sync_api")
    from workbench.app import SCENES, WorkbenchApp, make_controller

    if not SCENES["tiny"][1].exists():
        pytest.skip("embedded tiny bed missing")
    ctl = make_controller(scene="tiny", work_dir=tmp_path / "work", threads=1)
    app = WorkbenchApp(ctl, port=free_port()).start()
    try:
        ctl.wait_for(lambda f: f.phase == "ready" and f.n_clumps > 0, 60)
        with playwright.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 850})
            page.goto(f"http://127.0.0.1:{app.port}")
            page.wait_for_selector("canvas", timeout=30000)
            t0 = time.monotonic()
            assert wait_drawn(page) > 50.0, "the 3-D canvas stayed blank"
            print("drawn", time.monotonic() - t0)

            before = ctl.applied["plate_velocity"]
            slider = page.get_by_role("slider").first  # Test tab, Settings: plate speed
            slider.click()
            for _ in range(12):
                slider.press("ArrowRight")
            end = time.monotonic() + 15
            while ctl.applied["plate_velocity"] <= before + 1e-9 and time.monotonic() < end:
                time.sleep(0.1)
            after = ctl.applied["plate_velocity"]
            assert after > before, "moving the slider in the page did not reach the simulation"
            assert after == pytest.approx(app.plate_speed_slider.value * 1e-3)
            box = {}
            ctl.call(lambda t: box.setdefault("v", t.cfg.plate_velocity))
            while "v" not in box:
                time.sleep(0.02)
            assert box["v"] == pytest.approx(after)

            t0 = time.monotonic()
            ctl.press()
            ctl.wait_for(lambda f: f.phase == "done", 60)
            time.sleep(1.0)
            print("press", time.monotonic() - t0)
            close = page.locator(".mantine-Notification-closeButton")
            if close.count():
                close.first.click()  # the "software WebGL" notice
                time.sleep(0.5)
            shot = Path(os.environ.get(SCREENSHOT_ENV) or tmp_path / "screenshot.png")
            shot.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(shot))
            assert shot.stat().st_size > 10000

            page.reload()  # a browser that reconnects gets the current scene
            page.wait_for_selector("canvas", timeout=30000)
            assert wait_drawn(page) > 50.0, "the reloaded page did not get the scene back"
            assert "done" in page.content()
            browser.close()
    finally:
        app.stop()
