"""A whole trace file in memory, every record kind, for a replay (:mod:`rxspike.web`).

:func:`load_trace` reads a JSON-lines or Chrome trace of any schema up to
:data:`~rxspike.tracing.events.SCHEMA_VERSION`: schema 1 files (before step and run records)
give empty :attr:`TraceFile.steps` and :attr:`TraceFile.runs`. The spikes stay in their
recording batches (one per ``tracer.spikes`` call; a Chrome trace's spike events are grouped
back by their ``seq``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rxspike.errors import FileFormatError
from rxspike.tracing.events import (
    ClipRecord,
    MessageEvent,
    RunRecord,
    SpikeBatch,
    StepRecord,
)
from rxspike.tracing.summary import _RECORD_ERRORS, _records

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


_JSONL_KINDS: dict[str, tuple[str, Callable[[dict[str, Any]], object]]] = {
    "message": ("messages", MessageEvent.from_json),
    "spikes": ("spikes", SpikeBatch.from_json),
    "clips": ("clips", ClipRecord.from_json),
    "step": ("steps", StepRecord.from_json),
    "run": ("runs", RunRecord.from_json),
}
_CHROME_KINDS = {"message": "message", "clips": "clips", "step": "step", "run": "run"}


def load_trace(path: str | Path) -> TraceFile:
    """Read every record of a trace file (JSON lines or Chrome trace, schema 1 or 2).

    The file is read by the same checked reader as :func:`~rxspike.tracing.summarize` (a torn
    last line of a killed run is dropped with a warning).

    Raises:
        FileFormatError: the file is empty, not UTF-8, neither format, has a bad record (the
            message names the file and the line or event), or states a schema this rxspike
            does not read.
        OSError: the file cannot be read.
    """
    path = Path(path)
    jsonl, schema, records = _records(path)
    out = TraceFile(path, schema)
    spikes: list[dict[str, Any]] = []
    for where, record in records:
        try:
            if jsonl:
                kind = record["type"]
                if kind in _JSONL_KINDS:
                    name, parse = _JSONL_KINDS[kind]
                    getattr(out, name).append(parse(record))
                elif kind != "header":
                    raise ValueError(f"unknown record type {kind!r:.40}")
                continue
            cat = record.get("cat") if isinstance(record, dict) else None
            if cat == "spike":
                spikes.append(dict(record["args"]))
            elif cat in _CHROME_KINDS:
                name, parse = _JSONL_KINDS[_CHROME_KINDS[cat]]
                getattr(out, name).append(parse(record["args"]))
        except _RECORD_ERRORS as exc:
            raise FileFormatError(
                path, f"{where}: bad trace record: {type(exc).__name__}: {exc}"
            ) from None
    try:
        out.spikes.extend(_chrome_spike_batches(spikes))
    except _RECORD_ERRORS as exc:
        raise FileFormatError(path, f"bad spike event: {type(exc).__name__}: {exc}") from None
    return out
