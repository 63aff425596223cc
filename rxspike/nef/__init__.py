"""Neural Engineering Framework build: LIF populations, decoders and connection weights."""

from __future__ import annotations

from rxspike.nef.connection import BuiltConnection, Decoders, build_connection, function_decoders
from rxspike.nef.dists import default_n_eval_points, sample_ball, sample_sphere
from rxspike.nef.ensemble import BuiltEnsemble, Ensemble, build_ensemble
from rxspike.nef.lif import LIFParams, gain_bias, isi, max_rates_intercepts, rates
from rxspike.nef.solvers import LstsqL2

__all__ = [
    "BuiltConnection",
    "BuiltEnsemble",
    "Decoders",
    "Ensemble",
    "LIFParams",
    "LstsqL2",
    "build_connection",
    "build_ensemble",
    "default_n_eval_points",
    "function_decoders",
    "gain_bias",
    "isi",
    "max_rates_intercepts",
    "rates",
    "sample_ball",
    "sample_sphere",
]
