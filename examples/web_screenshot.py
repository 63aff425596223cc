"""Make ``docs/img/web-view.png``: the live page of ``rxspike demo --web`` in headless Chromium.

Runs a 30-step episode of the spiking agent (the paper's horizon 20) with a page open from the
first step, waits until the page shows the end state, and saves a screenshot of the whole page::

    python examples/web_screenshot.py --out docs/img/web-view.png

Needs the web extra (Bokeh), the playwright package and Debian's /usr/bin/chromium (Playwright
drives it; no browser is downloaded).
"""

from __future__ import annotations

import argparse
import io
import os
import re
import threading
import time
from pathlib import Path

from rxspike.mountain_car.web import run_web_demo

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--no-first-run", "--disable-component-update", "--disable-sync"]


class _Address(io.StringIO):
    def __init__(self) -> None:
        super().__init__()
        self.ready, self.url = threading.Event(), ""

    def write(self, text: str) -> int:
        found = re.search(r"http://127\.0\.0\.1:\d+/", text)
        if found and not self.url:
            self.url = found.group(0)
            self.ready.set()
        return super().write(text)


def main() -> None:
    parser = argparse.ArgumentParser(description="screenshot of the live web page")
    parser.add_argument("--out", default="docs/img/web-view.png", help="PNG to write")
    parser.add_argument("--steps", type=int, default=30)
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    out = _Address()
    worker = threading.Thread(target=run_web_demo, args=(args.steps, "spiking"), kwargs={
        "seed": 0, "delay": 0.0, "start_paused": True, "exit_when_done": True, "stream": out})
    worker.start()
    out.ready.wait(120)
    target = Path(args.out)
    tmp = target.with_name(target.name + ".tmp.png")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=FLAGS)
        page = browser.new_page(viewport={"width": 1320, "height": 1000})
        page.set_default_timeout(180_000)
        page.goto(out.url)
        page.wait_for_function("() => window.Bokeh && Bokeh.documents.length > 0 && "
                               "Bokeh.documents[0].get_model_by_name('step') !== null")
        time.sleep(1.0)  # the page's session is registered: the run subscribes at step 0
        page.get_by_role("button", name="Resume").click()
        page.wait_for_function(
            "() => Bokeh.documents[0].get_model_by_name('status').text.startsWith('done')")
        page.screenshot(path=str(tmp), full_page=True)
        browser.close()
    worker.join()
    os.replace(tmp, target)
    print(f"wrote {target}")


if __name__ == "__main__":
    main()
