"""Episode runner for Mountain Car controllers, the controller protocol and the result record.

The loop follows the paper's Algorithm 1 (and RxInfer's act-execute-observe-infer-slide)::

    y_0 = env.reset();  controller.reset(y_0)
    for t = 1..steps:
        u_t = controller.act()              # act
        y_t = env.step(u_t)                 # execute, observe
        controller.observe(u_t, y_t)        # infer the state, replan, slide the horizon

Step ``k`` of the result is the state after the ``k``-th action (counted from 1).
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from rxspike.mountain_car.physics import ENGINE_FORCE_LIMIT

__all__ = [
    "ACTION_RULES",
    "CONTROLLERS",
    "FIRST_STEP_THRESHOLDS",
    "Controller",
    "EpisodeResult",
    "NaiveController",
    "make_controller",
    "plot_episode",
    "run_episode",
]

CONTROLLERS = ("spiking", "reference", "naive")
"""Controller names understood by :func:`make_controller`."""

ACTION_RULES = ("mean", "force")
"""How an active-inference agent turns its control posterior into an action (see rxspike.agent)."""

FIRST_STEP_THRESHOLDS = (0.4, 0.5)
"""Positions for which :class:`EpisodeResult` records the first step reaching them."""


@runtime_checkable
class Controller(Protocol):
    """What :func:`run_episode` drives.

    Attributes:
        name: short name recorded in the result (e.g. ``"naive"``).
        horizon: planning horizon T in steps, or None for a controller that does not plan.
    """

    name: str
    horizon: int | None

    def reset(self, observation: np.ndarray) -> None:
        """Start an episode from the first observation ``y_0`` (shape ``(2,)``: x, v)."""

    def act(self) -> float:
        """The control ``u_t`` to execute now (any finite real; the engine applies tanh)."""

    def observe(self, action: float, observation: np.ndarray) -> None:
        """Take in the executed ``u_t`` and the resulting ``y_t``; infer, replan and slide."""


class NaiveController:
    """Full throttle to the right on every step: ``u = 100``, so ``F_a = 0.04 tanh(100) = 0.04``."""

    name = "naive"
    horizon = None

    def __init__(self, control: float = 100.0) -> None:
        if not np.isfinite(control):
            raise ValueError(f"NaiveController: control must be finite, got {control!r}")
        self.control = float(control)

    def reset(self, observation: np.ndarray) -> None:
        """Nothing to remember."""

    def act(self) -> float:
        """Always the same control."""
        return self.control

    def observe(self, action: float, observation: np.ndarray) -> None:
        """Nothing to infer."""


def make_controller(
    name: str,
    horizon: int = 20,
    goal: float = 0.5,
    action_rule: str = "mean",
    seed: int | None = None,
) -> Controller:
    """Build a controller by name (one of :data:`CONTROLLERS`).

    ``"naive"`` ignores the other arguments; ``"spiking"`` and ``"reference"`` are the
    active-inference agents of :func:`rxspike.agent.make_controller`.

    Raises:
        ValueError: unknown ``name`` or ``action_rule``, or a non-positive ``horizon``.
    """
    if name not in CONTROLLERS:
        raise ValueError(f"make_controller: unknown controller {name!r}; choose from {CONTROLLERS}")
    if action_rule not in ACTION_RULES:
        raise ValueError(
            f"make_controller: unknown action_rule {action_rule!r}; choose from {ACTION_RULES}"
        )
    if int(horizon) != horizon or horizon < 1:
        raise ValueError(f"make_controller: horizon must be a positive integer, got {horizon!r}")
    if name == "naive":
        return NaiveController()
    from rxspike.mountain_car import make_controller as make_agent  # the agent imports this module

    return make_agent(
        name, horizon=int(horizon), goal=float(goal), action_rule=action_rule, seed=seed
    )


@dataclass
class EpisodeResult:
    """Record of one episode; list index ``k - 1`` holds step ``k`` (the state after action k).

    Attributes:
        controller: controller name.
        horizon: planning horizon in steps (None for a controller that does not plan).
        goal: goal position (None if the environment has none).
        positions, velocities: true state after each step.
        forces: engine force F_a actually applied at each step.
        actions: control u executed at each step.
        wall_s: wall-clock time of the whole loop (controller and environment), seconds.
        transition: the controller's transition record (``kind``, ``form``, ``seed``; see
            :func:`rxspike.mountain_car.mountain_car_agent`), None for a controller without one.
        clipped: per spiking population, the inputs clipped to its domain over the episode
            (empty for a controller without a spiking transition).
    """

    controller: str
    horizon: int | None
    goal: float | None
    positions: list[float] = field(default_factory=list)
    velocities: list[float] = field(default_factory=list)
    forces: list[float] = field(default_factory=list)
    actions: list[float] = field(default_factory=list)
    wall_s: float = 0.0
    transition: dict[str, Any] | None = None
    clipped: dict[str, int] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        """Number of executed steps."""
        return len(self.positions)

    @property
    def first_step_at(self) -> dict[str, int | None]:
        """First step with ``x >= threshold`` for each of :data:`FIRST_STEP_THRESHOLDS`."""
        x = np.asarray(self.positions, dtype=float)
        out: dict[str, int | None] = {}
        for threshold in FIRST_STEP_THRESHOLDS:
            hits = np.flatnonzero(x >= threshold)
            out[str(threshold)] = int(hits[0]) + 1 if hits.size else None
        return out

    @property
    def min_position(self) -> float | None:
        """Smallest position over the steps (None for an empty episode)."""
        return float(min(self.positions)) if self.positions else None

    @property
    def max_position(self) -> float | None:
        """Largest position over the steps (None for an empty episode)."""
        return float(max(self.positions)) if self.positions else None

    def to_dict(self) -> dict[str, Any]:
        """The JSON record: exactly the keys controller, horizon, goal, positions, velocities,
        forces, actions, first_step_at, min_position, max_position, wall_s, transition,
        clipped."""
        return {
            "controller": self.controller,
            "horizon": self.horizon,
            "goal": self.goal,
            "positions": list(self.positions),
            "velocities": list(self.velocities),
            "forces": list(self.forces),
            "actions": list(self.actions),
            "first_step_at": self.first_step_at,
            "min_position": self.min_position,
            "max_position": self.max_position,
            "wall_s": self.wall_s,
            "transition": None if self.transition is None else dict(self.transition),
            "clipped": dict(self.clipped),
        }

    def to_json(self, path: str | Path | None = None) -> str:
        """Serialise :meth:`to_dict` to a JSON string; also write it to ``path`` if given."""
        text = json.dumps(self.to_dict(), indent=1)
        if path is not None:
            Path(path).write_text(text + "\n", encoding="utf-8")
        return text

    def summary(self) -> str:
        """One human-readable paragraph: controller, first steps at 0.4/0.5, min/max x, time."""
        first = ", ".join(
            f"x>={k}: " + ("never" if v is None else f"step {v}")
            for k, v in self.first_step_at.items()
        )
        lo, hi = self.min_position, self.max_position
        span = "n/a" if lo is None else f"{lo:.3f} .. {hi:.3f}"
        horizon = "" if self.horizon is None else f" (horizon {self.horizon})"
        transition = ""
        if self.transition is not None:
            t = self.transition
            form = "" if t.get("form") is None else f", {t['form']} form"
            transition = f"  transition {t.get('kind')}{form}, seed {t.get('seed')}\n"
        clipped = ""
        if any(self.clipped.values()):
            clipped = "  clipped inputs " + ", ".join(
                f"{k}: {v}" for k, v in self.clipped.items() if v
            ) + "\n"
        return (
            f"controller {self.controller}{horizon}, goal {self.goal}, {self.steps} steps\n"
            f"{transition}{clipped}"
            f"  first {first}\n"
            f"  x range {span}\n"
            f"  wall time {self.wall_s:.3f} s"
        )


class _ProgressBar:
    """A one-line progress bar on a terminal stream; silent when the stream is not a TTY."""

    def __init__(self, total: int, enabled: bool | None, stream: IO[str]) -> None:
        self.total = total
        self.stream = stream
        isatty = getattr(stream, "isatty", None)
        self.enabled = bool(isatty and isatty()) if enabled is None else enabled

    def update(self, done: int, x: float) -> None:
        if not self.enabled:
            return
        width = 30
        filled = width * done // max(self.total, 1)
        bar = "#" * filled + "-" * (width - filled)
        self.stream.write(f"\r[{bar}] {done}/{self.total} x={x:+.3f}")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


def run_episode(
    env: gym.Env,
    controller: Controller,
    steps: int,
    progress: bool | None = None,
    *,
    seed: int | None = None,
) -> EpisodeResult:
    """Run one episode of at most ``steps`` steps (fewer if the environment ends it).

    Args:
        env: an environment whose ``info`` has ``state`` and ``engine_force`` (as
            :class:`rxspike.mountain_car.MountainCarParkingEnv`), possibly wrapped.
        controller: see :class:`Controller`.
        steps: number of actions to execute (>= 0).
        progress: draw a progress bar on stderr; None means only when stderr is a TTY.
        seed: passed to ``env.reset(seed=...)``.
    """
    if int(steps) != steps or steps < 0:
        raise ValueError(f"run_episode: steps must be a non-negative integer, got {steps!r}")
    goal = getattr(env.unwrapped, "goal", None)
    result = EpisodeResult(
        controller=str(controller.name),
        horizon=controller.horizon,
        goal=None if goal is None else float(goal),
    )
    bar = _ProgressBar(int(steps), progress, sys.stderr)
    start = time.perf_counter()
    try:
        observation, _ = env.reset(seed=seed)
        controller.reset(observation)
        for k in range(int(steps)):
            action = np.atleast_1d(np.asarray(controller.act(), dtype=float))
            if action.size != 1:
                raise ValueError(
                    f"run_episode: controller {result.controller!r} returned an action of "
                    f"shape {action.shape} at step {k + 1}; the Mountain Car takes one control"
                )
            u = float(action[0])
            if not np.isfinite(u):
                raise ValueError(
                    f"run_episode: controller {result.controller!r} returned a non-finite "
                    f"action {u!r} at step {k + 1}"
                )
            observation, _, terminated, truncated, info = env.step(np.array([u]))
            state = np.asarray(info["state"], dtype=float)
            result.positions.append(float(state[0]))
            result.velocities.append(float(state[1]))
            result.forces.append(float(info["engine_force"]))
            result.actions.append(u)
            controller.observe(u, observation)
            bar.update(k + 1, float(state[0]))
            if terminated or truncated:
                break
    finally:
        bar.close()
    result.wall_s = time.perf_counter() - start
    result.transition = getattr(controller, "transition_record", None)
    result.clipped = dict(getattr(controller, "clipped", {}))
    return result


def plot_episode(result: EpisodeResult, path: str | Path) -> None:
    """Save a two-panel figure: position per step with the goal line, engine force per step.

    Needs matplotlib (the ``plot`` extra); raises ImportError saying so if it is missing.
    """
    try:
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise ImportError(
            "plotting needs matplotlib: install it with `pip install rxspike[plot]`"
        ) from exc
    steps = np.arange(1, result.steps + 1)
    fig = Figure(figsize=(7, 5), constrained_layout=True)
    ax_x, ax_f = fig.subplots(2, 1, sharex=True)
    ax_x.plot(steps, result.positions, color="tab:orange", label="position x")
    if result.goal is not None:
        ax_x.axhline(result.goal, color="tab:green", linestyle="--", label=f"goal {result.goal}")
    ax_x.set_ylabel("position")
    ax_x.legend(loc="best")
    horizon = "" if result.horizon is None else f", T = {result.horizon}"
    ax_x.set_title(f"Mountain Car: {result.controller}{horizon}")
    ax_f.step(steps, result.forces, where="mid", color="tab:blue")
    for bound in (-ENGINE_FORCE_LIMIT, ENGINE_FORCE_LIMIT):
        ax_f.axhline(bound, color="grey", linewidth=0.8, linestyle=":")
    ax_f.set_ylim(-1.15 * ENGINE_FORCE_LIMIT, 1.15 * ENGINE_FORCE_LIMIT)
    ax_f.set_ylabel("engine force $F_a$")
    ax_f.set_xlabel("step")
    fig.savefig(path)
