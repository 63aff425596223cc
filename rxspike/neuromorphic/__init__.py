"""Neuromorphic toolchains: NIR export and import, an external simulator (Norse) in the loop,
and energy estimates per message. See docs/neuromorphic.md.

Everything here but :func:`without_refractory` and the energy model needs the ``nir`` extra
(``pip install 'rxspike[nir]'``); :mod:`rxspike.neuromorphic.norse_sim` needs torch and Norse.
"""

from __future__ import annotations

from rxspike.neuromorphic.energy import (
    ENERGY_MODELS,
    EnergyModel,
    analytic_flops,
    energy_estimate,
)
from rxspike.neuromorphic.export import graph_metadata, to_nir
from rxspike.neuromorphic.files import (
    load_nir_function,
    read_nir,
    save_nir_function,
    write_nir,
)
from rxspike.neuromorphic.importer import from_nir
from rxspike.neuromorphic.refractory import without_refractory

__all__ = [
    "ENERGY_MODELS",
    "EnergyModel",
    "analytic_flops",
    "energy_estimate",
    "from_nir",
    "graph_metadata",
    "load_nir_function",
    "read_nir",
    "save_nir_function",
    "to_nir",
    "without_refractory",
    "write_nir",
]
