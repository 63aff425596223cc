"""The :class:`Tracer` and its sinks (in memory, JSON lines, Chrome Trace Event format).

A tracer is off by default: producers hold ``tracer = None`` and their hot path is only
``if tracer is not None: tracer.message(...)``. Producers call

* ``tracer.message(edge, direction, node, message, wave=...)`` once per emitted message;
* ``tracer.spikes(population, neurons, times, batch=..., evaluation=...)`` once per population
  and evaluation, with the spikes as arrays (never one call per spike);

* ``tracer.step_record(step, fields)`` and ``tracer.run_record(phase, fields)`` with what a
  replay shows of an episode (schema 2; see :class:`~rxspike.tracing.events.StepRecord`);

and the tracer stamps each record with a sequence number, the wall time and the current
:attr:`Tracer.step`, then hands it to every sink. :meth:`Tracer.attach` hooks a tracer onto a
graph, a node or any object with a ``set_tracer`` method (the engine, a spiking node, the agent).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any, Protocol

import numpy as np

from rxspike.tracing.events import (
    DIRECTIONS,
    RUN_PHASES,
    ClipRecord,
    MessageEvent,
    RunRecord,
    SpikeBatch,
    SpikeEvent,
    StepRecord,
    _json_fields,
    header_record,
    summarize_message,
)

__all__ = [
    "MESSAGE_PID",
    "SPIKE_PID",
    "SPIKE_POLICIES",
    "STEP_PID",
    "ChromeTraceSink",
    "JsonlSink",
    "MemorySink",
    "Sink",
    "Tracer",
    "open_sink",
]

STEP_PID = 3
"""Chrome-trace process holding the step and run records (schema 2, wall-clock time)."""
MESSAGE_PID = 1
"""Chrome-trace process holding the messages (one thread per edge, wall-clock time)."""
SPIKE_PID = 2
"""Chrome-trace process holding the spikes (one thread per population, simulated time)."""


class Sink(Protocol):
    """Where a :class:`Tracer` sends its records."""

    def start(self, start_unix: float) -> None:
        """Called once by the tracer before the first record (``start_unix``: epoch seconds)."""

    def message(self, event: MessageEvent) -> None:
        """Take one message event."""

    def spikes(self, batch: SpikeBatch) -> None:
        """Take the spikes of one recording call."""

    def close(self) -> None:
        """Flush and release resources; called once by :meth:`Tracer.close`."""


class MemorySink:
    """Keeps every record in a list, in recording order."""

    def __init__(self) -> None:
        self.records: list[MessageEvent | SpikeBatch | ClipRecord | StepRecord | RunRecord] = []
        self.start_unix: float | None = None

    def start(self, start_unix: float) -> None:
        self.start_unix = start_unix

    def message(self, event: MessageEvent) -> None:
        self.records.append(event)

    def spikes(self, batch: SpikeBatch) -> None:
        self.records.append(batch)

    def clips(self, record: ClipRecord) -> None:
        self.records.append(record)

    def step_record(self, record: StepRecord) -> None:
        self.records.append(record)

    def run_record(self, record: RunRecord) -> None:
        self.records.append(record)

    def close(self) -> None:
        """Nothing to release; the records stay available."""

    @property
    def messages(self) -> list[MessageEvent]:
        """All message events, in recording order."""
        return [r for r in self.records if isinstance(r, MessageEvent)]

    @property
    def spike_batches(self) -> list[SpikeBatch]:
        """All spike records (one per ``tracer.spikes`` call), in recording order."""
        return [r for r in self.records if isinstance(r, SpikeBatch)]

    def events(
        self,
    ) -> Iterator[MessageEvent | SpikeEvent | ClipRecord | StepRecord | RunRecord]:
        """Every record in recording order, spike batches expanded into :class:`SpikeEvent`."""
        for record in self.records:
            if isinstance(record, SpikeBatch):
                yield from record.events()
            else:
                yield record


SPIKE_POLICIES = ("all", "first", "center", "none")
"""Which spikes a file sink writes: ``all``; ``first``: all points of the first evaluation of
each step; ``center``: only batch element 0 (the UT's centre sigma point) of the first evaluation
of each step; ``none``. A spiking agent fires about 3,500 spikes per point and ~150 evaluations
per step, so ``all`` writes hundreds of MB for a short run."""


class _FileSink:
    """Common part of the file sinks: a text file opened at :meth:`start`, closed once.

    A trace is written as the run goes (so that a killed run leaves its events), not through
    a temporary file: the file only ever grows by whole records appended at its end, so a run
    killed mid-write leaves at most a torn last record, which :func:`rxspike.tracing.read_trace`
    drops with a warning (an unterminated Chrome trace is read as if closed).

    Args:
        path: The file.
        spikes: One of :data:`SPIKE_POLICIES`.
    """

    def __init__(self, path: str | Path, spikes: str = "all") -> None:
        if spikes not in SPIKE_POLICIES:
            raise ValueError(
                f"trace sink {path}: spikes must be one of {SPIKE_POLICIES}, got {spikes!r}"
            )
        self.path = Path(path)
        self.spike_policy = spikes
        self._first_evaluation: dict[int | None, int] = {}
        self._file: IO[str] | None = None

    def _keep(self, batch: SpikeBatch) -> bool:
        """Whether ``batch`` passes the spike policy."""
        policy = self.spike_policy
        if policy == "all":
            return True
        if policy == "none":
            return False
        first = self._first_evaluation.setdefault(batch.step, batch.evaluation)
        return batch.evaluation == first and (policy == "first" or batch.batch == 0)

    def start(self, start_unix: float) -> None:
        self._file = self.path.open("w", encoding="utf-8")
        self._begin(start_unix)

    def _begin(self, start_unix: float) -> None:
        raise NotImplementedError

    def _write(self, text: str) -> None:
        if self._file is None:
            raise RuntimeError(f"trace sink {self.path}: not started or already closed")
        self._file.write(text)

    def close(self) -> None:
        if self._file is None:
            return
        try:
            self._end()
        finally:
            self._file.close()
            self._file = None

    def _end(self) -> None:
        """Write the trailer (nothing by default)."""


class JsonlSink(_FileSink):
    """JSON lines: a header line, then one record per line (schema in :mod:`.events`)."""

    def _begin(self, start_unix: float) -> None:
        self._write(json.dumps(header_record(start_unix)) + "\n")

    def message(self, event: MessageEvent) -> None:
        self._write(json.dumps(event.to_json()) + "\n")

    def spikes(self, batch: SpikeBatch) -> None:
        if self._keep(batch):
            self._write(json.dumps(batch.to_json()) + "\n")

    def clips(self, record: ClipRecord) -> None:
        self._write(json.dumps(record.to_json()) + "\n")

    def step_record(self, record: StepRecord) -> None:
        self._write(json.dumps(record.to_json()) + "\n")

    def run_record(self, record: RunRecord) -> None:
        self._write(json.dumps(record.to_json()) + "\n")


class ChromeTraceSink(_FileSink):
    """Chrome Trace Event format (JSON object with ``traceEvents``), opens in Perfetto.

    Process :data:`MESSAGE_PID` has one thread per edge; every message is an instant event
    (``"ph": "i"``, thread scope) named ``"<edge>.<direction>"`` at its wall time, with the full
    :meth:`MessageEvent.to_json` record as ``args``. Process :data:`SPIKE_PID` has one thread per
    population; every spike is an instant event named ``"spike"`` whose ``args`` hold
    ``population, neuron, t, batch, evaluation, seq, wall, step``. Its timestamp is on a
    simulated-time axis on which evaluations are laid end to end: an evaluation starts where the
    latest spike of the earlier evaluations was, so ``ts = 1e6 * (origin + t)``. Thread and
    process names are metadata events (``"ph": "M"``). All ``ts`` are microseconds.
    """

    def __init__(self, path: str | Path, spikes: str = "all") -> None:
        super().__init__(path, spikes)
        self._tids: dict[tuple[int, str], int] = {}
        self._origins: dict[int, float] = {}
        self._sim_end = 0.0
        self._first = True

    def _event(self, text: str) -> None:
        self._write(text if self._first else ",\n" + text)
        self._first = False

    def _begin(self, start_unix: float) -> None:
        header = json.dumps(header_record(start_unix))
        self._write('{"otherData": ' + header + ',\n"traceEvents": [\n')
        for pid, name in (
            (MESSAGE_PID, "messages (wall clock)"),
            (SPIKE_PID, "spikes (simulated time)"),
            (STEP_PID, "steps (wall clock)"),
        ):
            self._event(
                json.dumps(
                    {
                        "name": "process_name",
                        "ph": "M",
                        "ts": 0,
                        "pid": pid,
                        "tid": 0,
                        "args": {"name": name},
                    }
                )
            )

    def _tid(self, pid: int, name: str) -> int:
        key = (pid, name)
        tid = self._tids.get(key)
        if tid is None:
            tid = self._tids[key] = 1 + sum(1 for p, _ in self._tids if p == pid)
            self._event(
                json.dumps(
                    {
                        "name": "thread_name",
                        "ph": "M",
                        "ts": 0,
                        "pid": pid,
                        "tid": tid,
                        "args": {"name": name},
                    }
                )
            )
        return tid

    def message(self, event: MessageEvent) -> None:
        tid = self._tid(MESSAGE_PID, event.edge)
        self._event(
            json.dumps(
                {
                    "name": f"{event.edge}.{event.direction}",
                    "cat": "message",
                    "ph": "i",
                    "s": "t",
                    "ts": event.wall * 1e6,
                    "pid": MESSAGE_PID,
                    "tid": tid,
                    "args": event.to_json(),
                }
            )
        )

    def clips(self, record: ClipRecord) -> None:
        tid = self._tid(MESSAGE_PID, f"clipped inputs ({record.node})")
        self._event(json.dumps({
            "name": "clipped", "cat": "clips", "ph": "i", "s": "t", "ts": record.wall * 1e6,
            "pid": MESSAGE_PID, "tid": tid, "args": record.to_json(),
        }))

    def step_record(self, record: StepRecord) -> None:
        self._instant(f"step {record.step}", "step", "steps", record.wall, record.to_json())

    def run_record(self, record: RunRecord) -> None:
        self._instant(f"run {record.phase}", "run", "run", record.wall, record.to_json())

    def _instant(self, name: str, cat: str, thread: str, wall: float, args: dict[str, Any]) -> None:
        tid = self._tid(STEP_PID, thread)
        self._event(json.dumps({
            "name": name, "cat": cat, "ph": "i", "s": "t", "ts": wall * 1e6, "pid": STEP_PID,
            "tid": tid, "args": args,
        }))

    def spikes(self, batch: SpikeBatch) -> None:
        if len(batch) == 0 or not self._keep(batch):
            return
        tid = self._tid(SPIKE_PID, batch.population)
        origin = self._origins.setdefault(batch.evaluation, self._sim_end)
        self._sim_end = max(self._sim_end, origin + float(batch.times.max()))
        shared = (
            f'"population": {json.dumps(batch.population)}, "batch": {batch.batch}, '
            f'"evaluation": {batch.evaluation}, "seq": {batch.seq}, "wall": {batch.wall!r}, '
            f'"step": {json.dumps(batch.step)}'
        )
        head = f'{{"name": "spike", "cat": "spike", "ph": "i", "s": "t", "pid": {SPIKE_PID}, '
        lines = [
            f'{head}"tid": {tid}, "ts": {(origin + t) * 1e6!r}, '
            f'"args": {{"neuron": {n}, "t": {t!r}, {shared}}}}}'
            for n, t in zip(batch.neurons.tolist(), batch.times.tolist(), strict=True)
        ]
        self._event(",\n".join(lines))

    def _end(self) -> None:
        self._write('\n],\n"displayTimeUnit": "ms"}\n')


def open_sink(path: str | Path, spikes: str = "all") -> JsonlSink | ChromeTraceSink:
    """A file sink chosen by suffix: ``.jsonl`` gives JSON lines, ``.json`` a Chrome trace;
    ``spikes`` is the sink's spike policy (:data:`SPIKE_POLICIES`)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".jsonl":
        return JsonlSink(path, spikes)
    if suffix == ".json":
        return ChromeTraceSink(path, spikes)
    raise ValueError(
        f"trace path {str(path)!r}: use a .jsonl suffix (JSON lines) or .json (Chrome trace)"
    )


def _as_1d(values: Any, dtype: type, what: str, population: str) -> np.ndarray:
    arr = np.asarray(values)
    if arr.ndim != 1:
        raise ValueError(
            f"tracer.spikes: {what} of population {population!r} must be 1-D, got shape {arr.shape}"
        )
    if arr.size and not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"tracer.spikes: {what} of population {population!r} must be numeric")
    out: np.ndarray = np.array(arr, dtype=dtype)
    out.flags.writeable = False
    return out


class Tracer:
    """Records message and spike events and sends them to sinks.

    Args:
        sinks: Where records go; none given means one :class:`MemorySink`.

    Attributes:
        sinks: The sinks, in the order given.
        step: Stamped on every record that does not pass its own ``step`` (set it from the run
            loop); None by default.

    Use it as a context manager (``with Tracer(...) as tracer:``) or call :meth:`close`, which
    detaches it from everything it was attached to and flushes and closes the sinks.
    """

    def __init__(self, *sinks: Sink) -> None:
        self.sinks: tuple[Sink, ...] = sinks if sinks else (MemorySink(),)
        self.step: int | None = None
        self.start_unix = time.time()
        self._t0 = time.perf_counter()
        self._seq = 0
        self._evaluation = -1
        self._detachers: list[Callable[[], None]] = []
        self._closed = False
        for sink in self.sinks:
            sink.start(self.start_unix)

    @classmethod
    def to_file(cls, path: str | Path, *extra: Sink) -> Tracer:
        """A tracer writing to ``path`` (see :func:`open_sink`) and to the ``extra`` sinks."""
        return cls(open_sink(path), *extra)

    # ------------------------------------------------------------------ recording
    @property
    def memory(self) -> MemorySink:
        """The first :class:`MemorySink` among the sinks (LookupError if there is none)."""
        for sink in self.sinks:
            if isinstance(sink, MemorySink):
                return sink
        raise LookupError("this tracer has no MemorySink")

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    def _stamp(self) -> tuple[int, float]:
        if self._closed:
            raise RuntimeError("the tracer is closed; create a new one to record more events")
        seq = self._seq
        self._seq += 1
        return seq, time.perf_counter() - self._t0

    def message(
        self,
        edge: str,
        direction: str,
        node: str,
        message: Any,
        *,
        wave: int | None = None,
        step: int | None = None,
    ) -> MessageEvent:
        """Record one emitted message (a :class:`~rxspike.gaussian.Gaussian`) and return it.

        ``direction`` is ``"forward"``, ``"backward"`` or ``"marginal"``; ``node`` names the
        sender (``""`` for marginals). See :func:`~rxspike.tracing.events.summarize_message`.
        """
        if direction not in DIRECTIONS:
            raise ValueError(
                f"tracer.message: edge {edge!r}: direction must be one of {DIRECTIONS}, "
                f"got {direction!r}"
            )
        form, mean, var, logdet = summarize_message(message)
        seq, wall = self._stamp()
        event = MessageEvent(
            seq,
            wall,
            str(edge),
            direction,
            str(node),
            int(message.dim),
            form,
            mean,
            var,
            logdet,
            self.step if step is None else step,
            wave,
        )
        for sink in self.sinks:
            sink.message(event)
        return event

    def next_evaluation(self) -> int:
        """Start a new simulator evaluation and return its id (0, 1, 2, ...)."""
        self._evaluation += 1
        return self._evaluation

    def spikes(
        self,
        population: str,
        neurons: Any,
        times: Any,
        *,
        batch: int = 0,
        evaluation: int | None = None,
        step: int | None = None,
    ) -> SpikeBatch:
        """Record spikes given as parallel 1-D arrays and return the record.

        Args:
            population: Population name.
            neurons: Neuron indices (integers >= 0), shape ``(n,)``.
            times: Simulated spike times in seconds (finite), shape ``(n,)``.
            batch: Batch index of these spikes.
            evaluation: Evaluation id; None means the latest :meth:`next_evaluation` (which is
                called first if it never was).
        """
        population = str(population)
        n = _as_1d(neurons, np.int64, "neurons", population)
        t = _as_1d(times, np.float64, "times", population)
        if n.shape != t.shape:
            raise ValueError(
                f"tracer.spikes: population {population!r}: neurons and times have different "
                f"lengths ({n.size} and {t.size})"
            )
        if n.size and (n.min() < 0 or not np.array_equal(n, np.asarray(neurons))):
            raise ValueError(
                f"tracer.spikes: population {population!r}: neuron indices must be integers >= 0"
            )
        if not np.all(np.isfinite(t)):
            raise ValueError(f"tracer.spikes: population {population!r}: times must be finite")
        if evaluation is None:
            evaluation = self._evaluation if self._evaluation >= 0 else self.next_evaluation()
        seq, wall = self._stamp()
        record = SpikeBatch(
            seq,
            wall,
            population,
            n,
            t,
            int(batch),
            int(evaluation),
            self.step if step is None else step,
        )
        for sink in self.sinks:
            sink.spikes(record)
        return record

    def clips(
        self, node: str, counts: dict[str, int], *, evaluation: int, step: int | None = None
    ) -> ClipRecord:
        """Record the inputs ``node`` clipped per population in one evaluation (populations
        with a zero count are left out) and return the record. Sinks without a ``clips``
        method (a live view) skip it."""
        seq, wall = self._stamp()
        record = ClipRecord(
            seq, wall, str(node), int(evaluation),
            {str(k): int(v) for k, v in counts.items() if v},
            self.step if step is None else step,
        )
        for sink in self.sinks:
            take = getattr(sink, "clips", None)
            if callable(take):
                take(record)
        return record

    def step_record(self, step: int, fields: dict[str, Any]) -> StepRecord:
        """Record what a replay shows of step ``step`` of an episode (``fields``: JSON data,
        e.g. position, force, plan) and return the record. Sinks without a ``step_record``
        method skip it.

        Raises:
            ValueError: ``step`` is not an integer >= 0, or a field is not JSON data.
        """
        if isinstance(step, bool) or int(step) != step or step < 0:
            raise ValueError(f"tracer.step_record: step must be an integer >= 0, got {step!r}")
        fields = _json_fields(fields, f"tracer.step_record (step {step})")
        seq, wall = self._stamp()
        record = StepRecord(seq, wall, int(step), fields)
        self._offer("step_record", record)
        return record

    def run_record(self, phase: str, fields: dict[str, Any]) -> RunRecord:
        """Record the run's description (``phase`` ``"begin"``) or its outcome (``"end"``).

        Raises:
            ValueError: unknown ``phase``, or a field is not JSON data.
        """
        if phase not in RUN_PHASES:
            raise ValueError(f"tracer.run_record: phase must be one of {RUN_PHASES}, got {phase!r}")
        fields = _json_fields(fields, f"tracer.run_record ({phase})")
        seq, wall = self._stamp()
        record = RunRecord(seq, wall, phase, fields)
        self._offer("run_record", record)
        return record

    def _offer(self, method: str, record: Any) -> None:
        for sink in self.sinks:
            take = getattr(sink, method, None)
            if callable(take):
                take(record)

    def spike_trains(
        self,
        population: str,
        trains: Any,
        *,
        evaluation: int | None = None,
        batch_ids: Any = None,
    ) -> list[SpikeBatch]:
        """Record a :class:`rxspike.sim.spikes.SpikeTrains` (CSR layout): one record per batch
        element, each with the neuron indices and times of all its spikes. ``batch_ids``
        ``(batch,)`` relabels the batch elements (e.g. the sigma points a population saw)."""
        counts = np.asarray(trains.counts)
        rows = np.repeat(np.arange(counts.size) % trains.n_neurons, counts.ravel())
        bounds = np.concatenate(([0], np.cumsum(counts.sum(axis=1))))
        ids = range(trains.batch) if batch_ids is None else [int(b) for b in batch_ids]
        return [
            self.spikes(
                population,
                rows[bounds[b] : bounds[b + 1]],
                trains.times[bounds[b] : bounds[b + 1]],
                batch=label,
                evaluation=evaluation,
            )
            for b, label in enumerate(ids)
        ]

    # ------------------------------------------------------------------ attaching
    def attach(self, target: Any) -> None:
        """Record what ``target`` emits until :meth:`close` (or :meth:`detach_all`).

        ``target`` is anything with a ``set_tracer(tracer)`` method: an engine
        :class:`~rxspike.engine.FactorGraph` (every message and marginal it computes, nodes added
        later included), a :class:`~rxspike.engine.Node` (its outbound messages; a
        :class:`rxspike.spiking.SpikingNode` also its spikes, which the tracer receives by
        subscribing to ``node.spikes``) or an agent (both of its graphs, so its spiking
        transition nodes). It gets ``target.set_tracer(self)`` now and
        ``target.set_tracer(None)`` on detach. Only what the engine actually computes is
        recorded: attaching subscribes to no message stream, so it changes nothing in what is
        computed.

        Raises:
            TypeError: ``target`` has no ``set_tracer``.
        """
        setter = getattr(target, "set_tracer", None)
        if not callable(setter):
            raise TypeError(
                f"Tracer.attach: cannot trace a {type(target).__name__}: expected an object "
                "with a set_tracer(tracer) method (a FactorGraph, a Node, a spiking node, "
                "an agent)"
            )
        setter(self)
        self._detachers.append(lambda: setter(None))

    def detach_all(self) -> None:
        """Undo every :meth:`attach` (the tracer stays open)."""
        detachers, self._detachers = self._detachers, []
        for detach in reversed(detachers):
            detach()

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        """Detach, then flush and close every sink (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self.detach_all()
        finally:
            for sink in self.sinks:
                sink.close()

    def __enter__(self) -> Tracer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
