"""Live terminal view of a Mountain Car run: hill, car, plan, force, messages and spikes.

:func:`render_text` draws one frame as plain text from plain data (:class:`DemoFrame`);
:func:`live_layout` places the same pieces in a ``rich`` layout; :func:`run_demo` drives a
controller through :func:`rxspike.agent.run_episode`, records messages and spikes with a
:class:`~rxspike.tracing.Tracer` (optionally to a trace file) and redraws the layout in place
after every step with ``rich.live.Live`` when the stream is a terminal, or prints a header
(what the control numbers are: :func:`control_note`) and one progress line per step when it is
not. The message counts and the raster are the generic
:mod:`rxspike.tracing.live`; the hill and the car are this application's scene.

Text layout (``width`` columns): the hill uses the picture layout of
:mod:`rxspike.mountain_car.render` on a character grid: position ``x`` in ``[X_MIN, X_MAX]``
maps linearly onto columns ``0 .. width - 1`` (``round``), the landscape height fills rows ``2
.. hill_rows - 1`` (row 0 at the top), and the car ``@``, the planned positions ``o`` and the
goal flag ``F`` sit one row above the surface (the car hides the flag, the flag hides the
plan). The raster has one row per subsampled neuron and one column per time bin of the latest
evaluation; ``|`` marks a bin with at least one spike, ``.`` an empty one.

The ``rxspike demo`` subcommand is in :mod:`rxspike.mountain_car.commands`.
"""

from __future__ import annotations

import math
import os
import sys
import textwrap
import time
from collections.abc import Callable, Mapping, Sequence
from contextlib import nullcontext
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from rxspike.agent.runner import EpisodeHook
from rxspike.agent.steps import StepEvent, StepStream
from rxspike.mountain_car.steps import RasterEvaluation, end_fields, run_fields, step_fields
from rxspike.tracing import Tracer, open_sink
from rxspike.tracing.live import LiveSink, message_count_lines, raster_lines

if TYPE_CHECKING:
    from rich.layout import Layout

    from rxspike.agent.runner import Controller, EpisodeResult

__all__ = [
    "CAR",
    "FLAG",
    "PLAN",
    "DemoFrame",
    "control_note",
    "live_layout",
    "progress_line",
    "render_text",
    "run_demo",
]

CAR = "@"
"""Glyph of the car."""
PLAN = "o"
"""Glyph of a planned position."""
FLAG = "F"
"""Glyph of the goal flag."""


@dataclass
class DemoFrame:
    """Everything one frame shows (plain data, no engine objects).

    Attributes:
        step, steps: Step just executed (1-based) and the episode length.
        controller: Controller name.
        position, velocity: Observed state after the step.
        action: Control ``u`` executed at the step; force: engine force ``F_a`` it produced.
        goal: Goal position (None: no flag).
        plan: Planned future positions, or None.
        message_counts: Messages recorded so far per edge name.
        spikes: Spikes of the latest evaluation per population: ``(neurons, times)`` arrays of
            equal length, times in simulated seconds.
        note: What ``action`` is (:func:`control_note`), shown under the status line.
    """

    step: int
    steps: int
    controller: str
    position: float
    velocity: float
    action: float
    force: float
    goal: float | None = 0.5
    plan: Sequence[float] | np.ndarray | None = None
    message_counts: Mapping[str, int] = field(default_factory=dict)
    spikes: Mapping[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    note: str | None = None


@lru_cache(maxsize=1)
def _hill_model() -> tuple[float, float, float, float, Callable[[Any], np.ndarray]]:
    from rxspike.mountain_car.physics import height
    from rxspike.mountain_car.render import X_MAX, X_MIN

    h_min = float(height(-0.5))
    h_max = float(max(height(X_MIN), height(X_MAX)))
    return X_MIN, X_MAX, h_min, h_max, height


def _column(x: float, width: int) -> int:
    x_min, x_max, *_ = _hill_model()
    col = round((x - x_min) / (x_max - x_min) * (width - 1))
    return min(max(col, 0), width - 1)


def _surface_row(x: float, rows: int) -> int:
    _, _, h_min, h_max, height = _hill_model()
    h = float(height(x))
    return (rows - 1) - round((h - h_min) / (h_max - h_min) * (rows - 3))


def _hill(frame: DemoFrame, width: int, rows: int) -> list[str]:
    x_min, x_max, *_ = _hill_model()
    grid = [[" "] * width for _ in range(rows)]
    xs = x_min + np.arange(width) / (width - 1) * (x_max - x_min)
    surface = [_surface_row(float(x), rows) for x in xs]
    for c, r in enumerate(surface):
        nxt = surface[c + 1] if c + 1 < width else r
        glyph = "/" if nxt < r else "\\" if nxt > r else "_"
        for rr in range(min(r, nxt + 1), max(r, nxt - 1) + 1):
            grid[rr][c] = glyph
        grid[r][c] = glyph

    def put(x: float, glyph: str) -> None:
        c = _column(x, width)
        r = max(_surface_row(float(np.clip(x, x_min, x_max)), rows) - 1, 0)
        grid[r][c] = glyph

    if frame.plan is not None:
        for x in np.asarray(frame.plan, dtype=np.float64).reshape(-1):
            put(float(x), PLAN)
    if frame.goal is not None:
        put(float(frame.goal), FLAG)
    put(float(frame.position), CAR)
    return ["".join(line).rstrip() for line in grid]


def _scene_lines(frame: DemoFrame, width: int, hill_rows: int) -> list[str]:
    """Status line, hill with car, plan and flag, force bar, legend."""
    if int(width) != width or width < 40:
        raise ValueError(f"render_text: width must be an integer >= 40, got {width!r}")
    if int(hill_rows) != hill_rows or hill_rows < 4:
        raise ValueError(f"render_text: hill_rows must be an integer >= 4, got {hill_rows!r}")
    if not (math.isfinite(frame.position) and math.isfinite(frame.force)):
        raise ValueError("render_text: position and force must be finite")
    from rxspike.mountain_car.physics import ENGINE_FORCE_LIMIT

    half = 10
    filled = round(min(abs(frame.force) / ENGINE_FORCE_LIMIT, 1.0) * half)
    left = " " * (half - filled) + "<" * filled if frame.force < 0 else " " * half
    right = ">" * filled + " " * (half - filled) if frame.force > 0 else " " * half
    note = [] if frame.note is None else textwrap.wrap(frame.note, int(width))
    return [
        f"rxspike demo | {frame.controller} | step {frame.step}/{frame.steps} | "
        f"x {frame.position:+.4f} v {frame.velocity:+.4f}",
        *note,
        *_hill(frame, int(width), int(hill_rows)),
        f"action u {frame.action:+.3e}  force F_a {frame.force:+.4f} [{left}|{right}]",
        f"legend: {CAR} car  {PLAN} plan  {FLAG} goal",
    ]


def control_note(controller: Any) -> str:
    """What the control ``u`` the demo prints is, for ``controller``: for the agents (action
    rule "mean") the posterior mean of the next control under a nearly flat prior, whose
    size means nothing beyond its sign, since the engine saturates."""
    from rxspike.agent.actions import PosteriorMean
    from rxspike.mountain_car.physics import ENGINE_FORCE_LIMIT

    engine = f"F = {ENGINE_FORCE_LIMIT:g} tanh(u), the engine force"
    control = getattr(controller, "control", None)
    if getattr(controller, "name", None) == "naive" and isinstance(control, float):
        return f"u = {control:g}, full throttle; {engine}"
    prior = getattr(controller, "control_prior", None)
    if isinstance(getattr(controller, "action_rule", None), PosteriorMean) and prior is not None:
        variance = float(np.asarray(prior.cov).reshape(-1)[0])
        return (
            f"u = posterior mean of the next control, prior N(0, {variance:.0e}): nearly flat, "
            f"so |u| grows large and only its sign matters ({engine}, +-{ENGINE_FORCE_LIMIT:g} "
            "for |u| > 3)"
        )
    return f"u = the controller's control; {engine}"


def _raster_rows_that_fit(frame: DemoFrame, lines: int, wanted: int) -> int:
    """Neurons per population so that the raster (a header per population, one line for the
    axis) fits in ``lines`` lines."""
    populations = max(sum(1 for n, _ in frame.spikes.values() if len(n)), 1)
    return min(wanted, max((lines - 1) // populations - 1, 1))


def render_text(
    frame: DemoFrame,
    *,
    width: int = 80,
    hill_rows: int = 10,
    raster_rows: int = 6,
    top: int = 6,
    max_lines: int | None = None,
) -> str:
    """Draw one frame as text: status line, hill with car and plan, force bar, message counts
    (the ``top`` busiest edges) and the spike raster (``raster_rows`` neurons per population).

    Lines are at most ``width`` characters (``width >= 40``); with ``max_lines`` the raster
    shows fewer neurons, and the frame is cut, so that at most ``max_lines`` lines remain. See
    the module docstring for the layout and glyphs; :func:`live_layout` places the same
    pieces in a ``rich`` layout.
    """
    lines = [
        *_scene_lines(frame, width, hill_rows),
        "",
        *message_count_lines(frame.message_counts, int(width), int(top)),
        "",
    ]
    rows = int(raster_rows)
    if max_lines is not None:
        rows = _raster_rows_that_fit(frame, max_lines - len(lines), rows)
    lines += raster_lines(frame.spikes, int(width), rows)
    if max_lines is not None:
        lines = lines[: max(int(max_lines), 1)]
    return "\n".join(line[: int(width)] for line in lines)


def live_layout(
    frame: DemoFrame, *, width: int, height: int, hill_rows: int = 10, top: int = 6
) -> Layout:
    """The frame as a ``rich`` :class:`~rich.layout.Layout` of ``height`` lines: the scene
    (status, hill, force), the message counts and the spike raster, one region each."""
    from rich.layout import Layout
    from rich.text import Text

    def region(lines: list[str], name: str, size: int | None = None) -> Layout:
        text = Text("\n".join(line[:width] for line in lines), no_wrap=True, overflow="crop")
        return Layout(text, name=name, size=size)

    scene = _scene_lines(frame, width, hill_rows)
    counts = message_count_lines(frame.message_counts, width, top)
    spare = height - len(scene) - len(counts) - 2
    rows = _raster_rows_that_fit(frame, max(spare, 2), 6)
    layout = Layout(name="demo")
    layout.split_column(
        region(scene, "scene", len(scene) + 1),
        region(counts, "messages", len(counts) + 1),
        region(raster_lines(frame.spikes, width, rows), "spikes"),
    )
    return layout


def progress_line(frame: DemoFrame) -> str:
    """One line per step for a non-terminal stream."""
    n_spikes = sum(len(neurons) for neurons, _ in frame.spikes.values())
    return (
        f"step {frame.step}/{frame.steps} x={frame.position:+.4f} v={frame.velocity:+.4f} "
        f"u={frame.action:+.3e} F={frame.force:+.4f} "
        f"messages={sum(frame.message_counts.values())} spikes={n_spikes}"
    )


class _Report(EpisodeHook):
    """Runner hook of the demo: stamps the tracer with the step and reports each step."""

    def __init__(self, tracer: Tracer, report: Callable[[int, np.ndarray, np.ndarray], None]):
        self._tracer = tracer
        self._report = report

    def begin(self, result: EpisodeResult, observation: np.ndarray, info: dict[str, Any]) -> None:
        self._tracer.step = 0

    def step(
        self,
        result: EpisodeResult,
        action: np.ndarray,
        observation: np.ndarray,
        reward: float,
        info: dict[str, Any],
    ) -> None:
        self._tracer.step = result.steps
        self._report(result.steps, np.asarray(action, dtype=np.float64), np.asarray(observation))


def record_steps(
    stream: StepStream,
    tracer: Tracer,
    controller: Any,
    *,
    steps: int,
    goal: float,
    extra: Mapping[str, Any] | None = None,
) -> None:
    """Subscribe a recorder of the car's steps to ``stream``: the tracer gets a ``run`` record
    (``begin``, :func:`~rxspike.mountain_car.steps.run_fields` and ``extra``; the scene name
    ``mountain-car`` by default) with the first step, a ``step``
    record per step (:func:`~rxspike.mountain_car.steps.step_fields`) and a ``run`` record
    (``end``, the end state) when the episode ends."""
    raster = RasterEvaluation(controller)
    last: list[StepEvent] = []

    def on_step(event: StepEvent) -> None:
        if event.step == 0:
            fields = {**run_fields(controller, steps=steps, goal=goal), "scene": "mountain-car"}
            tracer.run_record("begin", {**fields, **(extra or {})})
        tracer.step_record(event.step, step_fields(event, controller, raster.evaluation))
        last[:] = [event]

    def on_end() -> None:
        raster.close()
        if last and not tracer.closed:
            tracer.run_record("end", end_fields(last[0].result))

    stream.steps.subscribe(on_step, on_completed=on_end)


def _terminal_size(stream: IO[str]) -> tuple[int, int]:
    """(columns, lines) of the stream's terminal; 80 x 40 if it has none."""
    try:
        size = os.get_terminal_size(stream.fileno())
        return size.columns or 80, size.lines or 40
    except (AttributeError, OSError, ValueError):
        return 80, 40


def run_demo(
    steps: int,
    controller: str | Controller = "naive",
    trace_path: str | Path | None = None,
    stream: IO[str] | None = None,
    *,
    on_step: Callable[[int, Tracer], None] | None = None,
    goal: float = 0.5,
    horizon: int = 20,
    seed: int | None = None,
    live: bool | None = None,
    width: int | None = None,
    height: int | None = None,
    delay: float = 0.0,
    top: int = 6,
    trace_spikes: str = "center",
) -> EpisodeResult:
    """Drive ``controller`` for ``steps`` steps of Mountain Car parking and show it live.

    Args:
        steps: Number of steps (>= 0).
        controller: A controller name for
            :func:`rxspike.mountain_car.experiment.make_controller` (built with ``horizon``,
            ``goal`` and ``seed``) or a controller object. If it has
            ``set_tracer(tracer)`` it is attached to the demo's tracer, so it records its
            messages and spikes; if it has ``planned_positions()`` (returning the planned future
            positions, or None) the plan is drawn.
        trace_path: Also write the trace here (``.json``: Chrome trace, ``.jsonl``: JSON lines).
        trace_spikes: Which spikes the trace file keeps (:data:`rxspike.tracing.SPIKE_POLICIES`;
            default ``center``: the centre sigma point of the first evaluation of each step, so
            a 100-step spiking run writes tens of MB rather than GB). Every message is kept.
        stream: Output (default ``sys.stdout``).
        on_step: Called as ``on_step(step, tracer)`` after each step, before drawing: a place to
            record extra events (tests use it for synthetic spikes).
        live: Redraw the frame in place with ``rich`` (True) or print one
            :func:`progress_line` per step (False); None means True exactly when ``stream`` is
            a terminal.
        width: Frame width in characters (default: the terminal's, clamped to 40..120).
        height: Frame height in lines (default: the terminal's).
        delay: Seconds to sleep after each live frame (to watch a fast controller).
        top: Number of edges in the message-count table.

    Returns:
        The :class:`~rxspike.agent.EpisodeResult` of the episode (with the Mountain Car's
        series and fields, see :class:`~rxspike.mountain_car.experiment.MountainCarRecord`).
    """
    from rich.console import Console
    from rich.live import Live

    from rxspike.mountain_car.experiment import make_controller, run_mountain_car
    from rxspike.mountain_car.physics import engine_force

    if int(steps) != steps or steps < 0:
        raise ValueError(f"run_demo: steps must be a non-negative integer, got {steps!r}")
    if not (math.isfinite(delay) and delay >= 0):
        raise ValueError(f"run_demo: delay must be a finite number >= 0, got {delay!r}")
    out = sys.stdout if stream is None else stream
    columns, lines = _terminal_size(out)
    cols = min(max(columns, 40), 120) if width is None else int(width)
    rows = max(lines - 1, 20) if height is None else int(height)
    console = Console(file=out, force_terminal=live, width=cols, height=rows + 1)
    live = console.is_terminal if live is None else bool(live)
    inner = make_controller(controller, horizon=horizon, goal=goal, seed=seed) \
        if isinstance(controller, str) else controller
    view = LiveSink()
    sinks: list[Any] = [view]
    if trace_path is not None:
        sinks.append(open_sink(trace_path, trace_spikes))
    planned = getattr(inner, "planned_positions", None)
    note = control_note(inner)
    if not live:  # the header of the progress lines
        out.write(f"rxspike demo: {inner.name}, {int(steps)} steps; {note}\n")
        out.flush()

    with Tracer(*sinks) as tracer, Live(
        console=console, auto_refresh=False, vertical_overflow="crop"
    ) if live else nullcontext() as screen:

        def report(step: int, action: np.ndarray, observation: np.ndarray) -> None:
            if on_step is not None:
                on_step(step, tracer)
            frame = DemoFrame(
                step=step, steps=int(steps), controller=str(inner.name),
                position=float(observation[0]), velocity=float(observation[1]),
                action=float(action[0]), force=float(engine_force(action[0])), goal=goal,
                plan=planned() if callable(planned) else None,
                message_counts=dict(view.counts), spikes=view.latest(), note=note,
            )
            if screen is not None:
                screen.update(live_layout(frame, width=cols, height=rows, top=top),
                              refresh=True)
                if delay > 0:
                    time.sleep(delay)
            else:
                out.write(progress_line(frame) + "\n")
                out.flush()

        if callable(getattr(inner, "set_tracer", None)):
            tracer.attach(inner)
        steps_stream = StepStream()
        if trace_path is not None:
            record_steps(steps_stream, tracer, inner, steps=int(steps), goal=goal)
        return run_mountain_car(inner, int(steps), goal=goal, seed=seed, progress=False,
                                hooks=(steps_stream, _Report(tracer, report)))


# ---------------------------------------------------------------------- subcommands
