"""The Mountain Car in the browser: ``rxspike demo --web`` (live) and its scene for
``rxspike trace view`` (replay). Needs the ``web`` extra (Bokeh).

:func:`run_web_demo` serves the page of :mod:`rxspike.web.page` on localhost and runs the episode
in the calling thread. The page is fed by streams: the episode's step stream
(:class:`~rxspike.agent.steps.StepStream`) for the car, the force, the plan and the free energy,
and, only while a page is open, the first planning node's ``spikes`` stream (the raster) and the
shown edge's message stream (:class:`~rxspike.web.feed.LiveFeed`). :class:`HillScene` draws the
hill, the car, the goal flag and the plan.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Sequence
from contextlib import nullcontext
from pathlib import Path
from typing import IO, Any

import numpy as np

from rxspike._args import write_json
from rxspike.agent.steps import StepEvent, StepStream
from rxspike.mountain_car.demo import record_steps
from rxspike.mountain_car.experiment import NEAR_GOAL
from rxspike.mountain_car.steps import planning_spike_node, run_fields, step_fields
from rxspike.tracing import Tracer, open_sink
from rxspike.web.feed import Frame, LiveFeed
from rxspike.web.replay import DEFAULT_EDGE, parse_edge

__all__ = ["REFRESH_MS", "SCENE", "HillScene", "end_text", "run_web_demo", "write_json_atomic"]

REFRESH_MS = 250
"""A live page redraws at most this often (milliseconds), with every step since its last
redraw."""

_ACK_WAIT_S = 10.0  # send anyway when the browser has not confirmed a drawing for this long

SCENE = "mountain-car"
"""The scene name the run record carries, so that ``rxspike trace view`` draws the hill."""


class HillScene:
    """The hill ``h(x)`` on ``[X_MIN, X_MAX]``, the car (a circle at the true position), the goal
    flag and the plan (the planned positions of the last plan) as Bokeh glyphs; the page's
    series are the position (with the goal line) and the engine force per step.

    Args:
        goal: Goal position (None: no flag).
    """

    def __init__(self, goal: float | None = 0.5) -> None:
        from rxspike.mountain_car.physics import ENGINE_FORCE_LIMIT

        self.goal = None if goal is None else float(goal)
        bound = 1.15 * ENGINE_FORCE_LIMIT
        self.series: Sequence[tuple[str, str, float | None, tuple[float, float] | None]] = (
            ("position", "position x", self.goal, None),
            ("force", "engine force F_a", None, (-bound, bound)),
        )

    def figure(self) -> Any:
        from bokeh.models import ColumnDataSource, Range1d
        from bokeh.plotting import figure

        from rxspike.mountain_car.physics import height
        from rxspike.mountain_car.render import X_MAX, X_MIN

        xs = np.linspace(X_MIN, X_MAX, 400)
        fig = figure(height=260, width=640, title="hill, car (orange), plan (blue), goal (green)",
                     x_range=Range1d(start=X_MIN, end=X_MAX), x_axis_label="position x",
                     name="scene")
        fig.line(xs, height(xs), color="#555555", line_width=2)
        self._height = height
        self.car = ColumnDataSource({"x": [], "y": []}, name="car_source")
        self.plan = ColumnDataSource({"x": [], "y": []}, name="plan_source")
        if self.goal is not None:
            fig.scatter([self.goal], [float(height(self.goal))], marker="triangle", size=14,
                        color="#2ca02c", name="goal")
        fig.scatter("x", "y", source=self.plan, size=6, color="#1f77b4", alpha=0.7)
        fig.scatter("x", "y", source=self.car, size=16, color="#ff7f0e", name="car")
        return fig

    def show(self, frame: Frame | None) -> None:
        fields = {} if frame is None else frame.fields
        x = fields.get("position")
        self.car.data = {"x": [] if x is None else [float(x)],
                         "y": [] if x is None else [float(self._height(float(x)))]}
        plan = np.asarray(fields.get("plan") or [], dtype=np.float64)
        self.plan.data = {"x": plan, "y": self._height(plan) if plan.size else plan}

    def describe(self, frame: Frame) -> str:
        f = frame.fields
        if f.get("position") is None:
            return "no car in this trace"
        force = "" if f.get("force") is None else f" | F_a {f['force']:+.4f}"
        return f"x {f['position']:+.6f} | v {f['velocity']:+.6f}{force}"


def end_text(result: Any) -> str:
    """The end state: ``done: goal reached at step N`` or ``done: goal not reached``."""
    arrival = result.fields.get("arrival_step")
    final = result.fields.get("final_position")
    where = "" if final is None else f", final x {final:+.4f}"
    if arrival is None:
        return f"done after {result.steps} steps: goal not reached (within +-{NEAR_GOAL}){where}"
    return f"done after {result.steps} steps: goal reached at step {arrival}{where}"


def write_json_atomic(path: str | Path, record: dict[str, Any]) -> None:
    """Write ``record`` as JSON to ``path`` through a temporary file and a rename, as every
    ``--json-out`` of the command line is written."""
    write_json(str(path), record)


def _edge_stream(controller: Any, edge: str) -> tuple[Any, int]:
    """The planning graph's stream of ``edge`` (``NAME.DIRECTION``) and its dimension."""
    name, direction = parse_edge(edge)
    planner = getattr(controller, "planner", None)
    if planner is None:
        return None, 0
    found = planner.graph.edges.get(name)
    if found is None:
        known = ", ".join(sorted(planner.graph.edges)[:12])
        raise ValueError(f"edge {name!r} is not in the planning graph (it has {known}, ...)")
    return getattr(found, direction), int(found.dim)


class _DocView:
    """A page as the feed sees it. The run's frames queue up here and the page draws them at
    most every :data:`REFRESH_MS` milliseconds (a periodic callback of the session, in the
    server's thread), all queued steps in one update, and only once the browser reported that
    it drew the previous update (:attr:`rxspike.web.page.Page.caught_up`), so a fast run or a
    slow browser never builds a backlog."""

    def __init__(self, doc: Any, page: Any) -> None:
        self.doc, self.page = doc, page
        self.closed = False
        self._lock = threading.Lock()
        self._frames: list[Frame] = []
        self._status: str | None = None
        self._sent: float | None = None  # when steps were last sent and not yet drawn
        self._sending = False  # an update taken from the queue is being handed to Bokeh
        doc.add_periodic_callback(self._flush, REFRESH_MS)

    def show(self, frame: Frame, status: str) -> None:
        with self._lock:
            self._frames.append(frame)
            self._status = status

    def status(self, text: str) -> None:
        with self._lock:
            self._status = text

    @property
    def settled(self) -> bool:
        """Whether everything shown here has been sent and the browser drew the last steps
        (or stopped answering for :data:`_ACK_WAIT_S`)."""
        with self._lock:
            pending = bool(self._frames) or self._status is not None or self._sending
            sent = self._sent
        return not pending and (sent is None or self.page.caught_up
                                or time.monotonic() - sent >= _ACK_WAIT_S)

    def _flush(self) -> None:
        now = time.monotonic()
        if self._sent is not None and not self.page.caught_up and now - self._sent < _ACK_WAIT_S:
            return  # the browser is still drawing the last steps sent
        with self._lock:
            frames, status = self._frames, self._status
            if not frames and status is None:
                return
            self._frames, self._status = [], None
            self._sent = now if frames else None
            self._sending = True
        self.doc.hold("combine")  # one message to the browser
        try:
            self.page.extend(frames)
            if status is not None:
                self.page.set_status(status)
        finally:
            self.doc.unhold()
            with self._lock:
                self._sending = False


def _settle(views: dict[int, _DocView]) -> None:
    """Wait until every open page got its last update (each is sent once the browser drew the
    one before), at most :data:`_ACK_WAIT_S` plus two refreshes, then a refresh more for the
    server to write it out."""
    deadline = time.monotonic() + _ACK_WAIT_S + 2 * REFRESH_MS / 1000
    while time.monotonic() < deadline and not all(v.settled for v in list(views.values())):
        time.sleep(0.05)
    time.sleep(REFRESH_MS / 1000)


def run_web_demo(
    steps: int,
    controller: str | Any = "spiking",
    *,
    port: int | None = None,
    goal: float = 0.5,
    horizon: int = 20,
    seed: int | None = None,
    delay: float = 0.05,
    edge: str = DEFAULT_EDGE,
    trace_path: str | Path | None = None,
    trace_spikes: str = "center",
    json_out: str | Path | None = None,
    start_paused: bool = False,
    exit_when_done: bool = False,
    stream: IO[str] | None = None,
) -> Any:
    """Serve the live page of one Mountain Car episode and run it.

    Args:
        steps: As for :func:`rxspike.mountain_car.demo.run_demo`.
        controller: As for :func:`rxspike.mountain_car.demo.run_demo`.
        goal: As for :func:`rxspike.mountain_car.demo.run_demo`.
        horizon: As for :func:`rxspike.mountain_car.demo.run_demo`.
        seed: As for :func:`rxspike.mountain_car.demo.run_demo`.
        port: TCP port on 127.0.0.1; None picks a free one. The address is printed; no browser
            is opened.
        delay: Seconds to wait after each step while a page is open (none without a page).
        edge: The planning graph's edge shown, ``NAME.DIRECTION`` (default ``s1.marginal``).
        trace_path: Also write a trace here (with the step records a replay needs).
        trace_spikes: Whether that trace also records the spikes.
        json_out: Write the episode's JSON record here when the run is done (atomically).
        start_paused: Wait for Resume or Step on the page before the first step.
        exit_when_done: Stop the server when the run is done (after a last update of the
            pages); otherwise serve until Ctrl-C.
        stream: Where the address and the end state are printed (default stdout).

    Returns:
        The episode's :class:`~rxspike.agent.EpisodeResult`.
    """
    from rxspike.mountain_car.experiment import make_controller, run_mountain_car
    from rxspike.web.page import Page
    from rxspike.web.server import PageServer

    if not (math.isfinite(delay) and delay >= 0):
        raise ValueError(f"run_web_demo: delay must be a finite number >= 0, got {delay!r}")
    out = sys.stdout if stream is None else stream
    inner = make_controller(controller, horizon=horizon, goal=goal, seed=seed) \
        if isinstance(controller, str) else controller
    edge_stream, edge_dim = _edge_stream(inner, edge)
    node = planning_spike_node(inner)
    meta = {**run_fields(inner, steps=int(steps), goal=goal), "scene": SCENE,
            "edge": edge if edge_stream is not None else None, "edge_dim": edge_dim,
            "raster_node": None if node is None else node.name}
    feed = LiveFeed(spikes=None if node is None else node.spikes,
                    node=None if node is None else node.name, edge=edge_stream,
                    paused=start_paused)
    views: dict[int, _DocView] = {}

    def make_document(doc: Any) -> None:
        page = Page(doc, meta, HillScene(goal), controls={
            "Pause": feed.pause, "Step": feed.step_once, "Resume": feed.resume})
        view = views[id(doc)] = _DocView(doc, page)
        page.reset(feed.add_view(view))
        page.set_status(feed.status_text())

    def session_end(doc: Any) -> None:
        view = views.pop(id(doc), None)
        if view is not None:
            view.closed = True
            feed.remove_view(view)

    steps_stream = StepStream()

    def on_step(event: StepEvent) -> None:
        feed.publish(event.step, step_fields(event, inner, feed.evaluation))
        if feed.views and delay > 0 and event.step > 0:
            time.sleep(delay)
        if event.step < int(steps):
            feed.between_steps()

    steps_stream.steps.subscribe(on_step)
    server = PageServer(make_document, port, on_session_end=session_end)
    try:
        out.write(f"rxspike demo: live view at {server.url} (Ctrl-C stops)\n")
        out.flush()
        sinks = [] if trace_path is None else [open_sink(trace_path, trace_spikes)]
        with Tracer(*sinks) if sinks else nullcontext() as tracer:
            if tracer is not None:
                if callable(getattr(inner, "set_tracer", None)):
                    tracer.attach(inner)
                record_steps(steps_stream, tracer, inner, steps=int(steps), goal=goal,
                             extra={"scene": SCENE, "edge": meta["edge"],
                                    "raster_node": meta["raster_node"]})
            result = run_mountain_car(inner, int(steps), goal=goal, seed=seed, progress=False,
                                      hooks=(steps_stream,))
        done = end_text(result)
        feed.finish(done)
        if json_out is not None:
            write_json_atomic(json_out, result.to_dict())
        out.write(f"rxspike demo: {done}\n")
        out.flush()
        if exit_when_done:
            _settle(views)
        else:
            try:
                while True:
                    time.sleep(0.5)
            except KeyboardInterrupt:
                pass
        return result
    finally:
        server.stop()
