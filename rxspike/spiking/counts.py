"""What a neuromorphic chip would pay for one spiking evaluation: operation counts.

:class:`OperationCounts` adds up over evaluations (``a + b``). The counts follow the NIR graph
of the function (:mod:`rxspike.neuromorphic.export`):

* ``input_spikes``: spikes of the input (P) populations; ``output_spikes``: of Q (network
  form; 0 in the direct form).
* ``synaptic_events``: spikes x fan-out. Network form: a P spike reaches the ``N_Q`` neurons
  of Q and a Q spike the ``m`` outputs of the read-out; direct form: a P spike reaches the
  ``m`` outputs of its read-out.
* ``active_neuron_seconds`` / ``inactive_neuron_seconds``: neurons x simulated time, summed
  over the points, for the populations that receive a current (the selected pieces and Q) and
  for the gated-off ones. A time-stepped chip (Loihi updates every neuron every step) makes
  ``neuron_seconds / dt`` neuron updates at a chip time step ``dt``
  (:meth:`chip_updates`).
* ``event_checks``: the event-driven simulator's own updates: the exact (neuron, interval)
  checks of the network kernel (0 in the direct form), beside ``closed_form_trains`` (one
  closed-form spike train per active input neuron and point).
* ``cpu_s``: process CPU time of the evaluations (measured around :meth:`evaluate`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

__all__ = ["OperationCounts", "operations_summary"]


@dataclass(frozen=True)
class OperationCounts:
    """Operation counts of spiking evaluations (see the module docstring)."""

    evaluations: int = 0
    points: int = 0
    input_spikes: int = 0
    output_spikes: int = 0
    synaptic_events: int = 0
    active_neuron_seconds: float = 0.0
    inactive_neuron_seconds: float = 0.0
    event_checks: int = 0
    closed_form_trains: int = 0
    cpu_s: float = 0.0

    def __add__(self, other: OperationCounts) -> OperationCounts:
        return OperationCounts(
            **{f.name: getattr(self, f.name) + getattr(other, f.name) for f in fields(self)}
        )

    def __sub__(self, other: OperationCounts) -> OperationCounts:
        return OperationCounts(
            **{f.name: getattr(self, f.name) - getattr(other, f.name) for f in fields(self)}
        )

    def chip_updates(self, dt: float) -> tuple[int, int]:
        """``(active, inactive)`` neuron updates of a chip stepping every neuron every ``dt``
        seconds."""
        return (
            math.ceil(self.active_neuron_seconds / dt - 1e-9),
            math.ceil(self.inactive_neuron_seconds / dt - 1e-9),
        )

    def scaled(self, factor: float) -> dict[str, float]:
        """Every count times ``factor`` (e.g. ``1 / evaluations``: the mean per message)."""
        return {k: v * factor for k, v in asdict(self).items()}

    def to_dict(self) -> dict[str, Any]:
        """The counts as a JSON-ready dict."""
        return asdict(self)

    @classmethod
    def of(cls, sf: Any, ev: Any, cpu_s: float = 0.0) -> OperationCounts:
        """The counts of one :class:`~rxspike.spiking.Evaluation` ``ev`` of ``sf``."""
        n = ev.values.shape[0]
        duration = sf.readout.settle + sf.readout.window
        sizes = [np.array([p.ensemble.n_neurons for p in ps]) for ps in sf.pieces]
        total_p = int(sum(s.sum() for s in sizes))
        active_p = int(sum(s[ev.pieces[:, t]].sum() for t, s in enumerate(sizes)))
        network = sf.form == "network"
        n_q = sf.output.n_neurons if network else 0
        m = sf.dim_out
        synaptic = ev.input_spikes * (n_q if network else m) + ev.output_spikes * m
        return cls(
            evaluations=1,
            points=n,
            input_spikes=int(ev.input_spikes),
            output_spikes=int(ev.output_spikes),
            synaptic_events=int(synaptic),
            active_neuron_seconds=(active_p + n * n_q) * duration,
            inactive_neuron_seconds=(n * total_p - active_p) * duration,
            event_checks=int(ev.updates),
            closed_form_trains=active_p,
            cpu_s=float(cpu_s),
        )


def operations_summary(counts: OperationCounts, steps: int) -> dict[str, Any]:
    """The counts of an episode of ``steps`` agent steps: ``episode`` (totals),
    ``per_message`` (mean per evaluation: one message = the forward and backward messages of
    one batch of sigma points) and ``per_step`` (mean per planning step, filtering included)."""
    total = counts.to_dict()
    return {
        "episode": total,
        "per_message": counts.scaled(1.0 / counts.evaluations) if counts.evaluations else None,
        "per_step": counts.scaled(1.0 / steps) if steps else None,
    }
