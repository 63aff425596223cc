"""The web page of a run, drawn with Bokeh: the same page live (:mod:`rxspike.web.feed`) and
replayed from a trace (:mod:`rxspike.web.replay`).

Panels, top to bottom: the header (the run's controller, transition form, horizon, goal), the
step counter and the run's state, the controls (Pause / Step / Resume live, a time slider in a
replay), the application's scene (:class:`Scene`, e.g. the hill with the car, the goal and the
plan), one panel per series the scene names (e.g. position and engine force per step, the
paper's figure 3), the spike raster of the step's evaluation (one row per neuron, populations
stacked and labelled), the shown edge's message (mean +- 2 sd per component, per step) and the
free energy per step.

Every panel draws from a ``ColumnDataSource``; a live page grows them with
``ColumnDataSource.stream`` (one row per step), the raster and the scene are replaced per step.
The models have names (``step``, ``status``, ``raster_source``, the scene's), so a browser test
reads what the page shows from the page's own document (``Bokeh.documents[0]``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from rxspike.web import require_bokeh
from rxspike.web.feed import Frame

require_bokeh()

from bokeh.layouts import column, row  # noqa: E402
from bokeh.models import (  # noqa: E402
    ColumnDataSource,
    CustomJS,
    FixedTicker,
)
from bokeh.models.annotations import Span, Title  # noqa: E402
from bokeh.models.widgets import Button, Div, Slider  # noqa: E402
from bokeh.plotting import figure  # noqa: E402

__all__ = ["Page", "Scene"]

_WIDTH = 640
_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2")


class Scene(Protocol):
    """The application's part of the page.

    Attributes:
        series: The per-step panels: ``(field, label, guide, y_range)`` each, ``field`` a key
            of the frames' ``fields``, ``guide`` a horizontal line's value or None, ``y_range``
            fixed ``(low, high)`` bounds or None (fitted to the data).
    """

    series: Sequence[tuple[str, str, float | None, tuple[float, float] | None]]

    def figure(self) -> Any:
        """The scene's Bokeh figure (built once per page)."""

    def show(self, frame: Frame | None) -> None:
        """Draw ``frame`` (None: nothing to show, e.g. a trace without step records)."""

    def describe(self, frame: Frame) -> str:
        """A short text of the frame's state (e.g. ``x = -0.5123``), shown by the counter."""


def _number(value: Any) -> float:
    return float("nan") if value is None else float(value)


class Page:
    """One browser page (one Bokeh document) of a run.

    Args:
        doc: The session's Bokeh document.
        meta: The run's description (``controller``, ``transition``, ``horizon``, ``goal``,
            ``steps``; ``edge`` and ``edge_dim`` for the edge panel).
        scene: The application's scene.
        controls: Live page: button label -> action (None: no buttons).
        slider: Replay: ``(steps, on_change)``, the step values and what a new value does.
        note: A line under the header (e.g. what an old trace lacks).
    """

    def __init__(
        self,
        doc: Any,
        meta: Mapping[str, Any],
        scene: Scene,
        *,
        controls: Mapping[str, Callable[[], None]] | None = None,
        slider: tuple[Sequence[int], Callable[[int], None]] | None = None,
        note: str = "",
    ) -> None:
        self.doc = doc
        self.scene = scene
        self.meta = dict(meta)
        self._steps = meta.get("steps")
        # fixed sizes: text that changes every step moves nothing on the page
        header = Div(text=_header(meta) + (f"<br><i>{note}</i>" if note else ""), name="header",
                     width=2 * _WIDTH, height=40 if note else 20)
        self.counter = Div(text="step 0", name="step", width=_WIDTH, height=20)
        # the browser tells which counter it has drawn (the server sends the next update only
        # then, so a slow browser gets fewer, larger updates instead of a growing backlog)
        self.drawn = Div(text="", name="drawn", visible=False)
        self.counter.js_on_change("text", CustomJS(args={"drawn": self.drawn}, code=(
            "const t = cb_obj.text; setTimeout(() => { drawn.text = t }, 0)")))
        self.state = Div(text="", name="status", width=_WIDTH, height=20)
        bar: list[Any] = []
        for label, action in (controls or {}).items():
            button = Button(label=label, name=f"button_{label.lower()}", width=90)
            button.on_click(lambda _event=None, act=action: act())
            bar.append(button)
        if slider is not None:
            values, on_change = slider
            lo, hi = (min(values), max(values)) if values else (0, 1)
            self.slider = Slider(start=lo, end=max(hi, lo + 1), value=hi, step=1, title="step",
                                 name="slider", width=_WIDTH)
            self.slider.on_change("value", lambda _a, _o, new: on_change(int(new)))
            bar.append(self.slider)
        self._series = {key: ColumnDataSource({"step": [], "value": []}, name=f"{key}_source")
                        for key, *_ in scene.series}
        series_figs = [self._series_figure(*spec) for spec in scene.series]
        self.free = ColumnDataSource({"step": [], "value": []}, name="free_energy_source")
        free = figure(height=160, width=_WIDTH, title="free energy per step (nats)",
                      x_axis_label="step", name="free_energy")
        free.line("step", "value", source=self.free, color=_COLORS[4])
        free.scatter("step", "value", source=self.free, color=_COLORS[4], size=3)
        self.raster = ColumnDataSource({"t": [], "y": [], "population": [], "color": []},
                                       name="raster_source")
        self.raster_fig = figure(height=300, width=_WIDTH, title="spikes", name="raster",
                                 x_axis_label="simulated time in the evaluation (s)")
        self.raster_fig.scatter("t", "y", source=self.raster, marker="dash", angle=math.pi / 2,
                                size=5, color="color")
        self._ticker = FixedTicker(ticks=[])
        self.raster_fig.yaxis.ticker = self._ticker
        self._sizes: dict[str, int] = {}
        self._shown_raster: tuple[str, int] | None = None
        self.edges = [ColumnDataSource({"step": [], "mean": [], "lo": [], "hi": []},
                                       name=f"edge_source_{k}")
                      for k in range(int(meta.get("edge_dim") or 0))]
        edge_figs = []
        for k, source in enumerate(self.edges):
            fig = figure(height=150, width=_WIDTH, name=f"edge_{k}",
                         title=f"{meta.get('edge')}: component {k}, mean +- 2 sd per step",
                         x_axis_label="step")
            fig.varea("step", "lo", "hi", source=source, color=_COLORS[k], alpha=0.25)
            fig.line("step", "mean", source=source, color=_COLORS[k])
            edge_figs.append(fig)
        left = column(scene.figure(), *series_figs)
        right = column(self.raster_fig, *edge_figs, free)
        # the text on a root of its own: a new step number re-lays out only that root
        doc.add_root(column(header, row(*bar), row(self.counter, self.state), self.drawn,
                            name="controls"))
        doc.add_root(row(left, right, name="panels"))
        doc.title = "rxspike: " + str(meta.get("controller", "run"))

    def _series_figure(
        self, key: str, label: str, guide: float | None, y_range: tuple[float, float] | None
    ) -> Any:
        y_options: dict[str, Any] = {} if y_range is None else {"y_range": y_range}
        fig = figure(height=170, width=_WIDTH, title=f"{label} per step", x_axis_label="step",
                     name=f"{key}_series", **y_options)
        fig.line("step", "value", source=self._series[key], color=_COLORS[0])
        fig.scatter("step", "value", source=self._series[key], color=_COLORS[0], size=3)
        if guide is not None:
            fig.add_layout(Span(location=float(guide), dimension="width", line_dash="dashed",
                                line_color=_COLORS[2]))
        return fig

    # ------------------------------------------------------------------ updates
    def _rows(self, frames: Sequence[Frame]) -> dict[str, Any]:
        steps = [f.step for f in frames]
        out: dict[str, Any] = {  # a list of its own per column: stream() extends it in place
            key: {"step": list(steps), "value": [_number(f.fields.get(key)) for f in frames]}
            for key in self._series
        }
        out["free"] = {"step": list(steps), "value": [_number(f.fields.get("free_energy"))
                                                for f in frames]}
        for k in range(len(self.edges)):
            kept = [(f.step, f.edge) for f in frames if f.edge is not None and len(f.edge[0]) > k]
            mean = [edge[0][k] for _, edge in kept]
            sd = [2.0 * math.sqrt(max(edge[1][k], 0.0)) for _, edge in kept]
            out[f"edge{k}"] = {"step": [step for step, _ in kept], "mean": mean,
                               "lo": [m - s for m, s in zip(mean, sd, strict=True)],
                               "hi": [m + s for m, s in zip(mean, sd, strict=True)]}
        return out

    def _sources(self) -> dict[str, Any]:
        return {**self._series, "free": self.free,
                **{f"edge{k}": s for k, s in enumerate(self.edges)}}

    def reset(self, frames: Sequence[Frame]) -> None:
        """Show exactly ``frames`` (the series up to the last one; its scene and raster)."""
        for name, data in self._rows(frames).items():
            self._sources()[name].data = data
        self._current(frames[-1] if frames else None)

    def extend(self, frames: Sequence[Frame]) -> None:
        """Show more steps: the series grow by one row each, the scene and the raster show the
        last one."""
        if not frames:
            return
        for name, data in self._rows(frames).items():
            if data["step"]:
                self._sources()[name].stream(data)
        self._current(frames[-1])

    def _current(self, frame: Frame | None) -> None:
        self.scene.show(frame)
        if frame is None:
            self.counter.text = "no steps in this trace"
            self._raster({}, "spikes")
            return
        total = "" if self._steps is None else f" / {self._steps}"
        self.counter.text = f"step {frame.step}{total} | {self.scene.describe(frame)}"
        self._raster(frame.spikes, frame.raster)

    def _raster(self, spikes: Mapping[str, tuple[np.ndarray, np.ndarray]], title: str) -> None:
        key = (title, sum(len(n) for n, _ in spikes.values()))
        if key == self._shown_raster:
            return  # the same evaluation: nothing to redraw
        self._shown_raster = key
        for pop, (neurons, _) in spikes.items():
            if len(neurons):
                self._sizes[pop] = max(self._sizes.get(pop, 0), int(np.max(neurons)) + 1)
        offsets, base = {}, 0
        for pop in sorted(self._sizes):
            offsets[pop], base = base, base + self._sizes[pop] + 2
        t, y, names, colors = [], [], [], []
        for i, pop in enumerate(sorted(spikes)):
            neurons, times = spikes[pop]
            t.append(np.asarray(times, dtype=np.float64))
            y.append(np.asarray(neurons, dtype=np.float64) + offsets[pop])
            names += [pop] * len(neurons)
            colors += [_COLORS[i % len(_COLORS)]] * len(neurons)
        self.raster.data = {
            "t": np.concatenate(t) if t else np.zeros(0),
            "y": np.concatenate(y) if y else np.zeros(0),
            "population": names,
            "color": colors,
        }
        centres = {offsets[p] + self._sizes[p] / 2: p for p in offsets}
        self._ticker.ticks = sorted(centres)
        self.raster_fig.yaxis.major_label_overrides = {at: p for at, p in centres.items()}
        heading = self.raster_fig.title
        assert isinstance(heading, Title)  # bokeh makes one of the str it is given
        heading.text = title

    @property
    def caught_up(self) -> bool:
        """Whether the browser has drawn the latest step counter sent to it."""
        return bool(self.drawn.text == self.counter.text)

    def set_status(self, text: str) -> None:
        """Show the run's state (running, paused at step k, done: ...)."""
        self.state.text = text


def _header(meta: Mapping[str, Any]) -> str:
    transition = meta.get("transition") or {}
    form = transition.get("form") if isinstance(transition, dict) else None
    parts = [
        f"<b>rxspike</b> | controller <b>{meta.get('controller', '?')}</b>",
        f"transition {transition.get('kind', 'none') if isinstance(transition, dict) else '?'}"
        + ("" if form is None else f", {form} form"),
        "horizon " + ("none" if meta.get("horizon") is None else str(meta["horizon"])),
        f"goal {meta.get('goal')}",
    ]
    if meta.get("source"):
        parts.append(str(meta["source"]))
    return " | ".join(parts)
