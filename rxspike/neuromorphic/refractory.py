"""Refractory-free copies of built spiking functions (NIR has no refractory period).

:func:`without_refractory` keeps every population's encoders, maximum rates and intercepts,
recomputes gains and biases for ``tau_ref = 0`` (so the rates keep their range) and re-solves
the decoders: a term population to the function it decoded before (its rate-based decode at
its evaluation points: works for learned decoders too), the output population to the identity
on its domain. To build one from a spec directly, give ``lif=LIFParams(tau_ref=0)``
(:func:`rxspike.mountain_car.build_mountain_car` takes ``tau_ref=0``).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from rxspike.nef import BuiltEnsemble, Decoders, LstsqL2
from rxspike.nef.lif import gain_bias
from rxspike.spiking.function import SpikingFunction

__all__ = ["without_refractory"]


def _resolve(ens: BuiltEnsemble, solver: LstsqL2, identity: bool) -> BuiltEnsemble:
    if ens.lif.tau_ref == 0:
        return ens
    lif = replace(ens.lif, tau_ref=0.0)
    gain, bias = gain_bias(ens.max_rates, ens.intercepts, lif)
    points = ens.from_unit(ens.eval_points)
    target = points if identity else ens.decode_rates(points)
    new = replace(ens, gain=gain, bias=bias, lif=lif)
    offset = ens.decoders.offset
    matrix, info = solver(new.rates_unit(ens.eval_points), target - offset)
    return new.with_decoders(Decoders(matrix, np.array(offset), info["rmses"]))


def without_refractory(sf: SpikingFunction, solver: LstsqL2 | None = None) -> SpikingFunction:
    """A copy of ``sf`` whose populations all have ``tau_ref = 0``, decoders re-solved with
    ``solver`` (default ``LstsqL2(reg=0.02)``, the builder's); initial voltages, boxes and the
    output map are kept. A function that already has ``tau_ref = 0`` comes back unchanged."""
    solver = LstsqL2(reg=0.02) if solver is None else solver
    pieces = tuple(
        tuple(replace(p, ensemble=_resolve(p.ensemble, solver, False)) for p in ps)
        for ps in sf.pieces
    )
    output = None if sf.output is None else _resolve(sf.output, solver, True)
    return replace(sf, pieces=pieces, output=output)
