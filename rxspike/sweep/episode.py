"""One sweep episode: a parameters dict in, one result row (a JSON-ready dict) out.

This module is the only place where the sweep meets the Mountain Car application (the agent
factory, the environment and the episode runner), so a change of the runner's API touches
only :func:`episode_row`.

Parameters are routed by name (see :func:`check_parameters`):

- ``controller``: ``"reference"``, ``"spiking"`` (the transition of
  :func:`rxspike.mountain_car.mountain_car_agent`) or ``"naive"`` (full throttle). Default
  ``"spiking"``, as the ``mountain-car`` command.
- ``seed``: seeds the environment (``env.reset(seed=...)``, the observation noise) and, unless
  ``build_seed`` is given, the controller (the spiking network's build); None means an
  unseeded environment and build seed 0, as the ``mountain-car`` command.
- ``build_seed``: the controller's seed alone.
- ``steps``: episode length (default 100).
- any keyword of the environment (``obs_noise``, ``initial_state``, ...) or of the agent
  factory (``horizon``, ``deadline``, ``action_rule``, ``spiking_options``, ...) is passed
  through; a name both take (``goal``, ``initial_state``) goes to both.
"""

from __future__ import annotations

import contextlib
import hashlib
import inspect
import sys
import time
import traceback
from typing import Any

import numpy as np

from rxspike._version import __version__

__all__ = [
    "RESERVED",
    "accepted_parameters",
    "actions_hash",
    "check_parameters",
    "episode_row",
    "error_row",
]

RESERVED = ("controller", "seed", "build_seed", "steps")
"""Parameters the sweep interprets itself (all others go to the environment or the agent)."""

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
    """All parameter names a sweep episode takes, sorted."""
    env_keys, agent_keys = _targets()
    return sorted(set(RESERVED) | env_keys | agent_keys)


def check_parameters(parameters: dict[str, Any]) -> None:
    """Reject unknown parameter names and controllers before any episode runs.

    Raises:
        ValueError: naming the unknown parameter (and listing the accepted ones), or an
            unknown ``controller``.
    """
    accepted = set(accepted_parameters())
    for name in parameters:
        if name not in accepted:
            raise ValueError(
                f"sweep: unknown parameter {name!r}; accepted: {', '.join(sorted(accepted))}"
            )
    controller = parameters.get("controller", "spiking")
    if controller not in _CONTROLLERS:
        raise ValueError(
            f"sweep: parameter 'controller' must be one of {_CONTROLLERS}, got {controller!r}"
        )


def _dispatchers() -> list[Any]:
    """numba dispatchers defined in the loaded rxspike modules."""
    try:
        from numba.core.dispatcher import Dispatcher
    except ImportError:
        return []
    found = {}
    for name, module in list(sys.modules.items()):
        if module is None or not name.startswith("rxspike"):
            continue
        for value in list(vars(module).values()):
            if isinstance(value, Dispatcher):
                found[id(value)] = value
    return list(found.values())


def _numba_counts() -> dict[int, tuple[int, int]]:
    """Per dispatcher: (signatures compiled from source, signatures loaded from the disk cache)."""
    out = {}
    for d in _dispatchers():
        stats = d.stats
        out[id(d)] = (sum(stats.cache_misses.values()), sum(stats.cache_hits.values()))
    return out


def _numba_delta(before: dict[int, tuple[int, int]]) -> tuple[int, int]:
    compiled = loaded = 0
    for ident, (misses, hits) in _numba_counts().items():
        m0, h0 = before.get(ident, (0, 0))
        compiled += misses - m0
        loaded += hits - h0
    return compiled, loaded


def _spike_count(agent: Any) -> int:
    """Spikes of every spiking transition node of an agent (planning graph and state filter),
    from the nodes' own counters (:attr:`rxspike.spiking.SpikingNode.spike_count`); 0 for an
    agent without spiking nodes."""
    planner, filt = getattr(agent, "planner", None), getattr(agent, "filter", None)
    nodes = [*getattr(planner, "transitions", ()), getattr(filt, "transition", None)]
    return sum(int(getattr(node, "spike_count", 0)) for node in nodes)


def _one_blas_thread() -> contextlib.AbstractContextManager:
    """Single-threaded BLAS for the episode (threadpoolctl), as on a Dask worker (whose nanny
    sets ``OPENBLAS_NUM_THREADS=1``): a least-squares decoder solve gives other last bits with
    another BLAS thread count, so the same episode gives bitwise-equal actions everywhere only
    with one count. Without threadpoolctl (the ``sweep`` extra) the BLAS is left as it is."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def actions_hash(actions: list | np.ndarray) -> str:
    """SHA-256 of the actions (any shape, flattened) as little-endian float64 bytes: equal iff
    bitwise-equal."""
    return hashlib.sha256(np.asarray(actions, dtype="<f8").tobytes()).hexdigest()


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
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
        raise ValueError(f"sweep: parameter 'steps' must be an integer >= 0, got {steps!r}")
    env_kwargs = {k: v for k, v in params.items() if k in env_keys}
    agent_kwargs = {k: v for k, v in params.items() if k in agent_keys}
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


def episode_row(parameters: dict[str, Any]) -> dict[str, Any]:
    """Run one episode and return its row (never raises for a failing episode).

    Row keys: ``parameters``, ``status`` (``"ok"`` or ``"error"``), ``error`` (the exception's
    text, or None) and ``traceback``; the summary fields of the application's record
    (:class:`rxspike.mountain_car.experiment.MountainCarRecord`: ``goal``, ``first_step_at``
    (first step with ``x >= 0.4`` / ``0.5``), ``min_position``, ``max_position``,
    ``final_position``, ``arrival_step``, ``steps_near_goal``, and whatever it records
    besides); ``steps_run`` (steps executed); ``first_step_at_goal`` (first ``x >= goal``);
    ``steps_in_goal_band`` (steps with ``|x - goal| <= goal_band``, from the first step on;
    ``goal_band`` is the record's ``NEAR_GOAL``); ``wall_s`` (the episode
    loop), ``task_s`` (build and loop) and ``cpu_s`` (CPU time of this process meanwhile),
    seconds; ``evaluations`` (batched transition evaluations, None for the naive controller)
    and ``spikes`` (spikes of every population of the spiking transition nodes, 0 otherwise);
    ``actions_sha256`` (:func:`actions_hash`); ``rxspike_version``; ``numba_compiled``
    (whether this task compiled any numba kernel from source) with
    ``numba_signatures_compiled`` and ``numba_signatures_loaded`` (loaded from the disk cache).
    The executor adds ``key`` and ``worker``. The episode runs with single-threaded BLAS
    (see :func:`_one_blas_thread`).
    """
    from rxspike.agent import run_episode
    from rxspike.mountain_car.experiment import NEAR_GOAL, MountainCarRecord

    start = time.perf_counter()
    cpu_start = time.process_time()
    before = _numba_counts()
    row: dict[str, Any] = {"parameters": dict(parameters)}
    try:
        with _one_blas_thread():
            check_parameters(parameters)
            env, agent, steps, seed = _build(parameters)
            record = MountainCarRecord(env.unwrapped.goal)
            try:
                result = run_episode(env, agent, steps, hooks=(record,), progress=False, seed=seed)
            finally:
                env.close()
    except Exception as exc:  # an episode that raises is a row, and the sweep goes on
        compiled, loaded = _numba_delta(before)
        row.update(error_row(parameters, exc))
        row.update(_numba_fields(compiled, loaded), task_s=time.perf_counter() - start)
        row["cpu_s"] = time.process_time() - cpu_start
        return row
    x = np.asarray(result.series["positions"], dtype=float)
    goal = float(result.fields["goal"])
    hits = np.flatnonzero(x >= goal)
    compiled, loaded = _numba_delta(before)
    row.update(status="ok", error=None, traceback=None)
    row.update(result.fields)
    row.update(
        steps_run=result.steps,
        first_step_at_goal=int(hits[0]) + 1 if hits.size else None,
        steps_in_goal_band=int(np.count_nonzero(np.abs(x - goal) <= NEAR_GOAL)),
        goal_band=NEAR_GOAL,
        wall_s=result.wall_s,
        evaluations=getattr(agent, "evaluations", None),
        spikes=_spike_count(agent),
        actions_sha256=actions_hash(result.actions),
        rxspike_version=__version__,
        **_numba_fields(compiled, loaded),
        task_s=time.perf_counter() - start,
        cpu_s=time.process_time() - cpu_start,
    )
    return row


def _numba_fields(compiled: int, loaded: int) -> dict[str, Any]:
    return {
        "numba_compiled": compiled > 0,
        "numba_signatures_compiled": compiled,
        "numba_signatures_loaded": loaded,
    }


def error_row(parameters: dict[str, Any], exc: BaseException) -> dict[str, Any]:
    """The row of an episode that raised ``exc`` (also used for a task lost with its workers)."""
    text = "".join(traceback.format_exception_only(type(exc), exc)).strip()
    return {
        "parameters": dict(parameters),
        "status": "error",
        "error": text,
        "traceback": "".join(traceback.format_exception(type(exc), exc, exc.__traceback__)),
        "rxspike_version": __version__,
    }
