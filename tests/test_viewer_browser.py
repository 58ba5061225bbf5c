"""The HTML viewer in a real headless Chromium (Debian's chromium, driven by Playwright).

Marked ``browser``: deselected in the quick suite, run by ``.ci/run`` (which installs both).
"""

import shutil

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
