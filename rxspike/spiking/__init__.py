"""Spiking (NEF/LIF) realisations of nonlinear factor functions, evaluated event by event.

:func:`build_spiking_function` turns any ``f(x) = linear @ x + combine @ sum_k term_k(x)`` into LIF
populations simulated by :mod:`rxspike.sim` (an application configures its own instance, e.g. the
paper's transition ``g(s, u)`` in its application package). The result is a batched function for the
unscented transform (:mod:`rxspike.approx`). See docs/spiking-node.md.
"""

from __future__ import annotations

from rxspike.spiking.forward import spiking_forward
from rxspike.spiking.function import (
    FORMS,
    OUTPUT_NAME,
    BuiltPiece,
    Evaluation,
    OutputPopulation,
    Piece,
    PopulationSpikes,
    Readout,
    SpikingFunction,
    SpikingFunctionSpec,
    Term,
    build_spiking_function,
)
from rxspike.spiking.io import load_spiking_function, save_spiking_function
from rxspike.spiking.node import Spikes, SpikingNode, spiking_node

__all__ = [
    "FORMS",
    "OUTPUT_NAME",
    "BuiltPiece",
    "Evaluation",
    "OutputPopulation",
    "Piece",
    "PopulationSpikes",
    "Readout",
    "Spikes",
    "SpikingFunction",
    "SpikingFunctionSpec",
    "SpikingNode",
    "Term",
    "build_spiking_function",
    "load_spiking_function",
    "save_spiking_function",
    "spiking_forward",
    "spiking_node",
]
