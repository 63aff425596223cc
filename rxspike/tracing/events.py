"""Trace events and their JSON schema (documented in ``docs/tracing.md``).

Two kinds of events are recorded:

* :class:`MessageEvent` — one emission of a Gaussian message on an edge stream: which edge, which
  direction (``"forward"``, ``"backward"`` or ``"marginal"``), which node sent it, its dimension,
  and a summary of the message (mean vector, marginal variances, log-determinant of the
  covariance). Messages without a moment form (flat or partly flat messages) are summarised by
  their ``form`` only.
* :class:`SpikeEvent` — one spike of one neuron: population, neuron index, simulated time (s),
  batch index and evaluation id. The simulator hands spikes over as arrays; they are stored as
  :class:`SpikeBatch` records (one per recording call) and expanded into :class:`SpikeEvent`
  objects only on request.

Times: ``wall`` is wall-clock seconds since the tracer started (``time.perf_counter``); ``t`` is
simulated time in seconds, counted from the start of the evaluation.

Schema 2 adds what a replay of a run needs (:mod:`rxspike.web`): a :class:`StepRecord` per
step of an episode (the application's per-step values: for the Mountain Car the position, the
engine force and the plan) and :class:`RunRecord` (the run's description and, at its end, its
outcome). Schema-1 files have neither and are still read.

JSON lines records (one object per line) are exactly the records' ``to_json``, distinguished by
their ``"type"`` key (``"message"``, ``"spikes"``, ``"clips"``, ``"step"``, ``"run"``); the first
line is a ``"header"`` record (:func:`header_record`).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "DIRECTIONS",
    "FORMS",
    "SCHEMA_VERSION",
    "MessageEvent",
    "RunRecord",
    "SpikeBatch",
    "SpikeEvent",
    "StepRecord",
    "header_record",
    "summarize_message",
]

SCHEMA_VERSION = 2
"""Version of the JSON schema written by the sinks (bumped when records are added or changed;
readers accept every version up to this one). 1: messages, spikes, clips; 2: also step and run
records."""

DIRECTIONS = ("forward", "backward", "marginal")
"""Allowed values of :attr:`MessageEvent.direction`."""

FORMS = ("moments", "flat", "canonical")
"""Allowed values of :attr:`MessageEvent.form`: a moment form exists; the flat message (zero
precision); a canonical-only message (partly flat or improper: no mean or covariance)."""


def summarize_message(
    message: Any,
) -> tuple[str, tuple[float, ...] | None, tuple[float, ...] | None, float | None]:
    """Summarise a Gaussian message as ``(form, mean, var, logdet)``.

    ``mean`` is the mean vector ``(d,)``, ``var`` the diagonal of the covariance ``(d,)`` and
    ``logdet`` is ``log det V`` (None for a singular covariance, e.g. a point mass). A message
    without a moment form (flat, partly flat or improper) gives ``("flat" | "canonical", None,
    None, None)``: nothing is computed from an improper message beyond telling it apart.
    """
    if not message.has_moments:
        return ("flat" if message.is_flat else "canonical"), None, None, None
    mean = tuple(float(v) for v in message.mean)
    var = tuple(float(v) for v in message.var)
    logdet = float(message.logdet_cov())
    return "moments", mean, var, (logdet if math.isfinite(logdet) else None)


def _tuple_or_none(values: Any) -> tuple[float, ...] | None:
    return None if values is None else tuple(float(v) for v in values)


@dataclass(frozen=True)
class MessageEvent:
    """One message emitted on one edge stream.

    Attributes:
        seq: Sequence number of the recording call in its tracer (0, 1, 2, ...; shared by all
            spikes of one call, unique for messages).
        wall: Wall-clock time of the emission, seconds since the tracer started.
        edge: Edge name.
        direction: ``"forward"``, ``"backward"`` or ``"marginal"``.
        node: Name of the node that sent the message (``""`` for a marginal or an open edge end).
        dim: Dimension of the message.
        form: One of :data:`FORMS`.
        mean: Mean vector (length ``dim``), or None without a moment form.
        var: Marginal variances, the diagonal of the covariance (length ``dim``), or None.
        logdet: ``log det`` of the covariance, or None (singular covariance or no moment form).
        step: Agent/experiment step during which it was emitted, or None.
        wave: Propagation wave number of the graph, or None.
    """

    seq: int
    wall: float
    edge: str
    direction: str
    node: str
    dim: int
    form: str
    mean: tuple[float, ...] | None
    var: tuple[float, ...] | None
    logdet: float | None
    step: int | None = None
    wave: int | None = None

    def to_json(self) -> dict[str, Any]:
        """The JSON-lines record (``"type": "message"`` plus every attribute)."""
        return {
            "type": "message",
            "seq": self.seq,
            "wall": self.wall,
            "edge": self.edge,
            "direction": self.direction,
            "node": self.node,
            "dim": self.dim,
            "form": self.form,
            "mean": None if self.mean is None else list(self.mean),
            "var": None if self.var is None else list(self.var),
            "logdet": self.logdet,
            "step": self.step,
            "wave": self.wave,
        }

    @classmethod
    def from_json(cls, record: dict[str, Any]) -> MessageEvent:
        """Inverse of :meth:`to_json` (also accepts the ``args`` of a Chrome trace event)."""
        return cls(
            seq=int(record["seq"]),
            wall=float(record["wall"]),
            edge=str(record["edge"]),
            direction=str(record["direction"]),
            node=str(record["node"]),
            dim=int(record["dim"]),
            form=str(record["form"]),
            mean=_tuple_or_none(record["mean"]),
            var=_tuple_or_none(record["var"]),
            logdet=None if record["logdet"] is None else float(record["logdet"]),
            step=record.get("step"),
            wave=record.get("wave"),
        )


@dataclass(frozen=True)
class SpikeEvent:
    """One spike.

    Attributes:
        seq: Sequence number of the recording call that delivered it.
        wall: Wall-clock time of that call, seconds since the tracer started.
        population: Population (ensemble) name.
        neuron: Neuron index within the population.
        t: Simulated spike time, seconds from the start of the evaluation.
        batch: Batch index (independent input evaluated in parallel).
        evaluation: Id of the simulator evaluation the spike belongs to.
        step: Agent/experiment step, or None.
    """

    seq: int
    wall: float
    population: str
    neuron: int
    t: float
    batch: int
    evaluation: int
    step: int | None = None


@dataclass(frozen=True, eq=False)
class SpikeBatch:
    """The spikes of one ``tracer.spikes`` call: parallel arrays, shape ``(n,)`` each.

    ``neurons`` (int64) and ``times`` (float64, simulated seconds) are read-only arrays; all
    other attributes are shared by the ``n`` spikes (see :class:`SpikeEvent`).
    """

    seq: int
    wall: float
    population: str
    neurons: np.ndarray
    times: np.ndarray
    batch: int
    evaluation: int
    step: int | None = None

    def __len__(self) -> int:
        return int(self.neurons.size)

    def events(self) -> Iterator[SpikeEvent]:
        """The spikes as :class:`SpikeEvent` objects, in array order."""
        for neuron, t in zip(self.neurons.tolist(), self.times.tolist(), strict=True):
            yield SpikeEvent(
                self.seq,
                self.wall,
                self.population,
                neuron,
                t,
                self.batch,
                self.evaluation,
                self.step,
            )

    def to_json(self) -> dict[str, Any]:
        """The JSON-lines record: ``"type": "spikes"``, the shared fields, ``neuron`` and ``t``
        lists."""
        return {
            "type": "spikes",
            "seq": self.seq,
            "wall": self.wall,
            "population": self.population,
            "batch": self.batch,
            "evaluation": self.evaluation,
            "step": self.step,
            "neuron": self.neurons.tolist(),
            "t": self.times.tolist(),
        }

    @classmethod
    def from_json(cls, record: dict[str, Any]) -> SpikeBatch:
        """Inverse of :meth:`to_json`.

        Raises:
            ValueError: ``neuron`` and ``t`` are not 1-D lists of one length.
        """
        neurons = np.asarray(record["neuron"], dtype=np.int64)
        times = np.asarray(record["t"], dtype=np.float64)
        if neurons.ndim != 1 or times.shape != neurons.shape:
            raise ValueError(
                f"spikes: 'neuron' and 't' must be lists of one length, got shapes "
                f"{neurons.shape} and {times.shape}"
            )
        neurons.flags.writeable = False
        times.flags.writeable = False
        return cls(
            seq=int(record["seq"]),
            wall=float(record["wall"]),
            population=str(record["population"]),
            neurons=neurons,
            times=times,
            batch=int(record["batch"]),
            evaluation=int(record["evaluation"]),
            step=record.get("step"),
        )


@dataclass(frozen=True)
class ClipRecord:
    """The inputs a spiking node clipped to its populations' domains in one evaluation.

    Attributes:
        seq, wall, step: as for the other records.
        node: Name of the node that evaluated.
        evaluation: Id of the evaluation (as in its spike batches).
        counts: Per population, the clipped points (only populations with at least one).
    """

    seq: int
    wall: float
    node: str
    evaluation: int
    counts: dict[str, int]
    step: int | None = None

    def to_json(self) -> dict[str, Any]:
        """The JSON-lines record: ``"type": "clips"`` and the fields above."""
        return {
            "type": "clips",
            "seq": self.seq,
            "wall": self.wall,
            "node": self.node,
            "evaluation": self.evaluation,
            "step": self.step,
            "counts": dict(self.counts),
        }

    @classmethod
    def from_json(cls, record: dict[str, Any]) -> ClipRecord:
        """Inverse of :meth:`to_json`."""
        return cls(
            seq=int(record["seq"]),
            wall=float(record["wall"]),
            node=str(record["node"]),
            evaluation=int(record["evaluation"]),
            counts={str(k): int(v) for k, v in record["counts"].items()},
            step=record.get("step"),
        )


def _json_fields(fields: Any, what: str) -> dict[str, Any]:
    """``fields`` as a dict with string keys whose values survive a JSON round trip (numbers,
    strings, booleans, None, lists and dicts of them); numpy scalars and arrays become floats and
    lists. Raises ValueError naming the key otherwise."""
    if not isinstance(fields, dict):
        raise ValueError(f"{what}: fields must be a dict, got {type(fields).__name__}")

    def plain(value: Any, key: str) -> Any:
        if value is None or isinstance(value, (bool, str, int, float)):
            return value
        if isinstance(value, np.ndarray):
            return [plain(v, key) for v in value.tolist()]
        if isinstance(value, np.generic):
            return value.item()
        if isinstance(value, (list, tuple)):
            return [plain(v, key) for v in value]
        if isinstance(value, dict):
            return {str(k): plain(v, key) for k, v in value.items()}
        raise ValueError(f"{what}: field {key!r} holds a {type(value).__name__}, not JSON data")

    return {str(k): plain(v, str(k)) for k, v in fields.items()}


@dataclass(frozen=True)
class StepRecord:
    """One step of an episode, as an application describes it (schema 2).

    Attributes:
        seq, wall: as for the other records (a message with a smaller ``seq`` came before).
        step: The episode's step (0: the initial observation, before any action).
        fields: The application's values at this step, JSON data (the Mountain Car's:
            ``position``, ``velocity``, ``action``, ``force``, ``free_energy``, ``plan`` (list of
            planned positions or None) and ``evaluation`` (the id of the spiking evaluation its
            raster shows, or None)).
    """

    seq: int
    wall: float
    step: int
    fields: dict[str, Any]

    def to_json(self) -> dict[str, Any]:
        """The JSON-lines record: ``"type": "step"``, ``seq``, ``wall``, ``step``, ``fields``."""
        return {"type": "step", "seq": self.seq, "wall": self.wall, "step": self.step,
                "fields": self.fields}

    @classmethod
    def from_json(cls, record: dict[str, Any]) -> StepRecord:
        """Inverse of :meth:`to_json`."""
        return cls(int(record["seq"]), float(record["wall"]), int(record["step"]),
                   _json_fields(record["fields"], "step record"))


@dataclass(frozen=True)
class RunRecord:
    """A description of the run (schema 2): written at its start (``phase`` ``"begin"``:
    controller, transition, goal, steps, ...) and at its end (``"end"``: the outcome).

    Attributes:
        seq, wall: as for the other records.
        phase: ``"begin"`` or ``"end"``.
        fields: JSON data.
    """

    seq: int
    wall: float
    phase: str
    fields: dict[str, Any]

    def to_json(self) -> dict[str, Any]:
        """The JSON-lines record: ``"type": "run"``, ``seq``, ``wall``, ``phase``, ``fields``."""
        return {"type": "run", "seq": self.seq, "wall": self.wall, "phase": self.phase,
                "fields": self.fields}

    @classmethod
    def from_json(cls, record: dict[str, Any]) -> RunRecord:
        """Inverse of :meth:`to_json`."""
        phase = str(record["phase"])
        if phase not in RUN_PHASES:
            raise ValueError(f"run record: phase must be one of {RUN_PHASES}, got {phase!r}")
        return cls(int(record["seq"]), float(record["wall"]), phase,
                   _json_fields(record["fields"], "run record"))


RUN_PHASES = ("begin", "end")
"""Allowed values of :attr:`RunRecord.phase`."""


def header_record(start_unix: float) -> dict[str, Any]:
    """First JSON-lines record: ``{"type": "header", "schema": 2, "start_unix": ...}``."""
    return {"type": "header", "schema": SCHEMA_VERSION, "start_unix": start_unix}
