"""The Mountain Car episode: its controllers, its record and its figure, on the generic runner.

:func:`rxspike.agent.run_episode` drives any gymnasium env; this module adds what is specific to
the car: the controllers by name (:func:`make_controller`), the record's position, velocity and
engine-force series and its summary fields (:class:`MountainCarRecord`, a hook of the runner),
the summary text (:func:`summary`) and the two-panel figure (:func:`plot_episode`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from rxspike._plotting import figure, save_figure
from rxspike._progress import ProgressOption
from rxspike.agent.agent import ActiveInferenceAgent
from rxspike.agent.runner import Controller, EpisodeHook, EpisodeResult, run_episode
from rxspike.mountain_car.agent import mountain_car_agent
from rxspike.mountain_car.physics import ENGINE_FORCE_LIMIT

__all__ = [
    "ACTION_RULES",
    "CONTROLLERS",
    "FIRST_STEP_THRESHOLDS",
    "NEAR_GOAL",
    "MountainCarRecord",
    "NaiveController",
    "make_controller",
    "plot_episode",
    "run_mountain_car",
    "summary",
]

CONTROLLERS = ("spiking", "reference", "naive")
"""Controller names understood by :func:`make_controller`."""

ACTION_RULES = ("mean", "force")
"""How an active-inference agent turns its control posterior into an action (see rxspike.agent)."""

FIRST_STEP_THRESHOLDS = (0.4, 0.5)
"""Positions for which :class:`MountainCarRecord` records the first step reaching them."""

NEAR_GOAL = 0.05
"""Half-width of the band around the goal that counts as parked."""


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

    def act(self) -> np.ndarray:
        """Always the same control, shape ``(1,)``."""
        return np.array([self.control])

    def observe(self, observation: np.ndarray) -> None:
        """Nothing to infer."""


def make_controller(
    name: str,
    *,
    horizon: int = 20,
    goal: float = 0.5,
    action_rule: str = "mean",
    seed: int | None = None,
    errors: str = "terminate",
) -> NaiveController | ActiveInferenceAgent:
    """Build a controller by name (one of :data:`CONTROLLERS`).

    ``"naive"`` ignores the other arguments; ``"spiking"`` and ``"reference"`` are the
    active-inference agents of :func:`rxspike.mountain_car.mountain_car_agent` (the spiking
    network is built from ``seed``, default 0; ``errors``: ``"terminate"`` or ``"fallback"``,
    see :class:`~rxspike.agent.ActiveInferenceAgent`).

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
    return mountain_car_agent(
        name,
        horizon=int(horizon),
        goal=float(goal),
        action_rule=action_rule,
        seed=0 if seed is None else seed,
        errors=errors,
    )


class MountainCarRecord(EpisodeHook):
    """The runner hook of the Mountain Car: true state and engine force per step, and the
    summary fields.

    Series: ``positions``, ``velocities`` (true state after each step, from ``info["state"]``),
    ``forces`` (engine force ``F_a`` applied, from ``info["engine_force"]``). Fields: ``goal``,
    ``settings``;
    ``first_step_at`` (first step with ``x >= threshold`` for each of
    :data:`FIRST_STEP_THRESHOLDS`, or None); ``min_position``, ``max_position``,
    ``final_position`` (None for an empty episode); ``arrival_step`` (first step within
    :data:`NEAR_GOAL` of the goal, or None) and ``steps_near_goal`` (steps within it from the
    arrival on).

    ``settings`` (a dict, JSON-serialisable) records how the episode was configured, e.g. the
    command line's controller, action rule, seed and observation noise; other settings (a
    transition's form, its build seed) belong there too.

    Args:
        goal: Goal position.
        settings: Recorded as the field ``settings`` (default: empty).
    """

    def __init__(self, goal: float, settings: dict[str, Any] | None = None) -> None:
        self.goal = float(goal)
        self.settings = dict(settings or {})

    def begin(self, result: EpisodeResult, observation: np.ndarray, info: dict[str, Any]) -> None:
        for name in ("positions", "velocities", "forces"):
            result.series[name] = []

    def step(
        self,
        result: EpisodeResult,
        action: np.ndarray,
        observation: np.ndarray,
        reward: float,
        info: dict[str, Any],
    ) -> None:
        state = np.asarray(info["state"], dtype=np.float64)
        result.record("positions", float(state[0]))
        result.record("velocities", float(state[1]))
        result.record("forces", float(info["engine_force"]))

    def end(self, result: EpisodeResult) -> None:
        x = np.asarray(result.series.get("positions", []), dtype=np.float64)
        fields = result.fields
        fields["goal"] = self.goal
        fields["settings"] = dict(self.settings)
        fields["first_step_at"] = {str(th): _first(x >= th) for th in FIRST_STEP_THRESHOLDS}
        empty = x.size == 0
        fields["min_position"] = None if empty else float(x.min())
        fields["max_position"] = None if empty else float(x.max())
        fields["final_position"] = None if empty else float(x[-1])
        near = np.abs(x - self.goal) <= NEAR_GOAL
        arrival = _first(near)
        fields["arrival_step"] = arrival
        fields["steps_near_goal"] = 0 if arrival is None else int(near[arrival - 1 :].sum())


def _first(hits: np.ndarray) -> int | None:
    """1-based index of the first true entry, or None."""
    found = np.flatnonzero(hits)
    return int(found[0]) + 1 if found.size else None


def run_mountain_car(
    controller: Controller,
    steps: int,
    *,
    goal: float = 0.5,
    obs_noise: float | None = None,
    seed: int | None = None,
    progress: ProgressOption = None,
    hooks: tuple[EpisodeHook, ...] = (),
    settings: dict[str, Any] | None = None,
) -> EpisodeResult:
    """One episode of ``rxspike/MountainCarParking-v0`` with :class:`MountainCarRecord`.

    Args:
        controller: See :class:`rxspike.agent.Controller`.
        steps: Episode length (>= 0); goal, obs_noise: of the env; seed: of ``env.reset``.
        progress: Progress bar on stderr (None: when stderr is a terminal; ``"auto"``: else
            a plain line every few seconds).
        hooks: More runner hooks, called after the record's.
        settings: Recorded in the field ``settings`` (see :class:`MountainCarRecord`).

    The result's fields also hold ``transition`` (the controller's ``transition_record``:
    ``{"kind", "form", "seed"}``, or None) and ``clipped`` (per spiking population, the inputs
    clipped to its domain over the episode; empty without a spiking transition) and, with a
    spiking transition, ``operations`` (its operation counts per episode, message and step:
    :func:`rxspike.spiking.counts.operations_summary`).
    """
    import gymnasium as gym

    from rxspike.mountain_car.env import ENV_ID, register_envs

    register_envs()
    env = gym.make(ENV_ID, goal=goal, obs_noise=obs_noise, max_episode_steps=max(int(steps), 1))
    before = getattr(controller, "operations", None)
    try:
        result = run_episode(
            env,
            controller,
            steps,
            hooks=(MountainCarRecord(goal, settings), *hooks),
            progress=progress,
            seed=seed,
        )
    finally:
        env.close()
    # the transition in use (kind, form, build seed) and the clipped inputs per population
    record = getattr(controller, "transition_record", None)
    result.fields["transition"] = None if record is None else dict(record)
    result.fields["clipped"] = dict(getattr(controller, "clipped", {}))
    counts = getattr(controller, "operations", None)
    if counts is not None:  # a spiking transition: what a chip would pay, this episode's share
        counts = counts if before is None else counts - before
        from rxspike.spiking.counts import operations_summary

        result.fields["operations"] = operations_summary(counts, result.steps)
    return result


def summary(result: EpisodeResult) -> str:
    """The human-readable summary of a Mountain Car episode: controller, the transition in use
    and the clipped inputs (when known), first steps at 0.4 and 0.5, position range, final
    position, steps near the goal after arrival, wall time."""
    f = result.fields
    first = ", ".join(
        f"x>={k}: " + ("never" if v is None else f"step {v}") for k, v in f["first_step_at"].items()
    )
    lo, hi = f["min_position"], f["max_position"]
    span = "n/a" if lo is None else f"{lo:.3f} .. {hi:.3f}"
    final = "n/a" if f["final_position"] is None else f"{f['final_position']:.3f}"
    if f["arrival_step"] is None:
        near = f"never within +-{NEAR_GOAL} of the goal"
    else:
        after = result.steps - f["arrival_step"] + 1
        near = (
            f"within +-{NEAR_GOAL} of the goal: {f['steps_near_goal']} of the {after} steps "
            f"from arrival (step {f['arrival_step']})"
        )
    horizon = "" if result.horizon is None else f" (horizon {result.horizon})"
    transition = ""
    if f.get("transition") is not None:
        t = f["transition"]
        form = "" if t.get("form") is None else f", {t['form']} form"
        transition = f"  transition {t.get('kind')}{form}, seed {t.get('seed')}\n"
    clipped = ""
    if any(f.get("clipped", {}).values()):
        items = ", ".join(f"{k}: {v}" for k, v in f["clipped"].items() if v)
        clipped = f"  clipped inputs {items}\n"
    faults = ""
    if result.faults:
        fault = result.faults[0]
        faults = (
            f"  failed steps survived: {len(result.faults)} (first: step {fault['step']}, "
            f"{fault['phase']}, {fault['fallback']}: {fault['error'][:80]})\n"
        )
    return (
        f"controller {result.controller}{horizon}, goal {f['goal']}, {result.steps} steps\n"
        f"{transition}{clipped}{faults}"
        f"  first {first}\n"
        f"  x range {span}, final x {final}\n"
        f"  {near}\n"
        f"  wall time {result.wall_s:.3f} s"
    )


def plot_episode(result: EpisodeResult, path: str | Path) -> None:
    """Save a figure: position per step with the goal line, engine force per step, and (when the
    controller reported one) the free energy per step.

    Needs matplotlib (the ``plot`` extra); raises ImportError saying so if it is missing.
    """
    steps = np.arange(1, result.steps + 1)
    goal = result.fields.get("goal")
    energies = [np.nan if v is None else v for v in result.free_energy]
    panels = 3 if np.isfinite(energies).any() else 2
    fig = figure(figsize=(7, 5 if panels == 2 else 7), constrained_layout=True)
    axes = fig.subplots(panels, 1, sharex=True)
    ax_x, ax_f = axes[0], axes[1]
    ax_x.plot(steps, result.series["positions"], color="tab:orange", label="position x")
    if goal is not None:
        ax_x.axhline(goal, color="tab:green", linestyle="--", label=f"goal {goal}")
    ax_x.set_ylabel("position")
    ax_x.legend(loc="best")
    horizon = "" if result.horizon is None else f", T = {result.horizon}"
    ax_x.set_title(f"Mountain Car: {result.controller}{horizon}")
    ax_f.step(steps, result.series["forces"], where="mid", color="tab:blue")
    for bound in (-ENGINE_FORCE_LIMIT, ENGINE_FORCE_LIMIT):
        ax_f.axhline(bound, color="grey", linewidth=0.8, linestyle=":")
    ax_f.set_ylim(-1.15 * ENGINE_FORCE_LIMIT, 1.15 * ENGINE_FORCE_LIMIT)
    ax_f.set_ylabel("engine force $F_a$")
    if panels == 3:
        axes[2].plot(steps, energies, color="tab:purple")
        axes[2].set_ylabel("free energy (nats)")
    axes[-1].set_xlabel("step")
    save_figure(fig, path)
