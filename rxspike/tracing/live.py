"""The generic parts of a live view of message passing: what a tracer saw, drawn as text.

:class:`LiveSink` is a tracer sink that keeps the message counts per edge and the spikes of the
latest evaluation; :func:`message_count_lines` and :func:`raster_lines` draw them as plain text
lines (an application places them in its own terminal layout, e.g. with ``rich``).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping

import numpy as np

from rxspike.tracing.events import MessageEvent, SpikeBatch

__all__ = ["NO_SPIKE", "SPIKE", "LiveSink", "message_count_lines", "raster_lines"]

SPIKE = "|"
"""Raster glyph of a time bin holding at least one spike."""
NO_SPIKE = "."
"""Raster glyph of an empty time bin."""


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


def raster_lines(
    spikes: Mapping[str, tuple[np.ndarray, np.ndarray]], width: int, rows: int
) -> list[str]:
    """A text spike raster: per population a header line, then up to ``rows`` neurons
    (subsampled evenly among the active ones), one column per time bin of ``0 .. t_end``
    (the latest spike), :data:`SPIKE` for a bin with a spike, :data:`NO_SPIKE` for none."""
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


def message_count_lines(counts: Mapping[str, int], width: int, top: int) -> list[str]:
    """The ``top`` busiest edges with their message counts and a bar, one line each."""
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
