"""A whole trace file in memory, every record kind, for a replay (:mod:`rxspike.web`).

:func:`load_trace` reads a JSON-lines or Chrome trace of any schema up to
:data:`~rxspike.tracing.events.SCHEMA_VERSION`: schema 1 files (before step and run records)
give empty :attr:`TraceFile.steps` and :attr:`TraceFile.runs`. The spikes stay in their
recording batches (one per ``tracer.spikes`` call; a Chrome trace's spike events are grouped
back by their ``seq``).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rxspike.tracing.events import (
    SCHEMA_VERSION,
    ClipRecord,
    MessageEvent,
    RunRecord,
    SpikeBatch,
    StepRecord,
)
from rxspike.tracing.summary import _load_chrome

__all__ = ["TraceFile", "load_trace"]


@dataclass
class TraceFile:
    """The records of one trace file, each kind in recording order.

    Attributes:
        path: The file.
        schema: The schema version its header states (1 when a Chrome trace has no header).
        messages, spikes, clips, steps, runs: The records.
    """

    path: Path
    schema: int
    messages: list[MessageEvent] = field(default_factory=list)
    spikes: list[SpikeBatch] = field(default_factory=list)
    clips: list[ClipRecord] = field(default_factory=list)
    steps: list[StepRecord] = field(default_factory=list)
    runs: list[RunRecord] = field(default_factory=list)

    def run_fields(self, phase: str = "begin") -> dict[str, Any]:
        """The fields of the first run record of ``phase`` (empty if there is none)."""
        return next((dict(r.fields) for r in self.runs if r.phase == phase), {})


def _schema(header: Any, path: Path) -> int:
    if not isinstance(header, dict):
        return 1
    schema = header.get("schema", 1)
    if not isinstance(schema, int) or schema < 1:
        raise ValueError(f"{path}: bad schema version {schema!r} in the trace header")
    if schema > SCHEMA_VERSION:
        raise ValueError(
            f"{path}: trace schema {schema} is newer than this rxspike reads (up to "
            f"{SCHEMA_VERSION}); upgrade rxspike"
        )
    return schema


def _jsonl(text: str, path: Path, out: TraceFile) -> None:
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
            kind = record["type"]
            if kind == "message":
                out.messages.append(MessageEvent.from_json(record))
            elif kind == "spikes":
                out.spikes.append(SpikeBatch.from_json(record))
            elif kind == "clips":
                out.clips.append(ClipRecord.from_json(record))
            elif kind == "step":
                out.steps.append(StepRecord.from_json(record))
            elif kind == "run":
                out.runs.append(RunRecord.from_json(record))
            elif kind == "header":
                out.schema = _schema(record, path)
            else:
                raise ValueError(f"unknown record type {kind!r}")
        except (ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{path}, line {number}: bad trace record: {exc}") from exc


def _chrome_spike_batches(events: list[dict[str, Any]]) -> Iterator[SpikeBatch]:
    """The spike events regrouped into their recording calls (same ``seq``), in order."""
    groups: dict[int, list[dict[str, Any]]] = {}
    for args in events:
        groups.setdefault(int(args["seq"]), []).append(args)
    for seq, group in groups.items():
        first = group[0]
        neurons = np.array([int(a["neuron"]) for a in group], dtype=np.int64)
        times = np.array([float(a["t"]) for a in group])
        neurons.flags.writeable = False
        times.flags.writeable = False
        yield SpikeBatch(seq, float(first["wall"]), str(first["population"]), neurons, times,
                         int(first["batch"]), int(first["evaluation"]), first.get("step"))


def _chrome(text: str, path: Path, out: TraceFile) -> None:
    data = json.loads(text) if text.rstrip().endswith("}") else None
    if isinstance(data, dict):
        out.schema = _schema(data.get("otherData"), path)
    spikes: list[dict[str, Any]] = []
    for event in _load_chrome(text, path):
        cat = event.get("cat") if isinstance(event, dict) else None
        try:
            if cat == "message":
                out.messages.append(MessageEvent.from_json(event["args"]))
            elif cat == "spike":
                spikes.append(event["args"])
            elif cat == "clips":
                out.clips.append(ClipRecord.from_json(event["args"]))
            elif cat == "step":
                out.steps.append(StepRecord.from_json(event["args"]))
            elif cat == "run":
                out.runs.append(RunRecord.from_json(event["args"]))
        except (ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{path}: bad {cat} event {event.get('name')!r}: {exc}") from exc
    out.spikes = list(_chrome_spike_batches(spikes))


def load_trace(path: str | Path) -> TraceFile:
    """Read every record of a trace file (JSON lines or Chrome trace, schema 1 or 2).

    Raises:
        ValueError: the file is empty, neither format, has a bad record (the message names the
            file and the line), or states a schema newer than this rxspike reads.
        OSError: the file cannot be read.
    """
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    if not text.strip():
        raise ValueError(f"{path}: the trace file is empty")
    out = TraceFile(path, 1)
    first = text.lstrip().split("\n", 1)[0]
    try:
        head = json.loads(first)
    except json.JSONDecodeError:
        head = None
    if isinstance(head, dict) and "type" in head:
        _jsonl(text, path, out)
    else:
        _chrome(text, path, out)
    return out
