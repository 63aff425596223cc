"""State-space models on factor graphs: time slices, filters, the smoother's chain, and the
stream operators built on them.

* :mod:`rxspike.models.slices`: the transition and observation factors of one time slice and
  the one-slice streaming filter every filter (and the agent's graphs) is built from;
* :mod:`rxspike.models.state_space`: the linear and nonlinear filter slices, the ``N``-slice
  chain and the RTS smoother;
* :mod:`rxspike.models.operators`: the reactivex operators (``Observable -> Observable``)
  ``kalman_filter``, ``rts_smoother`` and ``nonlinear_filter``.
"""

from __future__ import annotations

from rxspike.models.operators import (
    FaultHandler,
    kalman_filter,
    kalman_smoother,
    nonlinear_filter,
    rts_smoother,
)
from rxspike.models.slices import OneSlice, add_observation, add_transition
from rxspike.models.state_space import Chain, FilterSlice, NonlinearFilterSlice, build_chain, smooth

__all__ = [
    "Chain",
    "FaultHandler",
    "FilterSlice",
    "NonlinearFilterSlice",
    "OneSlice",
    "add_observation",
    "add_transition",
    "build_chain",
    "kalman_filter",
    "kalman_smoother",
    "nonlinear_filter",
    "rts_smoother",
    "smooth",
]
