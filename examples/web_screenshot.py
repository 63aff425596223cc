# %% [markdown]
# # The live page of `rxspike demo --web`, in headless Chromium
#
# Runs `rxspike demo --web`, a 30-step episode of the spiking agent (the paper's horizon 20,
# seed 0), with a page open from the first step, waits until the page shows the end state,
# and takes a screenshot of the whole page. As a script it writes `docs/img/web-view.png`:
#
#     python examples/web_screenshot.py --out docs/img/web-view.png
#
# As a notebook (`jupytext --to notebook examples/web_screenshot.py`) it shows the screenshot
# inline and writes no file; the environment variable `RXSPIKE_EXAMPLE_ARGS` holds the options
# (e.g. `--steps 40`). Needs the web extra (Bokeh), the playwright package and Debian's
# /usr/bin/chromium (Playwright drives it; no browser is downloaded).

# %%
from __future__ import annotations

import argparse
import os
import re
import shlex
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

NOTEBOOK = "ipykernel" in sys.modules
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--no-first-run", "--disable-component-update", "--disable-sync"]

# %%
parser = argparse.ArgumentParser(description="screenshot of the live web page")
parser.add_argument("--out", default="docs/img/web-view.png", help="PNG to write")
parser.add_argument("--steps", type=int, default=30)
args = parser.parse_args(
    shlex.split(os.environ.get("RXSPIKE_EXAMPLE_ARGS", "")) if NOTEBOOK else None
)

# %% [markdown]
# ## The demo, in its own process
#
# `rxspike demo --web` prints its address and waits, paused, for the page.

# %%
demo = subprocess.Popen(
    [sys.executable, "-m", "rxspike", "demo", "--web", "--steps", str(args.steps),
     "--controller", "spiking", "--seed", "0", "--delay", "0", "--start-paused",
     "--exit-when-done"],
    stdout=subprocess.PIPE, text=True,
)
url = ""
for line in demo.stdout:
    found = re.search(r"http://127\.0\.0\.1:\d+/", line)
    if found:
        url = found.group(0)
        break
if not url:
    raise RuntimeError(f"rxspike demo --web printed no address (exit status {demo.wait()})")

# %% [markdown]
# ## The screenshot
#
# The page starts paused; once its session is registered, "Resume" runs the episode, and the
# screenshot waits for the status "done". Playwright's synchronous API needs a thread without
# an event loop (a notebook's kernel runs one), so it runs in its own.


# %%
def screenshot(url: str, path: Path) -> None:
    """A full-page PNG of the demo page at ``url`` once its episode is done."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=FLAGS)
        page = browser.new_page(viewport={"width": 1320, "height": 1000})
        page.set_default_timeout(180_000)
        page.goto(url)
        page.wait_for_function("() => window.Bokeh && Bokeh.documents.length > 0 && "
                               "Bokeh.documents[0].get_model_by_name('step') !== null")
        time.sleep(1.0)  # the page's session is registered: the run subscribes at step 0
        page.get_by_role("button", name="Resume").click()
        page.wait_for_function(
            "() => Bokeh.documents[0].get_model_by_name('status').text.startsWith('done')")
        page.screenshot(path=str(path), full_page=True)
        browser.close()


target = Path(tempfile.mkdtemp()) / "web-view.png" if NOTEBOOK else Path(args.out)
tmp = target.with_name(target.name + ".tmp.png")
failed: list[BaseException] = []


def _shoot() -> None:
    try:
        screenshot(url, tmp)
    except BaseException as exc:  # re-raised below, in the caller's thread
        failed.append(exc)


shooter = threading.Thread(target=_shoot)
shooter.start()
shooter.join()
demo.stdout.read()  # the end state; the demo exits when done
if demo.wait(timeout=120) != 0:
    raise RuntimeError(f"rxspike demo --web exited {demo.returncode}")
if failed:
    raise failed[0]
os.replace(tmp, target)
if NOTEBOOK:
    from IPython.display import Image, display

    display(Image(filename=str(target)))
else:
    print(f"wrote {target}")
