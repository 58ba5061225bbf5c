"""The README's picture of the live viewer: hexagon-120 with a crash, served live
(``polyform run ... --live``) and played by ``polyform view --live``'s page in headless
Chromium, caught while the ring re-forms after robot 37 is removed.

    python examples/live/screenshot.py docs/images/live-view.png

Needs the live and browser extras and Debian's chromium (what the browser tests use).
"""

import shutil
import sys
import threading
from pathlib import Path
from tempfile import TemporaryDirectory

from playwright.sync_api import sync_playwright

from polyformation.io.scenario import load_scenario
from polyformation.sim.simulation import run_scenario
from polyformation.viz.live import LiveView
from polyformation.viz.view import live_viewer_html


def main(out: str, at: float = 250.0) -> None:
    sc = load_scenario("hexagon-120")
    view = LiveView(sc, port=0, speed=10.0)
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    try:
        with TemporaryDirectory() as tmp, sync_playwright() as p:
            page_file = Path(tmp) / "live.html"
            page_file.write_text(live_viewer_html(f"ws://127.0.0.1:{view.port}",
                                                  "hexagon-120, robot 37 crashes at 20 s"))
            browser = p.chromium.launch(executable_path=chromium,
                                        args=["--headless", "--no-sandbox", "--disable-gpu"])
            page = browser.new_page(viewport={"width": 800, "height": 790})
            page.goto(page_file.as_uri())
            page.wait_for_function("window.polyview.live().connected", timeout=10_000)
            threading.Thread(target=lambda: run_scenario(sc, perturbations={
                "max_speed": 1.0, "crashes": [{"robot": 37, "step": 400}]},
                progress=view.progress(None)), daemon=True).start()
            page.wait_for_function(f"window.polyview.frames > 0 && window.polyview.time() > {at}",
                                   timeout=120_000)
            page.screenshot(path=out)
            browser.close()
    finally:
        view.close()
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "live-view.png")
