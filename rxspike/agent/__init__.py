"""Active-inference agents that plan by reactive message passing (the paper's Algorithm 1)."""

from __future__ import annotations

from rxspike.agent.actions import ActionRule, ExpectedEffect, posterior_mean
from rxspike.agent.agent import ActiveInferenceAgent
from rxspike.agent.model import GoalSchedule, StateSpaceModel
from rxspike.agent.planner import PlanningGraph
from rxspike.agent.state_filter import StateFilter

__all__ = [
    "ActionRule",
    "ActiveInferenceAgent",
    "ExpectedEffect",
    "GoalSchedule",
    "PlanningGraph",
    "StateFilter",
    "StateSpaceModel",
    "posterior_mean",
]
