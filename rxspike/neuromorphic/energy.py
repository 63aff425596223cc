"""Energy estimates from operation counts and published per-operation energies.

Every figure here is an **estimate**: per-operation energies times counts
(:class:`rxspike.spiking.counts.OperationCounts`). It leaves out memory traffic off the core,
static (leakage) power, the host that computes the input currents and the unscented
transform, and the chip's input/output. Sources (docs/neuromorphic.md has the table):

* Loihi (14 nm): 23.6 pJ per synaptic spike operation, 81 / 52 pJ per active / inactive
  neuron update, 1.7 pJ per within-tile spike (Davies et al. 2018, IEEE Micro 38(1), Table 2).
  rxspike counts a neuron's update as active when its population receives a current (selected
  pieces and Q), inactive when it is gated off.
* TrueNorth: 26 pJ per synaptic event (Merolla et al. 2014, Science 345:668); no neuron-update
  figure, so only the synaptic part is estimated.
* Loihi 2 (Hala Point): at most about 6.8 pJ per synaptic operation, system level (Intel, 17
  April 2024); synaptic part only.
* The analytic transition: floating-point multiply-adds at 4.6 pJ each (fp32 multiply 3.7 pJ +
  add 0.9 pJ, 45 nm, Horowitz ISSCC 2014). rxspike computes in float64, which costs more; the
  figure is the fp32 one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rxspike.spiking.counts import OperationCounts

__all__ = [
    "ANALYTIC_MACS_PER_POINT",
    "DEFAULT_CHIP_DT",
    "ENERGY_MODELS",
    "FP32_MAC_PJ",
    "EnergyModel",
    "analytic_flops",
    "energy_estimate",
]

DEFAULT_CHIP_DT = 1e-4
"""Chip time step (s) of the estimates: the step at which a time-stepped simulation of the
network (Norse, docs/neuromorphic.md) agrees with the event-driven one to 0.3% of dv's span."""

FP32_MAC_PJ = 4.6
"""pJ per fp32 multiply-add, 45 nm (Horowitz, ISSCC 2014: 3.7 pJ multiply + 0.9 pJ add)."""

ANALYTIC_MACS_PER_POINT = 42
"""Multiply-adds of the analytic Mountain Car transition at one point, counted with
sqrt and reciprocal at 4 multiply-adds each (Newton steps) and tanh at 15: gravity (x >= 0
branch, the costlier) 21, friction 1, engine 16, the sums of g 4."""


@dataclass(frozen=True)
class EnergyModel:
    """Per-operation energies (pJ) of a chip; None where the source gives no figure."""

    name: str
    synaptic_op_pj: float
    active_update_pj: float | None
    inactive_update_pj: float | None
    spike_pj: float | None
    source: str


ENERGY_MODELS = {
    "loihi": EnergyModel("loihi", 23.6, 81.0, 52.0, 1.7,
                         "Davies et al. 2018, IEEE Micro 38(1), Table 2"),
    "truenorth": EnergyModel("truenorth", 26.0, None, None, None,
                             "Merolla et al. 2014, Science 345:668"),
    "loihi2-system": EnergyModel("loihi2-system", 6.8, None, None, None,
                                 "Intel Hala Point release, 17 Apr 2024 (system level)"),
}
"""The published chips' :class:`EnergyModel` by name (the CLI's ``--chip``)."""


def energy_estimate(
    counts: OperationCounts,
    model: EnergyModel | str = "loihi",
    *,
    chip_dt: float = DEFAULT_CHIP_DT,
    per: float = 1.0,
) -> dict[str, Any]:
    """The estimated energy (joules) of ``counts`` on ``model``, split by operation, each
    divided by ``per`` (e.g. the number of messages). Parts the model has no figure for are
    None and left out of ``total_j``."""
    m = ENERGY_MODELS[model] if isinstance(model, str) else model
    active, inactive = counts.chip_updates(chip_dt)
    spikes = counts.input_spikes + counts.output_spikes
    parts = {
        "synaptic_j": counts.synaptic_events * m.synaptic_op_pj * 1e-12,
        "active_updates_j": None if m.active_update_pj is None
        else active * m.active_update_pj * 1e-12,
        "inactive_updates_j": None if m.inactive_update_pj is None
        else inactive * m.inactive_update_pj * 1e-12,
        "spikes_j": None if m.spike_pj is None else spikes * m.spike_pj * 1e-12,
    }
    parts = {k: None if v is None else v / per for k, v in parts.items()}
    return {
        "model": m.name,
        "source": m.source,
        "chip_dt_s": chip_dt,
        "estimate": True,
        **parts,
        "total_j": sum(v for v in parts.values() if v is not None),
        "leaves_out": "memory traffic, static power, the host (currents, UT), chip I/O",
    }


def analytic_flops(points: int, macs_per_point: int = ANALYTIC_MACS_PER_POINT) -> dict[str, Any]:
    """The analytic transition at ``points`` sigma points: multiply-adds and their estimated
    energy at :data:`FP32_MAC_PJ` (fp32; rxspike runs float64)."""
    macs = points * macs_per_point
    return {"macs": macs, "energy_j": macs * FP32_MAC_PJ * 1e-12, "estimate": True,
            "note": "fp32 figure, 45 nm; the code runs float64"}
