"""What the live web page costs a run: one spiking Mountain Car episode three ways, in one run.

* ``no_web``: the episode alone (``run_mountain_car``), the baseline;
* ``server_no_page``: the same episode under ``run_web_demo`` with its server up and nobody on
  the page (the step stream feeds the frames; the spike and edge streams are not subscribed);
* ``subscribed_page``: the same episode with a page open in headless Chromium (Debian's
  /usr/bin/chromium driven by Playwright) from before the first step, so the raster's spike
  stream and the edge's message stream are subscribed and every step is sent to the browser.

Each time is the episode loop's own wall time (``EpisodeResult.wall_s``), ``--delay`` 0. The
baseline runs first and again last (``no_web_again``) to show the drift of a shared machine.
``--json`` prints one JSON object (``--json-out FILE`` writes it); ``--steps`` and ``--horizon``
default to the paper's 100 and 20.
"""

from __future__ import annotations

import argparse
import io
import os
import re
import threading
import time
from pathlib import Path

from rxspike._args import add_json_flags, emit_json
from rxspike.mountain_car.experiment import make_controller, run_mountain_car

CHROMIUM = Path("/usr/bin/chromium")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--no-first-run", "--disable-component-update", "--disable-sync"]


class _Address(io.StringIO):
    """The demo's output; ``url`` is set once the address line is written."""

    def __init__(self) -> None:
        super().__init__()
        self.ready = threading.Event()
        self.url = ""

    def write(self, text: str) -> int:
        found = re.search(r"http://127\.0\.0\.1:\d+/", text)
        if found and not self.url:
            self.url = found.group(0)
            self.ready.set()
        return super().write(text)


def _no_web(steps: int, horizon: int) -> float:
    agent = make_controller("spiking", horizon=horizon)
    return run_mountain_car(agent, steps, progress=False).wall_s


def _web(steps: int, horizon: int, page: bool) -> tuple[float, int]:
    from rxspike.mountain_car.web import run_web_demo

    out = _Address()
    box: dict = {}

    def run() -> None:
        box["result"] = run_web_demo(steps, make_controller("spiking", horizon=horizon),
                                     horizon=horizon, delay=0.0, start_paused=page,
                                     exit_when_done=True, stream=out)

    worker = threading.Thread(target=run)
    worker.start()
    out.ready.wait(120)
    drawn = 0
    if page:
        from playwright.sync_api import sync_playwright

        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
            tab = browser.new_page(viewport={"width": 1300, "height": 1000})
            tab.set_default_timeout(120_000)
            tab.goto(out.url)
            tab.wait_for_function("() => window.Bokeh && Bokeh.documents.length > 0 && "
                                  "Bokeh.documents[0].get_model_by_name('step') !== null")
            time.sleep(1.0)  # the session's page is registered; the run subscribes at step 0
            tab.get_by_role("button", name="Resume").click()
            worker.join()
            drawn = tab.evaluate("() => Bokeh.documents[0].get_model_by_name('position_source')"
                                 ".data.step.length")
            browser.close()
    worker.join()
    return box["result"].wall_s, int(drawn)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--horizon", type=int, default=20)
    add_json_flags(parser, "the results")
    args = parser.parse_args()
    if not CHROMIUM.exists():
        raise SystemExit("needs Debian's chromium at /usr/bin/chromium")
    _no_web(3, args.horizon)  # compile and warm the caches once, untimed
    base = _no_web(args.steps, args.horizon)
    no_page, _ = _web(args.steps, args.horizon, page=False)
    with_page, drawn = _web(args.steps, args.horizon, page=True)
    again = _no_web(args.steps, args.horizon)
    emit_json(args, {
        "controller": "spiking", "steps": args.steps, "horizon": args.horizon,
        "no_web_s": round(base, 3),
        "server_no_page_s": round(no_page, 3),
        "subscribed_page_s": round(with_page, 3),
        "no_web_again_s": round(again, 3),
        "ratio_server_no_page": round(no_page / base, 3),
        "ratio_subscribed_page": round(with_page / base, 3),
        "steps_drawn_by_the_page": drawn,
        "load_average_1min": round(os.getloadavg()[0], 2),
    })


if __name__ == "__main__":
    main()
