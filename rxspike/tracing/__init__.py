"""Tracing of message passing and spiking: events, the :class:`Tracer`, sinks and summaries.

Attach a tracer to a graph, a node or an agent, run, then read the file back::

    with Tracer.to_file("run.json") as tracer:   # Chrome trace; ".jsonl" for JSON lines
        tracer.attach(graph)
        prior.push(Gaussian(0.0, 1.0))
    print(summarize("run.json").to_text())

:func:`load_trace` reads every record kind of a file (also the step and run records of schema 2,
which ``rxspike trace view`` replays). The schema and the hook points are documented in
``docs/tracing.md``.
"""

from __future__ import annotations

from rxspike.tracing.events import (
    DIRECTIONS,
    FORMS,
    SCHEMA_VERSION,
    ClipRecord,
    MessageEvent,
    RunRecord,
    SpikeBatch,
    SpikeEvent,
    StepRecord,
    summarize_message,
)
from rxspike.tracing.summary import TraceSummary, plot_trace, read_clips, read_trace, summarize
from rxspike.tracing.trace_file import TraceFile, load_trace
from rxspike.tracing.tracer import (
    ChromeTraceSink,
    JsonlSink,
    MemorySink,
    Sink,
    Tracer,
    open_sink,
)

__all__ = [
    "DIRECTIONS",
    "FORMS",
    "SCHEMA_VERSION",
    "ChromeTraceSink",
    "ClipRecord",
    "JsonlSink",
    "MemorySink",
    "MessageEvent",
    "RunRecord",
    "Sink",
    "SpikeBatch",
    "SpikeEvent",
    "StepRecord",
    "TraceFile",
    "TraceSummary",
    "Tracer",
    "load_trace",
    "open_sink",
    "plot_trace",
    "read_clips",
    "read_trace",
    "summarize",
    "summarize_message",
]
