"""The live feed of the web view, without a browser: the step stream, what is subscribed with and
without an open page (and what that costs the engine), pause / step / resume, the raster and
edge values of a frame, and the library without Bokeh."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from reactivex.subject import Subject

from rxspike.agent.steps import StepStream
from rxspike.gaussian import Gaussian
from rxspike.mountain_car.experiment import make_controller, run_mountain_car
from rxspike.mountain_car.steps import planning_spike_node
from rxspike.web.feed import Frame, LiveFeed

ROOT = Path(__file__).resolve().parents[2]


@dataclass
class _Batch:  # what a spiking node's stream carries (rxspike.spiking.Spikes' fields used)
    population: str
    neurons: np.ndarray
    times: np.ndarray
    evaluation: int
    point: int


class _Page:
    def __init__(self) -> None:
        self.frames: list[Frame] = []
        self.statuses: list[str] = []

    def show(self, frame: Frame, status: str) -> None:
        self.frames.append(frame)
        self.statuses.append(status)

    def status(self, text: str) -> None:
        self.statuses.append(text)


def test_step_stream_emits_every_step_of_the_record() -> None:
    stream = StepStream()
    seen: list = []
    done: list = []
    stream.steps.subscribe(seen.append, on_completed=lambda: done.append(True))
    result = run_mountain_car(make_controller("naive"), 7, hooks=(stream,), progress=False)
    assert [e.step for e in seen] == list(range(8)) and done == [True]
    assert seen[0].action is None and seen[0].observation.tolist() == result.initial_observation
    for event in seen[1:]:
        k = event.step
        assert event.observation.tolist() == result.observations[k - 1]
        assert event.action.tolist() == result.actions[k - 1]
        assert event.reward == result.rewards[k - 1]
        assert float(event.info["state"][0]) == result.series["positions"][k - 1]


def test_costly_streams_are_subscribed_only_while_a_page_is_open() -> None:
    spikes, edge = Subject(), Subject()
    feed = LiveFeed(spikes=spikes, edge=edge)
    feed.between_steps()
    assert not spikes.observers and not edge.observers
    page = _Page()
    feed.add_view(page)
    assert not spikes.observers  # only between steps, in the run's thread
    feed.between_steps()
    assert len(spikes.observers) == 1 and len(edge.observers) == 1
    feed.remove_view(page)
    feed.between_steps()
    assert not spikes.observers and not edge.observers


def test_a_frame_holds_the_latest_evaluation_at_the_centre_point_and_the_edge() -> None:
    spikes, edge = Subject(), Subject()
    feed = LiveFeed(spikes=spikes, node="s1.g", edge=edge)
    page = _Page()
    feed.add_view(page)
    feed.between_steps()
    rng = np.random.default_rng(3)
    sent = {}
    for evaluation in (5, 9):
        for point in (0, 1, 2):
            for pop in ("engine[0]", "output"):
                n = rng.integers(1, 30)
                batch = _Batch(pop, rng.integers(0, 50, n), rng.uniform(0, 0.07, n),
                               evaluation, point)
                spikes.on_next(batch)
                if evaluation == 9 and point == 0:
                    sent[pop] = batch
    edge.on_next(Gaussian(np.array([0.25, -1.0]), np.diag([4.0, 0.01])))
    frame = feed.publish(1, {"position": 0.1})
    assert sorted(frame.spikes) == sorted(sent)
    for pop, batch in sent.items():
        assert frame.spikes[pop][0].tolist() == batch.neurons.tolist()
        assert frame.spikes[pop][1].tolist() == batch.times.tolist()
    total = sum(len(b.neurons) for b in sent.values())
    assert "evaluation 9 of s1.g" in frame.raster and f"all {total} spikes" in frame.raster
    assert frame.edge == ([0.25, -1.0], [4.0, 0.01])
    assert page.frames == [frame]


def test_pause_step_and_resume_hold_the_run_between_steps() -> None:
    feed = LiveFeed(paused=True)
    steps: list[int] = []

    def run() -> None:
        for k in range(1, 101):
            feed.between_steps()
            feed.publish(k, {})
            steps.append(k)

    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    time.sleep(0.3)
    assert steps == [] and feed.status_text() == "paused at step 0"
    feed.step_once()
    time.sleep(0.3)
    assert steps == [1] and feed.status_text() == "paused at step 1"
    feed.resume()
    time.sleep(0.05)
    feed.pause()
    held = len(steps)
    time.sleep(0.3)
    assert len(steps) <= held + 1  # at most the step under way finishes
    held = len(steps)
    time.sleep(0.3)
    assert len(steps) == held
    feed.resume()
    worker.join(timeout=10)
    assert steps == list(range(1, 101))


def test_without_a_page_the_spiking_node_builds_no_spike_batches() -> None:
    """The run with a feed and no page is the run without it: the planning node's spike stream
    has no subscriber at any step (so the node assembles no batch), while the step stream still
    feeds the frames."""
    agent = make_controller("spiking", horizon=2)
    node = planning_spike_node(agent)
    feed = LiveFeed(spikes=node.spikes, edge=agent.planner.graph.edges["s1"].marginal)
    stream = StepStream()
    observers: list[int] = []

    def on_step(event) -> None:
        observers.append(len(node._subject.observers))
        feed.publish(event.step, {})
        feed.between_steps()

    stream.steps.subscribe(on_step)
    run_mountain_car(agent, 3, hooks=(stream,), progress=False)
    assert observers == [0, 0, 0, 0] and len(feed.frames) == 4
    assert all(f.spikes == {} and f.edge is None for f in feed.frames)


@pytest.mark.slow
def test_the_library_runs_without_bokeh(tmp_path: Path) -> None:
    code = (
        "import sys; sys.modules['bokeh'] = None\n"
        "from rxspike.cli import main\n"
        "import rxspike.web.feed, rxspike.web.replay, rxspike.mountain_car.web\n"
        "assert main(['demo', '--steps', '2', '--controller', 'naive', '--delay', '0']) == 0\n"
        "assert main(['demo', '--web', '--steps', '2', '--controller', 'naive']) == 2\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                          text=True, timeout=120, env={"PYTHONPATH": str(ROOT), "PATH": ""})
    assert proc.returncode == 0, proc.stderr
    assert "pip install 'rxspike[web]'" in proc.stderr


def test_demo_flags_of_the_web_view_need_web() -> None:
    from rxspike.cli import main

    assert main(["demo", "--port", "8000", "--steps", "1"]) == 2
    assert main(["demo", "--exit-when-done", "--steps", "1"]) == 2
    pytest.importorskip("bokeh")
    assert main(["demo", "--web", "--edge", "s1", "--steps", "1", "--controller", "reference"]) == 2
    assert main(["demo", "--web", "--edge", "no.marginal", "--steps", "1",
                 "--controller", "reference"]) == 2


def test_trace_view_and_a_busy_port_give_clear_errors(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture) -> None:
    import socket

    from rxspike.cli import main

    pytest.importorskip("bokeh")
    assert main(["trace", "view", str(tmp_path / "missing.jsonl")]) == 2
    assert "missing.jsonl" in capsys.readouterr().err
    empty = tmp_path / "empty.jsonl"
    empty.write_text("")
    assert main(["trace", "view", str(empty)]) == 2
    assert "empty.jsonl: the trace file is empty" in capsys.readouterr().err
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        assert main(["trace", "view", str(ROOT / "tests/data/v1_spiking.jsonl"), "--port",
                     str(port)]) == 2
    assert "rxspike trace: error:" in capsys.readouterr().err
