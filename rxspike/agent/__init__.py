"""Active-inference agents that plan by reactive message passing (the paper's Algorithm 1),
and the generic episode runner that drives them (or any controller) in a gymnasium env."""

from __future__ import annotations

from rxspike.agent.actions import Action, ActionRule, ExpectedEffect, PosteriorMean, posterior_mean
from rxspike.agent.agent import ActiveInferenceAgent, StepFault
from rxspike.agent.model import GoalSchedule, StateSpaceModel
from rxspike.agent.planner import PlanningGraph
from rxspike.agent.runner import Controller, EpisodeHook, EpisodeResult, run_episode
from rxspike.agent.state_filter import StateFilter
from rxspike.agent.steps import StepEvent, StepStream

__all__ = [
    "Action",
    "ActionRule",
    "ActiveInferenceAgent",
    "Controller",
    "EpisodeHook",
    "EpisodeResult",
    "ExpectedEffect",
    "GoalSchedule",
    "PlanningGraph",
    "PosteriorMean",
    "StateFilter",
    "StateSpaceModel",
    "StepEvent",
    "StepFault",
    "StepStream",
    "posterior_mean",
    "run_episode",
]
