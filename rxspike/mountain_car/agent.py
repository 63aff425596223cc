"""The paper's Mountain Car agent: reference (analytic g) and spiking (NEF g) transitions."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from rxspike.agent.actions import ExpectedEffect, posterior_mean
from rxspike.agent.agent import ActiveInferenceAgent
from rxspike.agent.model import GoalSchedule, StateSpaceModel
from rxspike.approx import Unscented, batched
from rxspike.gaussian import Gaussian
from rxspike.mountain_car.physics import ENGINE_FORCE_LIMIT, engine_force, transition

__all__ = [
    "TRANSITIONS",
    "engine_force_rule",
    "mountain_car_agent",
    "mountain_car_model",
]

TRANSITIONS = ("reference", "spiking")
"""The transition realisations of the Mountain Car agent."""

_reference_transition = batched(transition)


def engine_force_rule(limit: float = ENGINE_FORCE_LIMIT) -> ExpectedEffect:
    """The "force" action rule: apply ``E_q[F_a(u)]``, i.e. ``u = atanh(E_q[F_a(u)] / limit)``."""
    edge = 1.0 - 1e-12

    def inverse(force: np.ndarray) -> np.ndarray:
        controls: np.ndarray = np.arctanh(np.clip(np.asarray(force) / limit, -edge, edge))
        return controls

    return ExpectedEffect(lambda u: engine_force(u, limit), inverse)


def mountain_car_model(
    g: Callable[..., np.ndarray] | None = None,
    transition_noise: float | np.ndarray = 1e-4,
    observation_noise: float | np.ndarray = 1e-4,
) -> StateSpaceModel:
    """The paper's generative model: ``s_k ~ N(g(s_{k-1}, u_k), 1e-4 I)``, ``y_k ~ N(s_k, 1e-4 I)``.

    ``g`` defaults to the analytic transition; pass a spiking function for the spiking agent.
    """
    return StateSpaceModel(
        transition=_reference_transition if g is None else g,
        state_dim=2,
        control_dim=1,
        transition_noise=transition_noise,
        observation_noise=observation_noise,
    )


def mountain_car_agent(
    transition_kind: str = "spiking",
    *,
    horizon: int = 20,
    goal: float = 0.5,
    action_rule: str = "mean",
    seed: int | None = 0,
    deadline: int | None = None,
    far_variance: float = 1e8,
    near_variance: float = 1e-8,
    initial_state: tuple[float, float] = (-0.5, 0.0),
    initial_variance: float = 1e-12,
    control_variance: float = 1e12,
    transition_noise: float | np.ndarray = 1e-4,
    observation_noise: float | np.ndarray = 1e-4,
    method: Unscented | None = None,
    spiking_options: dict[str, Any] | None = None,
    transition: Callable[..., np.ndarray] | None = None,
    errors: str = "terminate",
) -> ActiveInferenceAgent:
    """The agent of the paper's experiment, with its values as defaults.

    Args:
        transition_kind: ``"reference"`` (analytic g) or ``"spiking"`` (g evaluated by NEF
            populations of LIF neurons, simulated event by event; built from ``seed``).
        horizon: ``T``.
        goal: Target position ``y*``; the goal prior is on the observation ``(y*, 0)``.
        action_rule: ``"mean"`` (posterior mean of u, the paper) or ``"force"`` (expected engine
            force, holds the car at the goal).
        seed: Seed of the spiking network's build (its encoders, gains, voltages); the same
            seed gives the same spikes and the same actions.
        deadline: Absolute step from which the goal prior is tight (default ``horizon``).
        far_variance: Goal variance before the deadline.
        near_variance: Goal variance from the deadline on.
        initial_state: The mean ``(x, v)`` of ``p(s_0) = N(initial_state, initial_variance I)``.
        initial_variance: The variance of ``p(s_0)`` (a scalar).
        control_variance: ``p(u_k) = N(0, control_variance)``.
        transition_noise: The model's ``Q``, ``(2, 2)`` (a scalar means a multiple of the
            identity; the paper: 1e-4 I).
        observation_noise: The model's ``R``, ``(2, 2)`` (likewise; the paper: 1e-4 I).
        method: The UT (default ``Unscented(alpha=1, beta=2, kappa=0)``).
        spiking_options: Keyword arguments of :func:`rxspike.mountain_car.build_mountain_car`
            (default: the paper's P -> Q network form; ``{"form": "direct"}`` for the faster
            variant that decodes each input population on its own).
        transition: A transition ``g(s, u)`` to plan with instead of the analytic or built one
            (e.g. a learned spiking function, :mod:`rxspike.learning`); ``transition_kind``
            then only names the agent.
        errors: ``"terminate"`` or ``"fallback"`` (survive failed steps, see
            :class:`~rxspike.agent.ActiveInferenceAgent`).

    The agent's ``transition_record`` (``{"kind", "form", "seed"}``) is what
    :func:`rxspike.mountain_car.experiment.run_episode` records as the episode's transition.
    """
    if transition_kind not in TRANSITIONS:
        raise ValueError(f"transition_kind must be one of {TRANSITIONS}, got {transition_kind!r}")
    if action_rule not in ("mean", "force"):
        raise ValueError(f"action_rule must be 'mean' or 'force', got {action_rule!r}")
    g = transition
    if g is None and transition_kind == "spiking":
        from rxspike.mountain_car import build_mountain_car

        g = build_mountain_car(seed=seed, **(spiking_options or {}))
    model = mountain_car_model(g, transition_noise, observation_noise)
    schedule = GoalSchedule(
        mean=np.array([goal, 0.0]),
        far_variance=far_variance,
        near_variance=near_variance,
        deadline=deadline,
    )
    agent = ActiveInferenceAgent(
        model,
        schedule,
        initial_belief=Gaussian(
            np.array(initial_state, dtype=np.float64), initial_variance * np.eye(2)
        ),
        horizon=horizon,
        control_prior=Gaussian([0.0], [[control_variance]]),
        method=method,
        action_rule=posterior_mean if action_rule == "mean" else engine_force_rule(),
        name=transition_kind,
        errors=errors,
    )
    agent.transition_record = {
        "kind": transition_kind,
        "form": getattr(g, "form", None),
        "seed": None if g is None else seed,
    }
    return agent
