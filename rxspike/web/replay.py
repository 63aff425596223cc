"""The frames of a recorded trace, for the replay page of ``rxspike trace view``.

A schema-2 trace has a step record per step (:class:`~rxspike.tracing.StepRecord`): each becomes
a :class:`~rxspike.web.feed.Frame` with the record's fields, the raster of the evaluation the
record names (its centre sigma point, :data:`~rxspike.web.feed.RASTER_POINT`, as far as the
trace kept its spikes) and the shown edge's latest message recorded before the step record (as
the live page shows the latest message at each step). A schema-1 trace has no step records:
its frames are the steps its events are stamped with, without the application's values; the
raster is the first evaluation of the step, at its lowest recorded sigma point.

:func:`serve_trace` serves the page (:mod:`rxspike.web.page`) with a time slider and Pause /
Step / Resume (play); it needs the ``web`` extra.
"""

from __future__ import annotations

import math
import sys
import time
from bisect import bisect_left
from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from rxspike.tracing.events import DIRECTIONS, MessageEvent, SpikeBatch
from rxspike.tracing.trace_file import TraceFile
from rxspike.web.feed import RASTER_POINT, Frame, raster_caption

__all__ = ["DEFAULT_EDGE", "BlankScene", "parse_edge", "serve_trace", "trace_frames"]

DEFAULT_EDGE = "s1.marginal"
"""The edge a page shows unless told otherwise: the planned next state's marginal."""


def parse_edge(spec: str) -> tuple[str, str]:
    """``"NAME.DIRECTION"`` -> (edge name, direction); the direction is one of
    :data:`~rxspike.tracing.DIRECTIONS`.

    Raises:
        ValueError: no direction suffix, or an unknown one.
    """
    name, _, direction = str(spec).rpartition(".")
    if not name or direction not in DIRECTIONS:
        raise ValueError(
            f"edge {spec!r}: write it as NAME.DIRECTION with DIRECTION one of {DIRECTIONS} "
            "(e.g. s1.marginal)"
        )
    return name, direction


def _spikes(batches: list[SpikeBatch]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    parts: dict[str, list[SpikeBatch]] = defaultdict(list)
    for b in batches:
        parts[b.population].append(b)
    return {
        pop: (np.concatenate([b.neurons for b in bs]), np.concatenate([b.times for b in bs]))
        for pop, bs in sorted(parts.items())
    }


def _moments(event: MessageEvent | None) -> tuple[list[float], list[float]] | None:
    if event is None or event.mean is None or event.var is None:
        return None
    return list(event.mean), list(event.var)


def trace_frames(trace: TraceFile, edge: str = DEFAULT_EDGE) -> tuple[list[Frame], int, str]:
    """The replay's frames, the shown edge's dimension (0: the trace has no message on it) and
    a note on what the trace lacks ("" for none).

    Raises:
        ValueError: ``edge`` is not ``NAME.DIRECTION``.
    """
    name, direction = parse_edge(edge)
    shown = [m for m in trace.messages if m.edge == name and m.direction == direction]
    seqs = [m.seq for m in shown]
    dim = shown[0].dim if shown else 0
    by_evaluation: dict[int, list[SpikeBatch]] = defaultdict(list)
    for batch in trace.spikes:
        by_evaluation[batch.evaluation].append(batch)
    node = trace.run_fields().get("raster_node")
    frames: list[Frame] = []
    if trace.steps:
        for record in trace.steps:
            evaluation = record.fields.get("evaluation")
            kept = [b for b in by_evaluation.get(evaluation, []) if b.batch == RASTER_POINT] \
                if evaluation is not None else []
            spikes = _spikes(kept)
            at = bisect_left(seqs, record.seq)
            frames.append(Frame(record.step, dict(record.fields), spikes,
                                raster_caption(node, evaluation if kept else None, spikes),
                                _moments(shown[at - 1] if at else None)))
        missing = "" if trace.spikes or not any(
            r.fields.get("evaluation") is not None for r in trace.steps
        ) else "this trace kept no spikes (--trace-spikes none): the raster is empty"
        return frames, dim, missing
    stamps = sorted({e.step for e in trace.messages if e.step is not None}
                    | {b.step for b in trace.spikes if b.step is not None})
    for step in stamps:
        batches = [b for b in trace.spikes if b.step == step]
        spikes = {}
        evaluation = None
        if batches:
            evaluation = min(b.evaluation for b in batches)
            first = [b for b in batches if b.evaluation == evaluation]
            point = min(b.batch for b in first)
            spikes = _spikes([b for b in first if b.batch == point])
        latest = [m for m in shown if m.step == step]
        frames.append(Frame(step, {}, spikes, raster_caption(None, evaluation, spikes),
                            _moments(latest[-1] if latest else None)))
    note = (f"schema-{trace.schema} trace: no step records, so no car, force or plan; steps are "
            "the events' step stamps")
    return frames, dim, note


class _Player:
    """One replay page: the slider's step, and Pause / Step / Resume (Resume plays the trace,
    one step per ``delay`` seconds)."""

    def __init__(self, doc: Any, frames: list[Frame], dim: int, note: str,
                 meta: dict[str, Any], scene: Any, delay: float) -> None:
        from rxspike.web.page import Page

        self.frames = frames
        self.index = {f.step: i for i, f in enumerate(frames)}
        self.playing = False
        self.page = Page(doc, {**meta, "edge_dim": dim}, scene, note=note,
                         controls={"Pause": self.pause, "Step": self.step, "Resume": self.resume},
                         slider=([f.step for f in frames], self.show))
        first = frames[0].step if frames else 0
        self.page.slider.value = first
        self.show(first)
        doc.add_periodic_callback(self._tick, max(int(delay * 1000), 20))

    def show(self, step: int) -> None:
        at = self.index.get(int(step))
        if at is None:
            at = max((i for s, i in self.index.items() if s <= step), default=0)
        self.page.reset(self.frames[: at + 1])
        self._status()

    def _status(self) -> None:
        at = self.index.get(int(self.page.slider.value), 0)
        last = at + 1 >= len(self.frames)
        state = "playing" if self.playing else "paused"
        self.page.set_status(f"replay {state} at step {self.page.slider.value}"
                             + (" (end of the trace)" if last else ""))

    def pause(self) -> None:
        self.playing = False
        self._status()

    def resume(self) -> None:
        self.playing = True
        self._status()

    def step(self) -> None:
        self.playing = False
        self._advance()

    def _advance(self) -> None:
        at = self.index.get(int(self.page.slider.value), 0)
        if at + 1 < len(self.frames):
            self.page.slider.value = self.frames[at + 1].step  # on_change redraws
        else:
            self.playing = False
            self._status()

    def _tick(self) -> None:
        if self.playing:
            self._advance()


def serve_trace(
    path: str | Path,
    scene_for: Callable[[dict[str, Any]], Any],
    *,
    port: int | None = None,
    edge: str | None = None,
    delay: float = 0.2,
    exit_after: float | None = None,
    stream: IO[str] | None = None,
) -> int:
    """Serve the replay page of the trace at ``path`` until Ctrl-C (or ``exit_after`` seconds);
    returns the number of frames.

    Args:
        scene_for: Makes the page's scene from the trace's run record fields (the application's
            hill and car, or a blank scene).
        edge: ``NAME.DIRECTION``; default the run record's ``edge``, else :data:`DEFAULT_EDGE`.
        delay: Seconds per step while playing.

    Raises:
        ValueError: the trace cannot be read, or ``edge`` is malformed.
    """
    from rxspike.tracing.trace_file import load_trace
    from rxspike.web.server import PageServer

    if not (math.isfinite(delay) and delay > 0):
        raise ValueError(f"trace view: delay must be a finite number > 0, got {delay!r}")
    trace = load_trace(path)
    meta = trace.run_fields()
    shown = edge or meta.get("edge") or DEFAULT_EDGE
    frames, dim, note = trace_frames(trace, shown)
    meta = {**meta, "edge": shown, "source": f"replay of {Path(path).name}"}
    out = sys.stdout if stream is None else stream

    def make_document(doc: Any) -> None:
        _Player(doc, frames, dim, note, meta, scene_for(meta), delay)

    with PageServer(make_document, port) as server:
        out.write(f"rxspike trace view: {len(frames)} steps of {path} at {server.url} "
                  "(Ctrl-C stops)\n")
        out.flush()
        try:
            if exit_after is None:
                while True:
                    time.sleep(0.5)
            else:
                time.sleep(exit_after)
        except KeyboardInterrupt:
            pass
    return len(frames)


class BlankScene:
    """The scene of a trace without an application's scene: an empty figure with a note."""

    series: Sequence[tuple[str, str, float | None, tuple[float, float] | None]] = ()

    def figure(self) -> Any:
        from bokeh.plotting import figure

        fig = figure(height=120, width=640, title="no scene recorded in this trace",
                     name="scene", toolbar_location=None)
        fig.axis.visible = False
        return fig

    def show(self, frame: Frame | None) -> None:
        """Nothing to draw."""

    def describe(self, frame: Frame) -> str:
        return ", ".join(f"{k} {v}" for k, v in frame.fields.items()
                         if isinstance(v, (int, float)) and k != "evaluation") or "no values"
