"""An active-inference agent that plans with a learned transition, for any environment."""

from __future__ import annotations

import numpy as np

from rxspike.agent.agent import ActiveInferenceAgent
from rxspike.agent.model import GoalSchedule, StateSpaceModel
from rxspike.gaussian import Gaussian
from rxspike.learning.fit import LearnedTransition
from rxspike.learning.online import OnlineLearningAgent, OnlineTransition

__all__ = ["learned_agent"]


def learned_agent(
    learned: LearnedTransition,
    goal: np.ndarray,
    *,
    horizon: int = 20,
    goal_variance: float = 1e-8,
    far_variance: float = 1e8,
    deadline: int | None = None,
    control_variance: float = 1e12,
    observation_noise: float | np.ndarray = 1e-4,
    noise_floor: float = 1e-12,
    learning_rate: float | None = None,
    name: str = "learned",
) -> ActiveInferenceAgent | OnlineLearningAgent:
    """The paper's agent with the learned transition, for an environment whose observation is
    its state (observed with noise ``observation_noise``, variance per component).

    Args:
        learned: the fitted transition; its ``Q`` (plus ``noise_floor I``) is the model's.
        goal: preferred observation ``(ds,)``.
        horizon: planning horizon (steps) of the goal schedule
            (:class:`~rxspike.agent.GoalSchedule`).
        goal_variance: the schedule's near variance (from the deadline on).
        far_variance: the schedule's variance before the deadline.
        deadline: the schedule's deadline (steps).
        control_variance: ``p(u_k) = N(0, control_variance I)``. Controls beyond the data's
            range saturate (the populations clip their inputs to their boxes).
        learning_rate: None plans with the fixed function; a number wraps the transition in
            :class:`~rxspike.learning.OnlineTransition` with this PES rate and returns the
            :class:`~rxspike.learning.OnlineLearningAgent` that updates it after every step.
        name: recorded in results.

    The initial belief is ``N(y_0, R)`` from the first observation.
    """
    sf = learned.function
    ds, du = sf.input_sizes[0], sf.dim_in - sf.input_sizes[0]
    transition = sf if learning_rate is None else OnlineTransition(sf, learning_rate)
    model = StateSpaceModel(
        transition=transition,
        state_dim=ds,
        control_dim=du,
        transition_noise=learned.model_noise(noise_floor),
        observation_noise=observation_noise,
    )
    schedule = GoalSchedule(
        mean=np.asarray(goal, dtype=np.float64),
        far_variance=far_variance,
        near_variance=goal_variance,
        deadline=deadline,
    )
    agent = ActiveInferenceAgent(
        model,
        schedule,
        horizon=horizon,
        control_prior=Gaussian(np.zeros(du), control_variance * np.eye(du)),
        name=name,
    )
    if not isinstance(transition, OnlineTransition):  # learning_rate is None
        return agent
    return OnlineLearningAgent(agent, transition)
