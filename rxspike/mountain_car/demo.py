"""Live terminal view of a Mountain Car run: hill, car, plan, force, messages and spikes.

:func:`render_text` draws one frame as plain text from plain data (:class:`DemoFrame`);
:func:`run_demo` drives a controller through :func:`rxspike.mountain_car.experiment.run_episode`,
records messages and spikes with a :class:`~rxspike.tracing.Tracer` (optionally to a trace file) and
redraws the frame after every step with ANSI escape codes when the stream is a terminal, or prints
one progress line per step when it is not.

Text layout (``width`` columns): the hill uses the picture layout of
:mod:`rxspike.mountain_car.render` on a character grid: position ``x`` in ``[X_MIN, X_MAX]`` maps
linearly onto columns ``0 .. width - 1`` (``round``), the landscape height fills rows ``2 ..
hill_rows - 1`` (row 0 at the top), and the car ``@``, the planned positions ``o`` and the goal flag
``F`` sit one row above the surface (the car hides the flag, the flag hides the plan). The raster
has one row per subsampled neuron and one column per time bin of the latest evaluation; ``|`` marks
a bin with at least one spike, ``.`` an empty one.

This module also holds the ``rxspike demo`` and ``rxspike trace`` subcommands
(:func:`add_demo` / :func:`cmd_demo`, :func:`add_trace` / :func:`cmd_trace`).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from rxspike._args import non_negative_int
from rxspike.errors import CommandError
from rxspike.tracing import MessageEvent, SpikeBatch, Tracer, open_sink
from rxspike.tracing.tracer import SPIKE_POLICIES

if TYPE_CHECKING:
    from rxspike.mountain_car.experiment import Controller, EpisodeResult

__all__ = [
    "CAR",
    "FLAG",
    "PLAN",
    "SPIKE",
    "DemoFrame",
    "LiveSink",
    "add_demo",
    "add_trace",
    "cmd_demo",
    "cmd_trace",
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
SPIKE = "|"
"""Raster glyph of a time bin holding at least one spike."""
NO_SPIKE = "."
"""Raster glyph of an empty time bin."""

_HOME, _CLEAR_LINE, _CLEAR_BELOW = "\x1b[H", "\x1b[K", "\x1b[J"
_CLEAR_SCREEN, _HIDE_CURSOR, _SHOW_CURSOR = "\x1b[2J", "\x1b[?25l", "\x1b[?25h"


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
        evaluation: Id of that evaluation (None when there were no spikes).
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
    evaluation: int | None = None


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
        for x in np.asarray(frame.plan, dtype=float).reshape(-1):
            put(float(x), PLAN)
    if frame.goal is not None:
        put(float(frame.goal), FLAG)
    put(float(frame.position), CAR)
    return ["".join(line).rstrip() for line in grid]


def _raster(
    spikes: Mapping[str, tuple[np.ndarray, np.ndarray]], width: int, rows: int
) -> list[str]:
    populations = [p for p in sorted(spikes) if len(spikes[p][0])]
    if not populations:
        return ["  (no spikes recorded)"]
    t_end = max(float(np.max(spikes[p][1])) for p in populations)
    label = 8
    bins = max(width - label, 8)
    span = t_end if t_end > 0 else 1.0
    lines = [f"spikes, latest evaluation: 0 .. {t_end:.4g} s in {bins} bins"]
    for pop in populations:
        neurons, times = (np.asarray(a) for a in spikes[pop])
        active = np.unique(neurons)
        shown = active[np.unique(np.linspace(0, active.size - 1, min(rows, active.size))
                                 .round().astype(int))]
        lines.append(f"{pop}: {neurons.size} spikes from {active.size} neurons "
                     f"(showing {shown.size})")
        for n in shown:
            cols = np.minimum((times[neurons == n] / span * bins).astype(int), bins - 1)
            row = np.full(bins, NO_SPIKE)
            row[cols] = SPIKE
            lines.append(f"{int(n):>6}  " + "".join(row))
    return lines


def _counts(counts: Mapping[str, int], width: int, top: int) -> list[str]:
    if not counts:
        return ["  (no messages recorded)"]
    ranked = sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))[:top]
    name_w = min(max(len(name) for name, _ in ranked), 24)
    biggest = ranked[0][1]
    bar_w = max(width - name_w - 12, 4)
    lines = [f"messages per edge (top {len(ranked)} of {len(counts)}, "
             f"{sum(counts.values())} in all)"]
    for name, count in ranked:
        bar = "#" * max(1, round(count / biggest * bar_w)) if count else ""
        lines.append(f"  {name[:name_w]:<{name_w}} {count:>7} {bar}")
    return lines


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
    shows fewer neurons, and the frame is cut, so that at most ``max_lines`` lines remain (a
    frame that scrolls the terminal cannot be redrawn in place). See the module docstring for
    the layout and glyphs.
    """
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
    lines = [
        f"rxspike demo | {frame.controller} | step {frame.step}/{frame.steps} | "
        f"x {frame.position:+.4f} v {frame.velocity:+.4f}",
        *_hill(frame, int(width), int(hill_rows)),
        f"action u {frame.action:+.3f}  force F_a {frame.force:+.4f} [{left}|{right}]",
        f"legend: {CAR} car  {PLAN} plan  {FLAG} goal",
        "",
        *_counts(frame.message_counts, int(width), int(top)),
        "",
    ]
    rows = int(raster_rows)
    if max_lines is not None:  # fewer raster rows per population so that the frame fits
        populations = max(sum(1 for n, _ in frame.spikes.values() if len(n)), 1)
        rows = min(rows, max((max_lines - len(lines) - 1) // populations - 1, 1))
    lines += _raster(frame.spikes, int(width), rows)
    if max_lines is not None:
        lines = lines[: max(int(max_lines), 1)]
    return "\n".join(line[: int(width)] for line in lines)


def progress_line(frame: DemoFrame) -> str:
    """One line per step for a non-terminal stream."""
    n_spikes = sum(len(neurons) for neurons, _ in frame.spikes.values())
    return (
        f"step {frame.step}/{frame.steps} x={frame.position:+.4f} v={frame.velocity:+.4f} "
        f"u={frame.action:+.3f} F={frame.force:+.4f} "
        f"messages={sum(frame.message_counts.values())} spikes={n_spikes}"
    )


class LiveSink:
    """A tracer sink for the live view: message counts per edge and, per population, the
    spikes of one input point of the latest evaluation (the lowest batch index the population
    saw: the UT's centre sigma point when it is there), so a raster row is one neuron under one
    input rather than several inputs overlaid."""

    def __init__(self) -> None:
        self.counts: Counter[str] = Counter()
        self.evaluation: int | None = None
        self._spikes: dict[str, tuple[int, list[tuple[np.ndarray, np.ndarray]]]] = {}

    def start(self, start_unix: float) -> None:
        """Nothing to prepare."""

    def message(self, event: MessageEvent) -> None:
        self.counts[event.edge] += 1

    def spikes(self, batch: SpikeBatch) -> None:
        if self.evaluation is None or batch.evaluation > self.evaluation:
            self.evaluation = batch.evaluation
            self._spikes = {}
        if batch.evaluation != self.evaluation:
            return
        kept = self._spikes.get(batch.population)
        if kept is None or batch.batch < kept[0]:
            self._spikes[batch.population] = (batch.batch, [(batch.neurons, batch.times)])
        elif batch.batch == kept[0]:
            kept[1].append((batch.neurons, batch.times))

    def close(self) -> None:
        """Nothing to release."""

    def latest(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Spikes kept from the latest evaluation: population -> (neurons, times)."""
        return {
            pop: (np.concatenate([n for n, _ in parts]), np.concatenate([t for _, t in parts]))
            for pop, (_, parts) in self._spikes.items()
        }


class _Watched:
    """Controller wrapper: numbers the steps for the tracer and reports each executed step."""

    def __init__(self, inner: Controller, tracer: Tracer,
                 report: Callable[[int, float, np.ndarray], None]) -> None:
        self.inner = inner
        self.name = inner.name
        self.horizon = inner.horizon
        self._tracer = tracer
        self._report = report
        self._step = 0

    def reset(self, observation: np.ndarray) -> None:
        self._tracer.step = 0
        self.inner.reset(observation)

    def act(self) -> float:
        self._step += 1
        self._tracer.step = self._step
        return self.inner.act()

    def observe(self, action: float, observation: np.ndarray) -> None:
        self.inner.observe(action, observation)
        self._report(self._step, action, np.asarray(observation, dtype=float))


def _is_tty(stream: IO[str]) -> bool:
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty())


def _terminal_size(stream: IO[str]) -> tuple[int, int]:
    """(columns clamped to 40..120, lines >= 20) of the stream's terminal; 80 x 40 if unknown."""
    try:
        size = os.get_terminal_size(stream.fileno())
        columns, rows = size.columns, size.lines
    except (AttributeError, OSError, ValueError):
        columns, rows = 0, 0
    return min(max(columns or 80, 40), 120), max(rows or 40, 20)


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
        live: Redraw a full frame with ANSI codes (True) or print one :func:`progress_line` per
            step (False); None means True exactly when ``stream`` is a terminal.
        width: Frame width in columns (default: the terminal's, clamped to 40..120); the frame
            height follows the terminal's (40 lines if unknown).
        delay: Seconds to sleep after each live frame (to watch a fast controller).
        top: Number of edges in the message-count table.

    Returns:
        The :class:`~rxspike.mountain_car.experiment.EpisodeResult` of the episode.
    """
    import gymnasium as gym

    from rxspike.mountain_car import ENV_ID, register_envs
    from rxspike.mountain_car.experiment import make_controller, run_episode
    from rxspike.mountain_car.physics import engine_force

    if int(steps) != steps or steps < 0:
        raise ValueError(f"run_demo: steps must be a non-negative integer, got {steps!r}")
    out = sys.stdout if stream is None else stream
    live = _is_tty(out) if live is None else bool(live)
    cols, lines = _terminal_size(out)
    cols = cols if width is None else int(width)
    inner = make_controller(controller, horizon=horizon, goal=goal, seed=seed) \
        if isinstance(controller, str) else controller
    view = LiveSink()
    sinks: list[Any] = [view]
    if trace_path is not None:
        sinks.append(open_sink(trace_path, trace_spikes))
    planned = getattr(inner, "planned_positions", None)

    with Tracer(*sinks) as tracer:

        def report(step: int, action: float, observation: np.ndarray) -> None:
            if on_step is not None:
                on_step(step, tracer)
            frame = DemoFrame(
                step=step, steps=int(steps), controller=str(inner.name),
                position=float(observation[0]), velocity=float(observation[1]),
                action=float(action), force=float(engine_force(action)), goal=goal,
                plan=planned() if callable(planned) else None,
                message_counts=dict(view.counts), spikes=view.latest(),
                evaluation=view.evaluation,
            )
            if live:
                text = render_text(frame, width=cols, top=top, max_lines=lines - 1)
                out.write(_HOME + text.replace("\n", _CLEAR_LINE + "\n") + _CLEAR_LINE
                          + _CLEAR_BELOW)
                out.flush()
                if delay > 0:
                    time.sleep(delay)
            else:
                out.write(progress_line(frame) + "\n")
                out.flush()

        if callable(getattr(inner, "set_tracer", None)):
            tracer.attach(inner)
        register_envs()
        env = gym.make(ENV_ID, goal=goal, max_episode_steps=max(int(steps), 1))
        if live:
            out.write(_HIDE_CURSOR + _CLEAR_SCREEN)
        try:
            return run_episode(env, _Watched(inner, tracer, report), int(steps),
                               progress=False, seed=seed)
        finally:
            env.close()
            if live:
                out.write("\n" + _SHOW_CURSOR)
                out.flush()


# ---------------------------------------------------------------------- subcommands
def add_demo(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Declare ``rxspike demo``."""
    from rxspike.mountain_car.experiment import CONTROLLERS

    p = sub.add_parser(
        "demo",
        help="live terminal view of a Mountain Car run",
        description="Drive the car with a controller and show the hill, the car, the plan, the "
        "force, message counts per edge and a spike raster, redrawn after every step. When "
        "stdout is not a terminal, print one progress line per step instead.",
    )
    p.add_argument("--steps", type=int, default=100, help="episode length (default: 100)")
    p.add_argument("--controller", choices=CONTROLLERS, default="spiking",
                   help="controller (default: spiking)")
    p.add_argument("--trace", metavar="PATH", default=None,
                   help="write a trace: .json (Chrome trace, opens in Perfetto) or .jsonl")
    p.add_argument("--trace-spikes", choices=SPIKE_POLICIES, default="center",
                   help="spikes kept in the trace file (default: center, the centre sigma "
                        "point of the first evaluation of each step)")
    p.add_argument("--horizon", type=int, default=20, help="planning horizon T (default: 20)")
    p.add_argument("--goal", type=float, default=0.5, help="goal position (default: 0.5)")
    p.add_argument("--seed", type=non_negative_int, default=None,
                   help="seed of environment and controller")
    p.add_argument("--delay", type=float, default=0.05,
                   help="seconds between live frames (default: 0.05)")
    return p


def cmd_demo(args: argparse.Namespace) -> int:
    """Run ``rxspike demo``."""
    if args.steps < 0:
        raise CommandError(f"--steps must be >= 0, got {args.steps}")
    try:
        run_demo(args.steps, args.controller, args.trace, sys.stdout, goal=args.goal,
                 horizon=args.horizon, seed=args.seed, delay=max(args.delay, 0.0),
                 trace_spikes=args.trace_spikes)
    except (ValueError, OSError) as exc:
        raise CommandError(str(exc)) from exc
    if args.trace is not None:
        print(f"trace written to {args.trace}")
    return 0


def add_trace(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Declare ``rxspike trace summarize PATH`` and ``rxspike trace plot PATH --out PNG``."""
    p = sub.add_parser("trace", help="summarise or plot a trace file",
                       description="Read a trace written by rxspike (JSON lines or Chrome trace).")
    actions = p.add_subparsers(dest="trace_command", metavar="ACTION", required=True)
    s = actions.add_parser("summarize", help="message counts per edge, spikes per population")
    s.add_argument("path", help="trace file (.json or .jsonl)")
    s.add_argument("--top", type=non_negative_int, default=None,
                   help="show only the N busiest edges")
    q = actions.add_parser("plot", help="spike raster and message timeline (needs matplotlib)")
    q.add_argument("path", help="trace file (.json or .jsonl)")
    q.add_argument("--out", required=True, metavar="FILE.png", help="image to write")
    return p


def cmd_trace(args: argparse.Namespace) -> int:
    """Run ``rxspike trace summarize|plot``."""
    from rxspike.tracing import plot_trace, summarize

    try:
        if args.trace_command == "summarize":
            print(summarize(args.path).to_text(top=args.top))
        else:
            plot_trace(args.path, args.out)
            print(f"figure written to {args.out}")
    except (ValueError, OSError, ImportError) as exc:
        raise CommandError(str(exc)) from exc
    return 0
