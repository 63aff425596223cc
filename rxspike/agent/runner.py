"""The episode runner: drive any gymnasium environment with any controller, record the episode.

The loop follows the paper's Algorithm 1 (and RxInfer's act-execute-observe-infer-slide)::

    y_0, info = env.reset(seed=seed);   controller.reset(y_0)
    for k = 1..steps:
        a_k = controller.act()                       # act (an action of the env's action space)
        y_k, r_k, ... = env.step(a_k)                # execute, observe
        controller.observe(y_k)                      # infer the state, replan, slide

Step ``k`` of the result is what followed the ``k``-th action (list index ``k - 1``). The
runner knows nothing about a particular task: an application adds its own per-step series and
summary fields through :class:`EpisodeHook` objects (for example which ``info`` key holds a
force), so the record and its JSON stay generic.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from rxspike._atomic import atomic_write_text
from rxspike._progress import Lines, ProgressOption, wants_bar, wants_lines

if TYPE_CHECKING:
    import gymnasium as gym

__all__ = ["Controller", "EpisodeHook", "EpisodeResult", "run_episode"]

_BASE_KEYS = (
    "controller",
    "horizon",
    "steps",
    "initial_observation",
    "actions",
    "observations",
    "rewards",
    "free_energy",
    "faults",
    "total_reward",
    "terminated",
    "truncated",
    "wall_s",
)


@runtime_checkable
class Controller(Protocol):
    """What :func:`run_episode` drives (:class:`~rxspike.agent.ActiveInferenceAgent` is one).

    Attributes:
        name: Short name recorded in the result.
        horizon: Planning horizon in steps, or None for a controller that does not plan
            (optional: a controller without the attribute is recorded as None).
    """

    name: str

    def reset(self, observation: np.ndarray) -> None:
        """Start an episode from the first observation ``y_0``."""

    def act(self) -> Any:
        """The action to execute now, in the environment's action space."""

    def observe(self, observation: np.ndarray) -> None:
        """Take in the observation that followed the last action; infer, replan, slide."""


@dataclass
class EpisodeResult:
    """Record of one episode; list index ``k - 1`` holds step ``k``.

    Attributes:
        controller: Controller name; horizon: its planning horizon (None: it does not plan).
        initial_observation: ``y_0`` (flattened to a list of floats).
        actions, observations: Per step, the executed action and the observation that
            followed it (each flattened to a list of floats).
        rewards: Per step, the environment's reward.
        faults: The failed steps the controller survived (its ``faults``, e.g. an
            :class:`~rxspike.agent.agent.ActiveInferenceAgent` with ``errors="fallback"``):
            one record each (``step``, ``phase``, ``error``, ``fallback``); empty otherwise.
        free_energy: Per step, the controller's free energy after taking in the observation
            (nats: the surprise of the observation under its model, from its state filter;
            ``controller.free_energy``), None where the controller reports none.
        terminated, truncated: How the episode ended (both False: ``steps`` ran out).
        wall_s: Wall-clock time of the whole loop (controller and environment), seconds.
        series: The application's per-step series (name -> one value per step), filled by
            hooks through :meth:`record`.
        fields: The application's summary fields (name -> JSON-serialisable value), set by
            hooks, typically in :meth:`EpisodeHook.end`.
    """

    controller: str
    horizon: int | None = None
    initial_observation: list[float] = field(default_factory=list)
    actions: list[list[float]] = field(default_factory=list)
    observations: list[list[float]] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    free_energy: list[float | None] = field(default_factory=list)
    faults: list[dict[str, Any]] = field(default_factory=list)
    terminated: bool = False
    truncated: bool = False
    wall_s: float = 0.0
    series: dict[str, list[Any]] = field(default_factory=dict)
    fields: dict[str, Any] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        """Number of executed steps."""
        return len(self.actions)

    @property
    def total_reward(self) -> float:
        """Sum of the rewards."""
        return float(sum(self.rewards))

    def record(self, name: str, value: Any) -> None:
        """Append this step's ``value`` to the per-step series ``name``."""
        self.series.setdefault(name, []).append(value)

    def to_dict(self) -> dict[str, Any]:
        """The JSON record: the generic keys (controller, horizon, steps, initial_observation,
        actions, observations, rewards, free_energy, faults, total_reward, terminated,
        truncated, wall_s), then the application's series and fields, at the top level.

        Raises:
            ValueError: a series or field reuses a generic key or another's name.
        """
        record: dict[str, Any] = {key: getattr(self, key) for key in _BASE_KEYS}
        for extra in (self.series, self.fields):
            for name, value in extra.items():
                if name in record:
                    raise ValueError(f"EpisodeResult: the extra entry {name!r} is already a key")
                record[name] = value
        return record

    def to_json(self, path: str | Path | None = None) -> str:
        """Serialise :meth:`to_dict` to a JSON string; also write it to ``path`` if given."""
        text = json.dumps(self.to_dict(), indent=1)
        if path is not None:
            atomic_write_text(path, text + "\n")
        return text

    def summary(self) -> str:
        """One line: controller, horizon, steps, how the episode ended, return, wall time."""
        horizon = "" if self.horizon is None else f" (horizon {self.horizon})"
        ended = "terminated" if self.terminated else "truncated" if self.truncated else "ran"
        return (
            f"controller {self.controller}{horizon}: {ended} after {self.steps} steps, "
            f"return {self.total_reward:.4g}, wall time {self.wall_s:.3f} s"
        )


class EpisodeHook:
    """An application's view of an episode; override the methods you need (all do nothing).

    A hook adds per-step series (``result.record(name, value)``) and summary fields
    (``result.fields[name] = value``) to the record, or shows the episode as it runs.
    """

    def begin(self, result: EpisodeResult, observation: np.ndarray, info: dict[str, Any]) -> None:
        """After ``env.reset`` and ``controller.reset``."""

    def step(
        self,
        result: EpisodeResult,
        action: np.ndarray,
        observation: np.ndarray,
        reward: float,
        info: dict[str, Any],
    ) -> None:
        """After step ``result.steps`` (the generic lists already hold it)."""

    def end(self, result: EpisodeResult) -> None:
        """After the last step, also when the episode stopped with an error; ``wall_s`` is set."""


class _Progress(EpisodeHook):
    """A ``rich`` progress bar of the steps on stderr."""

    def __init__(self, total: int, name: str) -> None:
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

        self._bar = Progress(
            f"[bold]{name}",
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=Console(file=sys.stderr),
        )
        self._task = self._bar.add_task(name, total=total)

    def begin(self, result: EpisodeResult, observation: np.ndarray, info: dict[str, Any]) -> None:
        self._bar.start()

    def step(
        self,
        result: EpisodeResult,
        action: np.ndarray,
        observation: np.ndarray,
        reward: float,
        info: dict[str, Any],
    ) -> None:
        self._bar.update(self._task, completed=result.steps)

    def end(self, result: EpisodeResult) -> None:
        self._bar.stop()


class _Lines(EpisodeHook):
    """A plain progress line on stderr every few seconds (:class:`rxspike._progress.Lines`)."""

    def __init__(self, total: int, name: str) -> None:
        self._lines = Lines(name)
        self._total = total

    def step(self, result: Any, action: Any, observation: Any, reward: Any, info: Any) -> None:
        self._lines.update(f"step {result.steps}/{self._total}")


def _free_energy(controller: Controller) -> float | None:
    """The controller's free energy of its last update (``controller.free_energy``), if any."""
    value = getattr(controller, "free_energy", None)
    return None if value is None else float(value)


def _floats(value: Any) -> list[float]:
    values: list[float] = np.asarray(value, dtype=np.float64).reshape(-1).tolist()
    return values


def _env_action(action: Any, env: gym.Env, name: str, k: int) -> np.ndarray:
    """The controller's action as an array of the action space's shape, checked finite."""
    arr = np.asarray(action)
    if arr.dtype.kind not in "biuf" or not np.isfinite(arr).all():
        raise ValueError(
            f"run_episode: controller {name!r} returned the action {action!r} at step {k}; "
            "expected finite numbers"
        )
    shape = getattr(env.action_space, "shape", None)
    if shape is not None:
        if arr.size != int(np.prod(shape)):
            raise ValueError(
                f"run_episode: controller {name!r} returned an action of shape {arr.shape} at "
                f"step {k}; the action space has shape {shape}"
            )
        arr = arr.reshape(shape)
    return arr


def run_episode(
    env: gym.Env,
    controller: Controller,
    steps: int,
    *,
    hooks: Sequence[EpisodeHook] = (),
    progress: ProgressOption = None,
    seed: int | None = None,
    options: dict[str, Any] | None = None,
) -> EpisodeResult:
    """Run one episode of at most ``steps`` steps (fewer if the environment ends it).

    Args:
        env: Any gymnasium environment (possibly wrapped).
        controller: See :class:`Controller`.
        steps: Number of actions to execute (>= 0).
        hooks: The application's :class:`EpisodeHook` objects, called in order.
        progress: Draw a progress bar (``rich``) on stderr; None: only when stderr is a
            terminal; ``"auto"``: the bar on a terminal, else a plain line every few seconds
            (:mod:`rxspike._progress`).
        seed: Passed to ``env.reset(seed=...)``.
        options: Passed to ``env.reset(options=...)``.

    Raises:
        ValueError: ``steps`` is not a non-negative integer, or the controller returned a
            non-finite action or one of the wrong size (the message names the step).
    """
    if int(steps) != steps or steps < 0:
        raise ValueError(f"run_episode: steps must be a non-negative integer, got {steps!r}")
    name = str(controller.name)
    horizon = getattr(controller, "horizon", None)
    result = EpisodeResult(controller=name, horizon=None if horizon is None else int(horizon))
    watchers = list(hooks)
    if wants_bar(progress):
        watchers.append(_Progress(int(steps), name))
    elif wants_lines(progress):
        watchers.append(_Lines(int(steps), name))
    start = time.perf_counter()
    try:
        observation, info = env.reset(seed=seed, options=options)
        controller.reset(observation)
        result.initial_observation = _floats(observation)
        for hook in watchers:
            hook.begin(result, observation, info)
        for k in range(1, int(steps) + 1):
            action = _env_action(controller.act(), env, name, k)
            observation, reward, terminated, truncated, info = env.step(action)
            result.actions.append(_floats(action))
            result.observations.append(_floats(observation))
            result.rewards.append(float(reward))
            controller.observe(observation)
            result.free_energy.append(_free_energy(controller))
            for hook in watchers:
                hook.step(result, action, observation, float(reward), info)
            if terminated or truncated:
                result.terminated, result.truncated = bool(terminated), bool(truncated)
                break
    finally:
        result.wall_s = time.perf_counter() - start
        faults = getattr(controller, "faults", None) or ()
        result.faults = [fault.to_dict() for fault in faults]
        for hook in watchers:
            hook.end(result)
    return result
