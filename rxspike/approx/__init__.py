"""Gaussian approximations of nonlinear (delta) nodes: unscented transform and linearisation.

Array-level mathematics only (means ``(d,)``, covariances ``(d, d)``); the reactive node that
wires these into a factor graph lives in :mod:`rxspike.engine.nonlinear_node`.

Typical use, one node in one pass (one evaluation of ``f``)::

    ut = Unscented()                                   # alpha=1, beta=2, kappa=0
    stats = ut.statistics(batched(g), [m_s, m_u], [V_s, V_u])
    m_out, V_out = stats.mean_out, stats.cov_out       # forward message
    msgs = ut.backward(stats, xi=xi_b, precision=W_b)  # backward messages to s and u
"""

from __future__ import annotations

from rxspike.approx.base import (
    Approximation,
    JointStatistics,
    batched,
    call_function,
    is_batched,
    stack_inputs,
)
from rxspike.approx.conditioning import (
    BackwardMessages,
    backward_messages,
    condition_joint,
    project_proper,
)
from rxspike.approx.linearization import Linearization
from rxspike.approx.sqrt import scaled_sqrt
from rxspike.approx.unscented import SigmaEvaluation, Unscented

__all__ = [
    "Approximation",
    "BackwardMessages",
    "JointStatistics",
    "Linearization",
    "SigmaEvaluation",
    "Unscented",
    "backward_messages",
    "batched",
    "call_function",
    "condition_joint",
    "is_batched",
    "project_proper",
    "scaled_sqrt",
    "stack_inputs",
]
