"""The Mountain Car as a sweep application: :data:`APPLICATION` for :func:`rxspike.sweep.run_sweep`.

Parameters are routed by name (see :func:`accepted_parameters`):

- ``controller``: ``"reference"``, ``"spiking"`` (the transition of
  :func:`rxspike.mountain_car.mountain_car_agent`) or ``"naive"`` (full throttle). Default
  ``"spiking"``, as the ``mountain-car`` command.
- ``seed``: seeds the environment (``env.reset(seed=...)``, the observation noise) and, unless
  ``build_seed`` is given, the controller (the spiking network's build); None means an
  unseeded environment and build seed 0, as the ``mountain-car`` command.
- ``build_seed``: the controller's seed alone.
- ``steps``: episode length (default 100).
- ``transition``: a model file saved by ``rxspike learn`` (a path string) plans with that
  spiking function.
- any keyword of the environment (``obs_noise``, ``initial_state``, ...) or of the agent
  factory (``horizon``, ``deadline``, ``action_rule``, ``spiking_options``, ...) is passed
  through; a name both take (``goal``, ``initial_state``) goes to both.
"""

from __future__ import annotations

import inspect
from typing import TYPE_CHECKING, Any

import numpy as np

from rxspike.sweep.application import Application
from rxspike.sweep.episode import actions_hash

if TYPE_CHECKING:
    from rxspike.agent.runner import Controller

__all__ = ["APPLICATION", "RESERVED", "accepted_parameters", "check_values", "run"]

RESERVED = ("controller", "seed", "build_seed", "steps")
"""Parameters the application interprets itself (all others go to the environment or the
agent)."""

_CONTROLLERS = ("reference", "spiking", "naive")
_ENV_SKIP = {"self", "render_mode"}
_AGENT_SKIP = {"transition_kind", "seed"}


def _keywords(fn: Any, skip: set[str]) -> set[str]:
    params = inspect.signature(fn).parameters.values()
    return {
        p.name
        for p in params
        if p.name not in skip and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
    }


def _targets() -> tuple[set[str], set[str]]:
    from rxspike.mountain_car import MountainCarParkingEnv, mountain_car_agent

    return (
        _keywords(MountainCarParkingEnv.__init__, _ENV_SKIP),
        _keywords(mountain_car_agent, _AGENT_SKIP),
    )


def accepted_parameters() -> list[str]:
    """All parameter names a Mountain Car episode takes, sorted (imports the environment, the
    agent factory and gymnasium)."""
    env_keys, agent_keys = _targets()
    return sorted(set(RESERVED) | env_keys | agent_keys)


def check_values(parameters: dict[str, Any]) -> None:
    """Reject an unknown controller or a bad ``steps`` before any episode runs.

    Raises:
        ValueError: naming the parameter.
    """
    controller = parameters.get("controller", "spiking")
    if controller not in _CONTROLLERS:
        raise ValueError(
            f"sweep: parameter 'controller' must be one of {_CONTROLLERS}, got {controller!r}"
        )
    steps = parameters.get("steps", 100)
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
        raise ValueError(f"sweep: parameter 'steps' must be an integer >= 0, got {steps!r}")


def _build(parameters: dict[str, Any]) -> tuple[Any, Any, int, int | None]:
    """(env, controller, steps, reset seed) for one episode."""
    import gymnasium as gym

    from rxspike.mountain_car import ENV_ID, mountain_car_agent
    from rxspike.mountain_car.experiment import NaiveController

    env_keys, agent_keys = _targets()
    params = dict(parameters)
    controller = params.pop("controller", "spiking")
    seed = params.pop("seed", None)
    build_seed = params.pop("build_seed", None)
    steps = params.pop("steps", 100)
    env_kwargs = {k: v for k, v in params.items() if k in env_keys}
    agent_kwargs = {k: v for k, v in params.items() if k in agent_keys}
    agent: Controller
    if controller == "naive":
        agent = NaiveController()
    else:
        agent_seed = build_seed if build_seed is not None else (0 if seed is None else seed)
        transition = agent_kwargs.get("transition")
        if isinstance(transition, str):  # a model file saved by `rxspike learn`
            from rxspike.spiking import load_spiking_function

            agent_kwargs["transition"] = load_spiking_function(transition)
        agent = mountain_car_agent(controller, seed=agent_seed, **agent_kwargs)
    env = gym.make(ENV_ID, max_episode_steps=max(steps, 1), **env_kwargs)
    return env, agent, steps, seed


def _spike_count(agent: Any) -> int:
    """Spikes of every spiking transition node of an agent (planning graph and state filter),
    from the nodes' own counters (:attr:`rxspike.spiking.SpikingNode.spike_count`); 0 for an
    agent without spiking nodes."""
    planner, filt = getattr(agent, "planner", None), getattr(agent, "filter", None)
    nodes = [*getattr(planner, "transitions", ()), getattr(filt, "transition", None)]
    return sum(int(getattr(node, "spike_count", 0)) for node in nodes)


def run(parameters: dict[str, Any]) -> dict[str, Any]:
    """Run one episode (parameters already checked) and return its fields.

    Fields: the summary of :class:`rxspike.mountain_car.experiment.MountainCarRecord`
    (``goal``, ``first_step_at`` (first step with ``x >= 0.4`` / ``0.5``), ``min_position``,
    ``max_position``, ``final_position``, ``arrival_step``, ``steps_near_goal``, ...);
    ``steps_run`` (steps executed); ``first_step_at_goal`` (first step with ``x >= goal``, or
    None); ``steps_in_goal_band`` (steps with ``|x - goal| <= goal_band``, from the first step
    on; ``goal_band`` is the record's ``NEAR_GOAL``); ``wall_s`` (the episode loop, s);
    ``evaluations`` (batched transition evaluations, None for the naive controller) and
    ``spikes`` (spikes of every population of the spiking transition nodes, 0 otherwise);
    ``actions_sha256`` (:func:`rxspike.sweep.episode.actions_hash`).
    """
    from rxspike.agent import run_episode
    from rxspike.mountain_car.experiment import NEAR_GOAL, MountainCarRecord

    env, agent, steps, seed = _build(parameters)
    record = MountainCarRecord(env.unwrapped.goal)
    try:
        result = run_episode(env, agent, steps, hooks=(record,), progress=False, seed=seed)
    finally:
        env.close()
    x = np.asarray(result.series["positions"], dtype=np.float64)
    goal = float(result.fields["goal"])
    hits = np.flatnonzero(x >= goal)
    return {
        **result.fields,
        "steps_run": result.steps,
        "first_step_at_goal": int(hits[0]) + 1 if hits.size else None,
        "steps_in_goal_band": int(np.count_nonzero(np.abs(x - goal) <= NEAR_GOAL)),
        "goal_band": NEAR_GOAL,
        "wall_s": result.wall_s,
        "evaluations": getattr(agent, "evaluations", None),
        "spikes": _spike_count(agent),
        "actions_sha256": actions_hash(result.actions),
    }


def _import_modules() -> None:
    accepted_parameters()  # imports rxspike.mountain_car, gymnasium and the agent factory
    import rxspike.agent  # noqa: F401  (the episode runner)


APPLICATION = Application(
    name="mountain-car",
    run=run,
    parameters=accepted_parameters,
    check=check_values,
    setup=_import_modules,
)
"""The Mountain Car parking task of the paper, as swept by ``rxspike sweep``."""
