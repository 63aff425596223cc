"""The web view in a real browser: Debian's Chromium, driven by Playwright (never a downloaded
browser), against ``rxspike demo --web`` (reference and spiking) and ``rxspike trace view``.

What the page shows is read from the page's own Bokeh document in the browser
(``Bokeh.documents[0]``: the step counter, the car's data source, the raster's data source) and
compared with what the run wrote on its own: the episode's JSON record (``--json-out``) and the
trace file (parsed here line by line, not through rxspike's reader).

Skipped, with the reason, where Bokeh, Playwright or /usr/bin/chromium is missing
(``.ci/run`` installs all three). The reference run's test is in the quick subset
(``-m "not slow"``); the spiking run's and the replay's are marked slow.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")
ROOT = Path(__file__).resolve().parents[2]

pytest.importorskip("bokeh", reason="the web view needs the web extra (pip install rxspike[web])")
sync_api = pytest.importorskip(
    "playwright.sync_api", reason="browser tests need the playwright package (the test extra)"
)
if not CHROMIUM.exists():
    pytest.skip(
        "browser tests need Debian's chromium at /usr/bin/chromium "
        "(apt-get install -y chromium chromium-driver)",
        allow_module_level=True,
    )

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--no-first-run", "--disable-component-update", "--disable-sync", "--disable-quic"]
TIMEOUT_MS = 60_000  # generous: the machine may be shared
STEP = "+/step (\\d+)/.exec(Bokeh.documents[0].get_model_by_name('step').text)[1]"


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    """One Chromium for the module (Playwright's launch gives it a new empty profile)."""
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
        yield b
        b.close()


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def _serve(args: list[str], cwd: Path) -> tuple[subprocess.Popen, str]:
    """Start ``rxspike ARGS``; wait for the address it prints."""
    proc = subprocess.Popen([sys.executable, "-m", "rxspike.cli", *args], cwd=cwd, env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    found = re.search(r"http://127\.0\.0\.1:\d+/", line)
    if found is None:
        proc.kill()
        raise AssertionError(f"no address printed: {line!r} {proc.stderr.read()}")
    return proc, found.group(0)


class _Page:
    """A browser tab on the page, with readers of the page's Bokeh models."""

    def __init__(self, browser: object, url: str) -> None:
        self.requests: list[str] = []
        self.page = browser.new_page(viewport={"width": 1300, "height": 1000})
        self.page.set_default_timeout(TIMEOUT_MS)
        self.page.on("request", lambda r: self.requests.append(r.url))
        self.page.goto(url)
        self.page.wait_for_function(
            "() => window.Bokeh && Bokeh.documents.length > 0 && "
            "Bokeh.documents[0].get_model_by_name('step') !== null")

    def text(self, name: str) -> str:
        return self.page.evaluate(f"() => Bokeh.documents[0].get_model_by_name('{name}').text")

    def step(self) -> int:
        return int(self.page.evaluate(f"() => {STEP}"))

    def wait_step(self, condition: str) -> int:
        self.page.wait_for_function(f"() => {STEP} {condition}")
        return self.step()

    def wait_status(self, prefix: str) -> str:
        self.page.wait_for_function(
            f"() => Bokeh.documents[0].get_model_by_name('status').text.startsWith('{prefix}')")
        return self.text("status")

    def click(self, label: str) -> None:
        self.page.get_by_role("button", name=label).click()

    def car_x(self) -> float:
        return self.page.evaluate(
            "() => Bokeh.documents[0].get_model_by_name('car_source').data.x[0]")

    def raster(self) -> tuple[int, int | None]:
        """(spikes drawn, the evaluation id the raster's title names)."""
        n = self.page.evaluate(
            "() => Bokeh.documents[0].get_model_by_name('raster_source').data.t.length")
        title = self.page.evaluate(
            "() => Bokeh.documents[0].get_model_by_name('raster').title.text")
        found = re.search(r"evaluation (\d+)", title)
        return int(n), None if found is None else int(found.group(1))

    def only_local(self, url: str) -> None:
        """Every request of the page went to the server itself (no CDN, no other host)."""
        assert self.requests, "the page made no request"
        foreign = [u for u in self.requests if not u.startswith(url) and
                   not u.startswith(url.replace("http", "ws"))]
        assert not foreign, foreign


def _recorded_spikes(trace: Path, evaluation: int) -> int:
    """Spikes of ``evaluation`` at sigma point 0 in a JSON-lines trace (parsed here)."""
    total = 0
    for line in trace.read_text().splitlines():
        record = json.loads(line)
        if record["type"] == "spikes" and record["evaluation"] == evaluation \
                and record["batch"] == 0:
            total += len(record["neuron"])
    return total


def _step_records(trace: Path) -> dict[int, dict]:
    return {r["step"]: r["fields"] for r in map(json.loads, trace.read_text().splitlines())
            if r["type"] == "step"}


@pytest.mark.parametrize(("controller", "steps"), [
    pytest.param("reference", 150, marks=pytest.mark.slow),
    pytest.param("spiking", 60, marks=pytest.mark.slow),
])
def test_live_page_follows_the_run(browser: object, tmp_path: Path, controller: str,
                                   steps: int) -> None:
    out, trace = tmp_path / "run.json", tmp_path / "run.jsonl"
    proc, url = _serve(["demo", "--web", "--controller", controller, "--steps", str(steps),
                        "--horizon", "3", "--delay", "0.2", "--start-paused",
                        "--exit-when-done", "--json-out", str(out), "--trace", str(trace)],
                       tmp_path)
    try:
        view = _Page(browser, url)
        assert view.wait_status("paused at step 0")
        assert view.step() == 0
        view.click("Step")  # exactly one step
        assert view.wait_step(">= 1") == 1
        view.click("Resume")
        view.wait_step(">= 3")  # the counter advances
        view.click("Pause")
        status = view.wait_status("paused at step")
        paused = int(re.search(r"paused at step (\d+)", status).group(1))
        assert paused < steps - 5, f"the pause came too late to test it: {status}"
        view.wait_step(f"== {paused}")
        x, (drawn, evaluation) = view.car_x(), view.raster()
        time.sleep(1.0)
        assert view.step() == paused and view.text("status").startswith("paused")
        view.page.screenshot(path=str(tmp_path / "page.png"), full_page=True)
        view.click("Resume")
        assert view.wait_step(f"> {paused}") > paused
        view.only_local(url)
        view.page.close()  # nobody on the page: the run finishes without the delay
        assert proc.wait(timeout=180) == 0, proc.stderr.read()
    finally:
        proc.kill()
    record = json.loads(out.read_text())
    assert record["steps"] == steps
    assert x == record["positions"][paused - 1]
    if controller == "reference":
        assert drawn == 0 and evaluation is None  # an analytic transition: no spikes
    else:
        assert evaluation is not None and drawn > 100
        assert drawn == _recorded_spikes(trace, evaluation)  # all spikes of the centre point
        assert _step_records(trace)[paused]["evaluation"] == evaluation
    assert (tmp_path / "page.png").stat().st_size > 10_000


@pytest.mark.slow  # a recorded spiking run first (about 27 s with the machine's load at 7)
def test_trace_view_replays_a_recorded_run(browser: object, tmp_path: Path) -> None:
    out, trace = tmp_path / "run.json", tmp_path / "run.jsonl"
    subprocess.run([sys.executable, "-m", "rxspike.cli", "demo", "--steps", "6", "--horizon",
                    "3", "--delay", "0", "--trace", str(trace), "--json-out", str(out)],
                   cwd=tmp_path, env=_env(), check=True, capture_output=True, timeout=180)
    record = json.loads(out.read_text())
    proc, url = _serve(["trace", "view", str(trace), "--delay", "0.5"], tmp_path)
    try:
        view = _Page(browser, url)
        assert view.wait_status("replay paused at step 0") and view.step() == 0
        view.click("Step")
        assert view.wait_step("== 1") == 1
        view.click("Resume")
        view.wait_step(">= 2")
        view.click("Pause")
        status = view.wait_status("replay paused")
        paused = int(re.search(r"at step (\d+)", status).group(1))
        view.wait_step(f"== {paused}")
        time.sleep(1.0)
        assert view.step() == paused
        view.page.evaluate("() => { Bokeh.documents[0].get_model_by_name('slider').value = 4 }")
        assert view.wait_step("== 4") == 4
        assert view.car_x() == record["positions"][3]
        drawn, evaluation = view.raster()
        assert evaluation == _step_records(trace)[4]["evaluation"]
        assert drawn == _recorded_spikes(trace, evaluation) > 100
        view.page.screenshot(path=str(tmp_path / "replay.png"), full_page=True)
        view.only_local(url)
    finally:
        proc.kill()
        proc.wait()
    assert (tmp_path / "replay.png").stat().st_size > 10_000


def test_a_short_run_ends_with_the_page_showing_done(browser: object, tmp_path: Path) -> None:
    # the run ends two steps after Resume; with --exit-when-done the server waits until the
    # page got the end state (the update is sent only once the browser drew the one before)
    out = tmp_path / "run.json"
    proc, url = _serve(["demo", "--web", "--controller", "reference", "--steps", "2",
                        "--horizon", "3", "--delay", "0", "--start-paused", "--exit-when-done",
                        "--json-out", str(out)], tmp_path)
    try:
        view = _Page(browser, url)
        assert view.wait_status("paused at step 0")
        view.click("Resume")
        assert proc.wait(timeout=120) == 0, proc.stderr.read()
    finally:
        proc.kill()
    # the server is gone: what the page shows is what it was sent before the end
    record = json.loads(out.read_text())
    assert view.text("status").startswith(f"done after {record['steps']} steps")
    assert view.step() == 2
    view.page.close()
