"""Reading trace files back: events, per-edge and per-population counts, and a figure."""

from __future__ import annotations

import json
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rxspike._plotting import figure, save_figure
from rxspike.errors import DamagedFileWarning, FileFormatError
from rxspike.tracing.events import (
    SCHEMA_VERSION,
    ClipRecord,
    MessageEvent,
    SpikeBatch,
    SpikeEvent,
)

__all__ = ["TraceSummary", "plot_trace", "read_trace", "summarize"]


_RECORD_ERRORS = (ValueError, KeyError, TypeError, OverflowError, AttributeError)
"""What decoding a hostile record can raise (a missing field, a list where a number goes)."""


def _text(path: Path) -> str:
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FileFormatError(path, f"not a trace file (not UTF-8 text: {exc})") from None
    if not text.strip():
        raise FileFormatError(
            path,
            "the trace file is empty (a run writes its trace as it goes; was it stopped "
            "before its first event?)",
        )
    return text


def _json(text: str) -> Any:
    try:
        return json.loads(text)
    except RecursionError:
        raise json.JSONDecodeError("nested too deeply", text[:40], 0) from None


def _check_schema(path: Path, head: Any) -> int:
    """The schema ``head`` states: every one from 1 (whose Chrome traces may state none) up to
    ``SCHEMA_VERSION``; FileFormatError otherwise."""
    schema = head.get("schema", 1) if isinstance(head, dict) else None
    if type(schema) is not int or not 1 <= schema <= SCHEMA_VERSION:
        raise FileFormatError(
            path, f"trace schema version {schema!r:.40}, this rxspike reads 1 to {SCHEMA_VERSION}"
        )
    return schema


def _jsonl_records(path: Path, text: str) -> tuple[int, list[tuple[str, Any]]]:
    """(where, record) of every line; a torn last line (no end of line, not JSON: a run
    killed while writing it) is dropped with a :class:`DamagedFileWarning`."""
    lines = text.split("\n")
    out = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            record = _json(line)
        except json.JSONDecodeError as exc:
            if number == len(lines):  # the last line has no end of line
                warnings.warn(
                    f"{path}: dropped the torn last line {number} (a run stopped while "
                    "writing it)",
                    DamagedFileWarning,
                    stacklevel=4,
                )
                break
            raise FileFormatError(path, f"line {number}: not JSON ({exc})") from None
        if not isinstance(record, dict) or "type" not in record:
            raise FileFormatError(path, f"line {number}: bad trace record: not a typed object")
        out.append((f"line {number}", record))
    schema = 1
    if out and out[0][1]["type"] == "header":
        schema = _check_schema(path, out[0][1])
    return schema, out


def _chrome_records(path: Path, text: str) -> tuple[int, list[tuple[str, Any]]]:
    try:
        data = _json(text)
    except json.JSONDecodeError:
        # A run that died before closing its tracer leaves the event array unterminated.
        try:
            data = _json(text.rstrip().rstrip(",") + "\n]}")
        except json.JSONDecodeError as exc:
            raise FileFormatError(path, f"neither JSON lines nor a Chrome trace: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("traceEvents"), list):
        raise FileFormatError(
            path, "a Chrome trace must be a JSON object with a traceEvents list"
        )
    schema = _check_schema(path, data["otherData"]) if "otherData" in data else 1
    return schema, [(f"event {i}", event) for i, event in enumerate(data["traceEvents"])]


def _records(path: Path) -> tuple[bool, int, list[tuple[str, Any]]]:
    """(is JSON lines, schema, [(where, record)]) of a trace file (FileFormatError naming the
    file for anything that is not a trace of a schema this rxspike reads)."""
    text = _text(path)
    first = text.lstrip().split("\n", 1)[0]
    try:
        head = _json(first)
    except json.JSONDecodeError:
        head = None
    if isinstance(head, dict) and "type" in head:
        return True, *_jsonl_records(path, text)
    return False, *_chrome_records(path, text)


def _spike(args: dict[str, Any]) -> SpikeEvent:
    return SpikeEvent(
        int(args["seq"]),
        float(args["wall"]),
        str(args["population"]),
        int(args["neuron"]),
        float(args["t"]),
        int(args["batch"]),
        int(args["evaluation"]),
        args.get("step"),
    )


def read_trace(path: str | Path) -> tuple[list[MessageEvent], list[SpikeEvent]]:
    """Read a JSON-lines trace or a Chrome trace written by :mod:`rxspike.tracing`.

    Returns the message events and the spike events, each in recording order (spikes of one
    recording call in the order they were given). Chrome events not written by rxspike (other
    categories) are ignored. A torn last line of a JSON-lines trace, or an unterminated Chrome
    trace (a run killed while tracing) is read up to the damage, with a
    :class:`~rxspike.errors.DamagedFileWarning` for the torn line.

    Raises:
        FileFormatError: the file is empty, not UTF-8, neither format, of another schema
            version, or has a bad record (the message names the file and the line or event).
    """
    path = Path(path)
    jsonl, _, records = _records(path)
    messages: list[MessageEvent] = []
    spikes: list[SpikeEvent] = []
    for where, record in records:
        try:
            if jsonl:
                kind = record["type"]
                if kind == "message":
                    messages.append(MessageEvent.from_json(record))
                elif kind == "spikes":
                    spikes.extend(SpikeBatch.from_json(record).events())
                elif kind == "clips":
                    ClipRecord.from_json(record)  # validated; counted by :func:`read_clips`
                elif kind not in ("header", "step", "run"):  # step, run: see load_trace
                    raise ValueError(f"unknown record type {kind!r:.40}")
            else:
                cat = record.get("cat") if isinstance(record, dict) else None
                if cat == "message":
                    messages.append(MessageEvent.from_json(record["args"]))
                elif cat == "spike":
                    spikes.append(_spike(record["args"]))
        except _RECORD_ERRORS as exc:
            raise FileFormatError(
                path, f"{where}: bad trace record: {type(exc).__name__}: {exc}"
            ) from None
    return messages, spikes


def read_clips(path: str | Path) -> list[ClipRecord]:
    """The clip-count records of a trace file (JSON lines or Chrome trace), in order; an
    empty file has none.

    Raises:
        FileFormatError: as :func:`read_trace`.
    """
    path = Path(path)
    if not path.read_bytes().strip():
        return []
    jsonl, _, records = _records(path)
    out: list[ClipRecord] = []
    for where, record in records:
        try:
            if jsonl and record.get("type") == "clips":
                out.append(ClipRecord.from_json(record))
            elif not jsonl and isinstance(record, dict) and record.get("cat") == "clips":
                out.append(ClipRecord.from_json(record["args"]))
        except _RECORD_ERRORS as exc:
            raise FileFormatError(
                path, f"{where}: bad clips record: {type(exc).__name__}: {exc}"
            ) from None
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
    Chrome trace), y = neuron index, populations stacked, each labelled at the middle of its
    band in its colour. Bottom: one tick per
    message, x = wall time (s), y = edge, coloured by direction.

    Needs matplotlib (the ``plot`` extra); raises ImportError saying so if it is missing.
    """
    save_figure(_trace_figure(*read_trace(path)), out_png)


def _trace_figure(messages: list[Any], spikes: list[Any]) -> Any:
    """The figure of :func:`plot_trace` (a matplotlib Figure) from the trace's events."""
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
        dots = ax_s.scatter(x, y, s=2, marker="|", label=pop)
        top = base + int(max(e.neuron for e in sel))
        ticks.append((0.5 * (base + top), pop, dots.get_facecolor()[0]))  # the band's middle
        base = top + 2
    if ticks:
        ax_s.set_yticks([b for b, _, _ in ticks], [p for _, p, _ in ticks])
        for label, (_, _, color) in zip(ax_s.get_yticklabels(), ticks, strict=True):
            label.set_color(color)
        ax_s.set_ylabel("population (neurons stacked)")
    for origin in list(origins.values())[1:]:
        ax_s.axvline(origin, color="grey", linewidth=0.5, linestyle=":")
    ax_s.set_xlabel("simulated time, evaluations end to end (s)")
    ax_s.set_title(f"spike raster ({len(spikes)} spikes, {len(ends)} evaluations)")

    edges = list(dict.fromkeys(e.edge for e in messages))
    row = {name: i for i, name in enumerate(edges)}
    colors = {"forward": "tab:blue", "backward": "tab:orange", "marginal": "tab:green"}
    for direction, color in colors.items():
        sent = [e for e in messages if e.direction == direction]
        if sent:
            ax_m.scatter(
                [e.wall for e in sent],
                [row[e.edge] for e in sent],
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
    return fig
