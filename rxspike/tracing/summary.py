"""Reading trace files back: events, per-edge and per-population counts, and a figure."""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rxspike._plotting import figure
from rxspike.tracing.events import ClipRecord, MessageEvent, SpikeBatch, SpikeEvent

__all__ = ["TraceSummary", "plot_trace", "read_trace", "summarize"]


def _load_chrome(text: str, path: Path) -> list[dict[str, Any]]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        # A run that died before closing its tracer leaves the event array unterminated.
        try:
            data = json.loads(text.rstrip().rstrip(",") + "\n]}")
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: neither JSON lines nor a Chrome trace: {exc}") from exc
    if not isinstance(data, dict) or not isinstance(data.get("traceEvents"), list):
        raise ValueError(f"{path}: a Chrome trace must be a JSON object with a traceEvents list")
    return data["traceEvents"]


def read_trace(path: str | Path) -> tuple[list[MessageEvent], list[SpikeEvent]]:
    """Read a JSON-lines trace or a Chrome trace written by :mod:`rxspike.tracing`.

    Returns the message events and the spike events, each in recording order (spikes of one
    recording call in the order they were given). Chrome events not written by rxspike (other
    categories) are ignored.

    Raises:
        ValueError: the file is empty or neither format (the message names the file and the
            line).
    """
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    if not text.strip():
        raise ValueError(
            f"{path}: the trace file is empty (a run writes its trace as it goes; was it "
            "stopped before its first event?)"
        )
    first = text.lstrip().split("\n", 1)[0]
    try:
        head = json.loads(first)
    except json.JSONDecodeError:
        head = None
    messages: list[MessageEvent] = []
    spikes: list[SpikeEvent] = []
    if isinstance(head, dict) and "type" in head:
        for number, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
                kind = record["type"]
                if kind == "message":
                    messages.append(MessageEvent.from_json(record))
                elif kind == "spikes":
                    spikes.extend(SpikeBatch.from_json(record).events())
                elif kind == "clips":
                    ClipRecord.from_json(record)  # validated; counted by :func:`read_clips`
                elif kind not in ("header", "step", "run"):  # step, run: see load_trace
                    raise ValueError(f"unknown record type {kind!r}")
            except (ValueError, KeyError, TypeError) as exc:
                raise ValueError(f"{path}, line {number}: bad trace record: {exc}") from exc
        return messages, spikes
    for event in _load_chrome(text, path):
        cat = event.get("cat") if isinstance(event, dict) else None
        if cat == "message":
            messages.append(MessageEvent.from_json(event["args"]))
        elif cat == "spike":
            a = event["args"]
            spikes.append(
                SpikeEvent(
                    int(a["seq"]),
                    float(a["wall"]),
                    str(a["population"]),
                    int(a["neuron"]),
                    float(a["t"]),
                    int(a["batch"]),
                    int(a["evaluation"]),
                    a.get("step"),
                )
            )
    return messages, spikes


def read_clips(path: str | Path) -> list[ClipRecord]:
    """The clip-count records of a trace file (JSON lines or Chrome trace), in order."""
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    out: list[ClipRecord] = []
    first = text.lstrip().split("\n", 1)[0] if text.strip() else ""
    try:
        head = json.loads(first) if first else None
    except json.JSONDecodeError:
        head = None
    if isinstance(head, dict) and "type" in head:
        for line in text.splitlines():
            if '"clips"' in line:
                record = json.loads(line)
                if record.get("type") == "clips":
                    out.append(ClipRecord.from_json(record))
        return out
    if not text.strip():
        return out
    for event in _load_chrome(text, path):
        if isinstance(event, dict) and event.get("cat") == "clips":
            out.append(ClipRecord.from_json(event["args"]))
    return out


@dataclass
class TraceSummary:
    """Counts of a trace.

    Attributes:
        messages_per_edge: Number of message events per edge name.
        messages_per_direction: Number of message events per direction.
        spikes_per_population: Number of spikes per population.
        evaluations: Number of distinct evaluation ids among the spikes.
        clipped_per_population: Inputs clipped to a population's domain, summed over the
            recorded evaluations.
        wall_s: Wall time between the first and the last event, seconds (0 for an empty trace).
    """

    messages_per_edge: dict[str, int] = field(default_factory=dict)
    messages_per_direction: dict[str, int] = field(default_factory=dict)
    spikes_per_population: dict[str, int] = field(default_factory=dict)
    evaluations: int = 0
    wall_s: float = 0.0
    clipped_per_population: dict[str, int] = field(default_factory=dict)

    @property
    def n_messages(self) -> int:
        """Total number of message events."""
        return sum(self.messages_per_edge.values())

    @property
    def n_spikes(self) -> int:
        """Total number of spikes."""
        return sum(self.spikes_per_population.values())

    def to_text(self, top: int | None = None) -> str:
        """A readable table (edges sorted by count, the ``top`` first if given)."""
        lines = [
            f"{self.n_messages} messages on {len(self.messages_per_edge)} edges, "
            f"{self.n_spikes} spikes in {len(self.spikes_per_population)} populations, "
            f"{self.evaluations} evaluations, {self.wall_s:.3f} s wall",
        ]
        if self.messages_per_direction:
            lines.append(
                "messages by direction: "
                + ", ".join(f"{k} {v}" for k, v in sorted(self.messages_per_direction.items()))
            )
        edges = sorted(self.messages_per_edge.items(), key=lambda kv: (-kv[1], kv[0]))
        if edges:
            lines.append("messages per edge:")
            lines += [f"  {name:<24} {count}" for name, count in edges[:top]]
        if self.spikes_per_population:
            lines.append("spikes per population:")
            lines += [
                f"  {name:<24} {count}"
                for name, count in sorted(self.spikes_per_population.items())
            ]
        if self.clipped_per_population:
            lines.append("clipped inputs per population:")
            lines += [
                f"  {name:<24} {count}"
                for name, count in sorted(self.clipped_per_population.items())
            ]
        return "\n".join(lines)


def summarize(path: str | Path) -> TraceSummary:
    """Count the events of a trace file (JSON lines or Chrome trace; see :func:`read_trace`)."""
    messages, spikes = read_trace(path)
    walls = [e.wall for e in messages] + [e.wall for e in spikes]
    clipped: Counter[str] = Counter()
    for record in read_clips(path):
        clipped.update(record.counts)
    return TraceSummary(
        messages_per_edge=dict(Counter(e.edge for e in messages)),
        messages_per_direction=dict(Counter(e.direction for e in messages)),
        spikes_per_population=dict(Counter(e.population for e in spikes)),
        evaluations=len({e.evaluation for e in spikes}),
        wall_s=(max(walls) - min(walls)) if walls else 0.0,
        clipped_per_population=dict(clipped),
    )


def plot_trace(path: str | Path, out_png: str | Path) -> None:
    """Save a two-panel figure of a trace: spike raster and message timeline.

    Top: one dot per spike, x = simulated time with evaluations laid end to end (as in the
    Chrome trace), y = neuron index, populations stacked and labelled. Bottom: one tick per
    message, x = wall time (s), y = edge, coloured by direction.

    Needs matplotlib (the ``plot`` extra); raises ImportError saying so if it is missing.
    """
    messages, spikes = read_trace(path)
    fig = figure(figsize=(9, 6), constrained_layout=True)
    ax_s, ax_m = fig.subplots(2, 1)

    ends: dict[int, float] = {}
    for e in spikes:
        ends[e.evaluation] = max(ends.get(e.evaluation, 0.0), e.t)
    origins, total = {}, 0.0
    for ev in sorted(ends):
        origins[ev], total = total, total + ends[ev]
    populations = list(dict.fromkeys(e.population for e in spikes))
    base, ticks = 0, []
    for pop in populations:
        sel = [e for e in spikes if e.population == pop]
        x = np.array([origins[e.evaluation] + e.t for e in sel])
        y = np.array([e.neuron for e in sel]) + base
        ax_s.scatter(x, y, s=2, marker="|", label=pop)
        ticks.append((base, pop))
        base += int(max(e.neuron for e in sel)) + 2
    if ticks:
        ax_s.set_yticks([b for b, _ in ticks], [p for _, p in ticks])
    for origin in list(origins.values())[1:]:
        ax_s.axvline(origin, color="grey", linewidth=0.5, linestyle=":")
    ax_s.set_xlabel("simulated time, evaluations end to end (s)")
    ax_s.set_title(f"spike raster ({len(spikes)} spikes, {len(ends)} evaluations)")

    edges = list(dict.fromkeys(e.edge for e in messages))
    row = {name: i for i, name in enumerate(edges)}
    colors = {"forward": "tab:blue", "backward": "tab:orange", "marginal": "tab:green"}
    for direction, color in colors.items():
        sel = [e for e in messages if e.direction == direction]
        if sel:
            ax_m.scatter(
                [e.wall for e in sel],
                [row[e.edge] for e in sel],
                s=12,
                marker="|",
                color=color,
                label=direction,
            )
    if edges:
        every = max(1, -(-len(edges) // 30))  # at most ~30 readable labels
        shown = list(range(0, len(edges), every))
        ax_m.set_yticks(shown, [edges[i] for i in shown])
        ax_m.legend(loc="best", fontsize="small")
    ax_m.set_xlabel("wall time (s)")
    ax_m.set_title(f"messages ({len(messages)} on {len(edges)} edges)")
    fig.savefig(out_png)
