"""The live feed of a web view: frames built from streams, open pages, and the run's controls.

A :class:`LiveFeed` sits between a running episode (its thread) and the pages that show it (the
server's thread). It subscribes to the episode's step stream
(:class:`~rxspike.agent.steps.StepStream`) for the whole run, since the per-step values are a few
floats. The costly streams, the spikes of the raster's node and the messages of the edge shown,
are subscribed only while at least one page is open: with nobody on the page the run computes
and assembles nothing for it. Subscriptions change only in the run's thread, between steps
(:meth:`LiveFeed.between_steps`), because the engine's streams are single-threaded.

Every step becomes one :class:`Frame`, pushed to every open page (:class:`View`). Pause, step and
resume act between steps: :meth:`LiveFeed.between_steps` blocks the run while it is paused.
This module does not import the web library; :mod:`rxspike.web.page` draws the frames.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from reactivex import Observable
from reactivex.abc import DisposableBase

__all__ = ["RASTER_POINT", "Frame", "LiveFeed", "View", "raster_caption"]

RASTER_POINT = 0
"""The sigma point whose spikes a raster shows: 0, the unscented transform's centre point (the
input the node is evaluated at; the other points are perturbations of it). All of its spikes are
drawn."""


def raster_caption(node: str | None, evaluation: int | None, spikes: Mapping[str, Any]) -> str:
    """The raster's title: which evaluation, which point, how many spikes."""
    if evaluation is None:
        return "spikes: none recorded for this step"
    total = sum(len(n) for n, _ in spikes.values())
    where = "" if node is None else f" of {node}"
    return (f"spikes of evaluation {evaluation}{where}, centre sigma point: all {total} spikes "
            f"in {len(spikes)} populations")


@dataclass
class Frame:
    """What a page shows of one step (plain data).

    Attributes:
        step: The step (0: the initial observation).
        fields: The application's values (e.g. position, force, plan, free_energy).
        spikes: The raster: population -> (neurons int ``(k,)``, times s ``(k,)``).
        raster: The raster's caption (:func:`raster_caption`).
        edge: The shown edge's message at this step: (mean ``(d,)``, variances ``(d,)``), or
            None (not computed, not subscribed, or without moments).
    """

    step: int
    fields: dict[str, Any]
    spikes: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    raster: str = ""
    edge: tuple[list[float], list[float]] | None = None


class View(Protocol):
    """An open page, as the feed sees it (methods called from the run's thread)."""

    def show(self, frame: Frame, status: str) -> None:
        """Show one more step and the run's state."""

    def status(self, text: str) -> None:
        """Show the run's state (running, paused, done)."""


class LiveFeed:
    """Frames of a running episode for the pages that show it.

    Args:
        spikes: The raster node's spike stream (``node.spikes``), or None; node: its name.
        edge: The shown edge's message stream, or None.
        paused: Start paused (the run waits for resume or step before its first step).

    Attributes:
        frames: Every frame so far (a page that opens late gets them all).
        subscribed: Whether the costly streams are subscribed now (a page is open).
    """

    def __init__(
        self,
        *,
        spikes: Observable[Any] | None = None,
        node: str | None = None,
        edge: Observable[Any] | None = None,
        paused: bool = False,
    ) -> None:
        self.node = node
        self.frames: list[Frame] = []
        self._spike_stream, self._edge_stream = spikes, edge
        self._subscriptions: list[DisposableBase] = []
        self._views: list[View] = []
        self._lock = threading.Condition()
        self._paused = bool(paused)
        self._credit = 0  # steps allowed while paused (the Step button)
        self._waiting = False  # the run is halted in between_steps (a pause has taken effect)
        self._done: str | None = None
        self._evaluation: int | None = None
        self._raster: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
        self._edge_value: Any = None

    # ------------------------------------------------------------------ pages (any thread)
    def add_view(self, view: View) -> list[Frame]:
        """Register an open page; returns the frames so far (the page shows them first). The
        costly streams are subscribed at the run's next stop between steps."""
        with self._lock:
            self._views.append(view)
            self._lock.notify_all()
            return list(self.frames)

    def remove_view(self, view: View) -> None:
        """Unregister a page (closed); the last one's leaving unsubscribes the costly streams
        at the run's next stop between steps."""
        with self._lock:
            if view in self._views:
                self._views.remove(view)
            self._lock.notify_all()

    @property
    def views(self) -> int:
        """Number of open pages."""
        with self._lock:
            return len(self._views)

    @property
    def subscribed(self) -> bool:
        return bool(self._subscriptions)

    @property
    def evaluation(self) -> int | None:
        """The raster's evaluation id (the latest seen while subscribed), or None."""
        return self._evaluation if self._subscriptions else None

    def status_text(self) -> str:
        """``running``, ``paused at step k`` or the end state."""
        with self._lock:
            return self._status_locked()

    def _status_locked(self) -> str:
        if self._done is not None:
            return self._done
        step = self.frames[-1].step if self.frames else 0
        if not self._paused:
            return f"running (step {step})"
        # paused only once the run has stopped: a step in flight when Pause came still ends
        return f"paused at step {step}" if self._waiting else f"pausing (step {step})"

    def pause(self) -> None:
        """Stop before the next step."""
        self._control(paused=True, credit=0)

    def resume(self) -> None:
        """Run on."""
        self._control(paused=False, credit=0)

    def step_once(self) -> None:
        """Run one more step, then stay paused."""
        with self._lock:
            credit = self._credit + 1
        self._control(paused=True, credit=credit)

    def _control(self, *, paused: bool, credit: int) -> None:
        with self._lock:
            self._paused, self._credit = paused, credit
            views, text = list(self._views), self._status_locked()
            self._lock.notify_all()
        for view in views:
            view.status(text)

    # ------------------------------------------------------------------ the run's thread
    def between_steps(self) -> None:
        """Called by the run before every step: (un)subscribes the costly streams as pages
        opened or closed, then waits while paused (without a Step credit)."""
        with self._lock:
            try:
                while True:
                    self._sync_locked()
                    if not self._paused:
                        return
                    if self._credit > 0:
                        self._credit -= 1
                        return
                    if not self._waiting:  # the pause takes effect now: tell the pages
                        self._waiting = True
                        text = self._status_locked()
                        for view in list(self._views):
                            view.status(text)
                    self._lock.wait(0.1)
            finally:
                self._waiting = False

    def _sync_locked(self) -> None:
        want = bool(self._views)
        if want and not self._subscriptions:
            if self._spike_stream is not None:
                self._subscriptions.append(self._spike_stream.subscribe(self._on_spikes))
            if self._edge_stream is not None:
                self._subscriptions.append(self._edge_stream.subscribe(self._on_edge))
        elif not want and self._subscriptions:
            for sub in self._subscriptions:
                sub.dispose()
            self._subscriptions = []
            self._evaluation, self._raster, self._edge_value = None, {}, None

    def _on_spikes(self, batch: Any) -> None:
        if self._evaluation is None or batch.evaluation > self._evaluation:
            self._evaluation, self._raster = int(batch.evaluation), {}
        if batch.evaluation == self._evaluation and batch.point == RASTER_POINT:
            self._raster.setdefault(batch.population, []).append((batch.neurons, batch.times))

    def _on_edge(self, message: Any) -> None:
        self._edge_value = message

    def publish(self, step: int, fields: dict[str, Any]) -> Frame:
        """Build the frame of ``step`` (with the latest raster and edge message, when
        subscribed) and show it on every open page."""
        spikes = {
            pop: (np.concatenate([n for n, _ in parts]), np.concatenate([t for _, t in parts]))
            for pop, parts in sorted(self._raster.items())
        }
        evaluation = self.evaluation
        frame = Frame(int(step), dict(fields), spikes,
                      raster_caption(self.node, evaluation, spikes), _moments(self._edge_value))
        with self._lock:
            self.frames.append(frame)
            views, text = list(self._views), self._status_locked()
        for view in views:
            view.show(frame, text)
        return frame

    def finish(self, text: str) -> None:
        """The run is over: show ``text`` (the end state) and let the streams go."""
        with self._lock:
            self._done = text
            views = list(self._views)
            for sub in self._subscriptions:
                sub.dispose()
            self._subscriptions = []
        for view in views:
            view.status(text)


def _moments(message: Any) -> tuple[list[float], list[float]] | None:
    if message is None or not getattr(message, "has_moments", False):
        return None
    mean = [float(v) for v in message.mean]
    var = [float(v) for v in message.var]
    if not all(math.isfinite(v) for v in (*mean, *var)):
        return None
    return mean, var
