"""The HTML viewer in a real headless Chromium (Debian's chromium, driven by Playwright).

Marked ``browser``: deselected in the quick suite, run by ``.ci/run`` (which installs both).
"""

import shutil

import numpy as np

import pytest

from polyformation.sim.simulation import run_scenario
from polyformation.viz.view import viewer_html

pytestmark = pytest.mark.browser

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="module")
def page_file(tmp_path_factory):
    res = run_scenario("hexagon-120")
    path = tmp_path_factory.mktemp("view") / "view.html"
    path.write_text(viewer_html(res, max_frames=300))
    return path


def _open(p, path, errors):
    """Headless Chromium on the page at ``path``; console and page errors go to ``errors``."""
    browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
    page = browser.new_page(viewport={"width": 1000, "height": 800})
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(path.as_uri())
    return browser, page


def test_viewer_plays_without_errors(page_file, tmp_path):
    from playwright.sync_api import sync_playwright

    errors = []
    with sync_playwright() as p:
        browser, page = _open(p, page_file, errors)
        assert page.evaluate("window.polyview.frames") == 300
        before = page.evaluate("document.getElementById('cv').toDataURL()")
        assert page.evaluate("window.polyview.frame()") == 0
        page.select_option("#speed", "8")
        page.click("#play")
        page.wait_for_function("window.polyview.frame() > 20", timeout=10_000)
        assert page.evaluate("window.polyview.playing()")
        page.click("#play")  # pause
        paused_at = page.evaluate("window.polyview.frame()")
        page.wait_for_timeout(300)
        assert page.evaluate("window.polyview.frame()") == paused_at
        after = page.evaluate("document.getElementById('cv').toDataURL()")
        assert after != before  # the drawing changed
        assert "formation" in page.inner_text("#status") or "estimation" in page.inner_text("#status")
        # scrubber to the end
        page.eval_on_selector("#scrub", "(el) => { el.value = el.max; el.dispatchEvent(new Event('input')); }")
        assert page.evaluate("window.polyview.frame()") == 299
        assert "formation phase" in page.inner_text("#status")
        # hover robot 21 (a vertex robot) and read the tooltip
        x, y = page.evaluate("window.polyview.screen(21)")
        box = page.locator("#cv").bounding_box()
        page.mouse.move(box["x"] + x, box["y"] + y)
        tip = page.inner_text("#tip")
        assert tip.startswith("robot 21: vertex robot s_1")
        x, y = page.evaluate("window.polyview.screen(30)")
        page.mouse.move(box["x"] + x, box["y"] + y)
        assert page.inner_text("#tip").startswith("robot 30: robot in chain 1")
        page.screenshot(path=str(tmp_path / "viewer.png"))
        browser.close()
    assert errors == []


def test_the_viewer_plays_a_mission_with_its_crashed_robot_marked(tmp_path):
    """A mission's page: the ring changes as robot 3 crashes and is removed; at the end the
    robot is a cross where it was last seen, and hovering it says so."""
    from playwright.sync_api import sync_playwright

    res = run_scenario("triangle-7", perturbations={"crashes": [{"robot": 3, "step": 100}]})
    path = tmp_path / "mission.html"
    path.write_text(viewer_html(res, max_frames=120))
    errors = []
    with sync_playwright() as p:
        browser, page = _open(p, path, errors)
        assert "7 robots in the ring" in page.inner_text("#status")
        page.eval_on_selector("#scrub", "(el) => { el.value = el.max; "
                              "el.dispatchEvent(new Event('input')); }")
        assert "6 robots in the ring" in page.inner_text("#status")
        x, y = page.evaluate("window.polyview.screen(3)")
        box = page.locator("#cv").bounding_box()
        page.mouse.move(box["x"] + x, box["y"] + y)
        assert page.inner_text("#tip").startswith("robot 3: left the ring")
        page.screenshot(path=str(tmp_path / "mission.png"))
        browser.close()
    assert errors == []


def test_the_live_viewer_plays_a_running_mission_as_it_goes(tmp_path):
    """``polyform view --live``'s page in Chromium, opened before a mission starts: it shows
    it is waiting, then plays the run as it goes (the scrubber grows), and once the run has
    ended its last frame is the run's last, robot for robot, the crashed robot marked."""
    import threading

    from playwright.sync_api import sync_playwright

    from polyformation.io.scenario import load_scenario
    from polyformation.viz.live import LiveView
    from polyformation.viz.view import live_viewer_html

    pytest.importorskip("foxglove", reason="the live extra (foxglove-sdk)")
    sc = load_scenario("hexagon-120")
    perturb = {"max_speed": 1.0, "crashes": [{"robot": 37, "step": 400}]}
    view = LiveView(sc, port=0, speed=200.0)  # about 5 s of wall time
    path = tmp_path / "live.html"
    path.write_text(live_viewer_html(f"ws://127.0.0.1:{view.port}", "hexagon-120 live"))
    errors, box = [], {}
    try:
        with sync_playwright() as p:
            browser, page = _open(p, path, errors)
            page.wait_for_function("window.polyview.live().connected", timeout=10_000)
            assert "waiting for ws://127.0.0.1" in page.inner_text("#status")
            assert page.evaluate("window.polyview.frames") == 0
            run = threading.Thread(target=lambda: box.update(res=run_scenario(
                sc, perturbations=perturb, progress=view.progress(None))), daemon=True)
            run.start()
            page.wait_for_function("window.polyview.frames > 5", timeout=30_000)
            early = page.evaluate("window.polyview.frames")
            assert page.inner_text("#status").startswith("live | t = ")
            page.wait_for_function("window.polyview.frames > " + str(early + 5),
                                   timeout=30_000)  # it grows as the run goes
            run.join(120)
            res = box["res"]
            view.finish(res)
            t_end = float(res.time[-1])
            page.wait_for_function(f"Math.abs(window.polyview.time() - {t_end}) < 1e-6",
                                   timeout=20_000)
            last = res.positions[-1, 0]
            for k in (0, 21, 37, 60, 119):
                got = page.evaluate(f"window.polyview.position({k})")
                assert np.allclose(got, last[k], atol=1e-9) if k != 37 else got[0] is not None
            assert "119 robots in the ring" in page.inner_text("#status")
            x, y = page.evaluate("window.polyview.screen(37)")
            b = page.locator("#cv").bounding_box()
            page.mouse.move(b["x"] + x, b["y"] + y)
            assert page.inner_text("#tip").startswith("robot 37: left the ring")
            page.mouse.move(0, 0)
            page.screenshot(path=str(tmp_path / "live.png"))
            view.close()
            page.wait_for_function("window.polyview.live().ended", timeout=10_000)
            assert page.inner_text("#status").startswith("live (ended)")
            browser.close()
    finally:
        view.close()
    assert errors == []
