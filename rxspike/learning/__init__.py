"""Transition functions learned from interaction: spiking populations fitted to data.

- :mod:`.data`: record ``(s_t, u_t, s_{t+1})`` from a gymnasium environment (seeded random or
  user exploration, random initial states), npz files.
- :mod:`.fit`: decoders (and so the network weights) solved from data, structured or
  unstructured; ``Q`` from held-out residuals; save/load like a built spiking function.
- :mod:`.coverage`: how the data fill each population's input domain.
- :mod:`.online`: the PES-style decoder update in a running agent.
- :mod:`.profile`: per-environment exploration defaults; :mod:`.agent`: a planning agent.

See docs/learning.md.
"""

from __future__ import annotations

from rxspike.learning.agent import learned_agent
from rxspike.learning.coverage import CoverageReport, PieceCoverage, coverage_report, plot_coverage
from rxspike.learning.data import (
    Policy,
    RandomHold,
    Transitions,
    initial_state_options,
    load_transitions,
    record_transitions,
    save_transitions,
)
from rxspike.learning.fit import (
    LearnedTransition,
    activity_matrix,
    data_box,
    fit_spiking_function,
    learn_transition,
    load_learned,
    rate_values,
    save_learned,
    sum_space_targets,
    unstructured_spec,
    with_term_decoders,
)
from rxspike.learning.online import DEFAULT_LEARNING_RATE, OnlineLearningAgent, OnlineTransition
from rxspike.learning.profile import (
    LearningProfile,
    profile_for,
    record_and_learn,
    register_profile,
)

__all__ = [
    "DEFAULT_LEARNING_RATE",
    "CoverageReport",
    "LearnedTransition",
    "LearningProfile",
    "OnlineLearningAgent",
    "OnlineTransition",
    "PieceCoverage",
    "Policy",
    "RandomHold",
    "Transitions",
    "activity_matrix",
    "coverage_report",
    "data_box",
    "fit_spiking_function",
    "initial_state_options",
    "learn_transition",
    "learned_agent",
    "load_learned",
    "load_transitions",
    "plot_coverage",
    "profile_for",
    "rate_values",
    "record_and_learn",
    "record_transitions",
    "register_profile",
    "save_learned",
    "save_transitions",
    "sum_space_targets",
    "unstructured_spec",
    "with_term_decoders",
]
