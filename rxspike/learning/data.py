"""Transitions ``(s_t, u_t, s_{t+1})`` recorded from a gymnasium environment, and their npz file.

The environment's observation is taken as the state and its action space must be a ``Box``.
Exploration is either :class:`RandomHold` (uniform random controls, each held for a random
number of steps) or any policy ``policy(observation, rng) -> action``. Where the environment
accepts it, every episode starts from a state drawn by ``reset_options(rng) -> options`` (e.g.
:func:`initial_state_options` for ``reset(options={"initial_state": s0})``). One seed drives
everything: the environment's resets, the initial states and the policy.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from os import PathLike
from typing import Any

import numpy as np

from rxspike._npz import NpzContent, save_npz

__all__ = [
    "Policy",
    "RandomHold",
    "Transitions",
    "initial_state_options",
    "load_transitions",
    "record_transitions",
    "save_transitions",
]

Policy = Callable[[np.ndarray, np.random.Generator], np.ndarray]
"""``policy(observation (ds,), rng) -> action (du,)``; draws only from ``rng``."""

FORMAT_VERSION = 1


@dataclass(frozen=True, eq=False)
class Transitions:
    """Recorded transitions; row ``i`` is one step.

    Attributes:
        states: ``(n, ds)`` observation before the step. controls: ``(n, du)`` action taken.
        next_states: ``(n, ds)`` observation after it. episodes: ``(n,)`` episode index.
        meta: JSON-serialisable description (env id, seed, policy), saved with the data.
    """

    states: np.ndarray
    controls: np.ndarray
    next_states: np.ndarray
    episodes: np.ndarray
    meta: dict[str, Any]

    def __post_init__(self) -> None:
        n = self.states.shape[0]
        shapes = (self.controls.shape[0], self.next_states.shape[0], self.episodes.shape[0])
        if any(k != n for k in shapes) or self.states.shape != self.next_states.shape:
            raise ValueError(
                f"Transitions: states {self.states.shape}, controls {self.controls.shape}, "
                f"next_states {self.next_states.shape} and episodes {self.episodes.shape} "
                f"must describe the same number of steps"
            )
        for name in ("states", "controls", "next_states"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"Transitions: {name} contains NaN or inf")

    def __len__(self) -> int:
        return int(self.states.shape[0])

    @property
    def inputs(self) -> np.ndarray:
        """Stacked ``(s_t, u_t)``, shape ``(n, ds + du)``: the transition function's input."""
        return np.concatenate([self.states, self.controls], axis=1)

    def subset(self, rows: np.ndarray) -> Transitions:
        """The transitions at ``rows`` (indices or a boolean mask)."""
        return Transitions(
            self.states[rows],
            self.controls[rows],
            self.next_states[rows],
            self.episodes[rows],
            dict(self.meta),
        )

    def split(self, held_out: float, seed: int | None = 0) -> tuple[Transitions, Transitions]:
        """``(train, held_out)``: a random fraction ``held_out`` of the rows set aside."""
        if not 0.0 < held_out < 1.0:
            raise ValueError(f"Transitions.split: held_out must be in (0, 1), got {held_out}")
        order = np.random.default_rng(seed).permutation(len(self))
        k = max(1, round(held_out * len(self)))
        return self.subset(np.sort(order[k:])), self.subset(np.sort(order[:k]))


class RandomHold:
    """Random exploration: a control drawn uniformly in ``[low, high]`` (``(du,)`` or scalars),
    held for a number of steps drawn uniformly in ``hold = (min, max)`` (persistence lets the
    system travel further than with a fresh control each step)."""

    def __init__(self, low: Any, high: Any, hold: tuple[int, int] = (1, 10)) -> None:
        self.low = np.atleast_1d(np.asarray(low, dtype=np.float64))
        self.high = np.atleast_1d(np.asarray(high, dtype=np.float64))
        if self.low.shape != self.high.shape or not np.all(self.high >= self.low):
            raise ValueError(f"RandomHold: need low <= high, got {low!r}, {high!r}")
        if not np.all(np.isfinite(self.low)) or not np.all(np.isfinite(self.high)):
            raise ValueError("RandomHold: low and high must be finite")
        self.hold = (int(hold[0]), int(hold[1]))
        if not 1 <= self.hold[0] <= self.hold[1]:
            raise ValueError(f"RandomHold: hold must be (min, max) with 1 <= min <= max: {hold}")
        self._left = 0
        self._u = self.low

    def reset(self) -> None:
        """Draw a fresh control at the next call (a new episode)."""
        self._left = 0

    def __call__(self, observation: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        if self._left == 0:
            self._u = rng.uniform(self.low, self.high)
            self._left = int(rng.integers(self.hold[0], self.hold[1] + 1))
        self._left -= 1
        u: np.ndarray = self._u.copy()
        return u

    def describe(self) -> dict[str, Any]:
        """JSON description for the dataset's meta."""
        return {"random_hold": [self.low.tolist(), self.high.tolist(), list(self.hold)]}


def initial_state_options(
    low: Any, high: Any, key: str = "initial_state"
) -> Callable[[np.random.Generator], dict[str, Any]]:
    """``reset_options`` drawing the initial state uniformly in the box ``[low, high]``, passed
    as ``reset(options={key: s0})`` (default key ``"initial_state"``)."""
    lo = np.asarray(low, dtype=np.float64)
    hi = np.asarray(high, dtype=np.float64)

    def draw(rng: np.random.Generator) -> dict[str, Any]:
        return {key: rng.uniform(lo, hi)}

    return draw


def _box_action_space(env: Any) -> tuple[int, int]:
    from gymnasium import spaces

    if not isinstance(env.action_space, spaces.Box):
        raise ValueError(
            f"record_transitions: the action space must be a gymnasium Box, got {env.action_space}"
        )
    obs = env.observation_space
    if not isinstance(obs, spaces.Box) or len(obs.shape) != 1:
        raise ValueError(
            f"record_transitions: the observation (the state) must be a 1-d Box, got {obs}"
        )
    return int(obs.shape[0]), int(np.prod(env.action_space.shape))


def record_transitions(
    env: Any,
    n: int,
    seed: int,
    policy: Policy | None = None,
    *,
    episode_steps: int | None = None,
    reset_options: Callable[[np.random.Generator], dict[str, Any]] | None = None,
) -> Transitions:
    """Run ``env`` for ``n`` steps and record every transition.

    Args:
        env: a gymnasium environment (observation = state, ``Box`` actions).
        n: number of transitions.
        seed: seeds ``env.reset`` (``seed + episode``) and one Generator for the policy and the
            initial states, so the same seed gives the same data.
        policy: exploration; default :class:`RandomHold` over the action space (which must then
            be finite). A policy with a ``reset()`` method is reset at every episode start.
        episode_steps: reset after this many steps (None: only when the env ends the episode).
        reset_options: ``rng -> options`` for ``env.reset(options=...)`` per episode (None:
            the env's own initial state).
    """
    if int(n) != n or n < 1:
        raise ValueError(f"record_transitions: n must be a positive integer, got {n!r}")
    ds, du = _box_action_space(env)
    rng = np.random.default_rng(seed)
    if policy is None:
        low, high = env.action_space.low.reshape(-1), env.action_space.high.reshape(-1)
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise ValueError("record_transitions: give a policy for an unbounded action space")
        policy = RandomHold(low, high)
    states = np.empty((n, ds))
    controls = np.empty((n, du))
    nexts = np.empty((n, ds))
    episodes = np.empty(n, dtype=np.int64)
    episode, steps, obs = -1, 0, None
    for i in range(int(n)):
        if obs is None:
            episode += 1
            options = None if reset_options is None else reset_options(rng)
            obs, _ = env.reset(seed=int(seed) + episode, options=options)
            steps = 0
            reset = getattr(policy, "reset", None)
            if callable(reset):
                reset()
        chosen = policy(np.asarray(obs, dtype=np.float64), rng)
        action = np.asarray(chosen, dtype=np.float64).reshape(-1)
        if action.shape != (du,) or not np.all(np.isfinite(action)):
            raise ValueError(f"record_transitions: policy returned {action!r} at step {i}")
        nxt, _, terminated, truncated, _ = env.step(action.reshape(env.action_space.shape))
        states[i], controls[i], nexts[i], episodes[i] = obs, action, nxt, episode
        steps += 1
        obs = nxt
        if terminated or truncated or (episode_steps is not None and steps >= episode_steps):
            obs = None
    spec = getattr(env, "spec", None)
    describe = getattr(policy, "describe", None)
    meta = {
        "env": None if spec is None else spec.id,
        "seed": int(seed),
        "policy": describe() if callable(describe) else getattr(policy, "__name__", "user"),
        "episode_steps": episode_steps,
    }
    return Transitions(states, controls, nexts, episodes, meta)


def save_transitions(data: Transitions, path: str | PathLike[str]) -> None:
    """Write ``data`` to ``path`` (``.npz``; arrays plus a JSON ``meta``; no pickle)."""
    meta = {"format": FORMAT_VERSION, **data.meta}
    save_npz(
        path,
        meta=np.array(json.dumps(meta)),
        states=data.states,
        controls=data.controls,
        next_states=data.next_states,
        episodes=data.episodes,
    )


def load_transitions(path: str | PathLike[str]) -> Transitions:
    """Read transitions written by :func:`save_transitions` (checked, no pickle).

    Raises:
        FileNotFoundError: no such file.
        FileFormatError: a damaged file, another kind of file, another format version
            (named), or arrays of inconsistent shapes or with NaN/inf; the message names the
            file and the problem.
    """
    c = NpzContent(path, "transitions")
    meta = c.json("meta")
    version = meta.pop("format", None)
    if version != FORMAT_VERSION:
        raise c.error(
            f"transitions format version {version!r:.40}, this rxspike reads version "
            f"{FORMAT_VERSION}"
        )
    states = c.array("states", (None, None))
    n, ds = states.shape
    return Transitions(
        states,
        c.array("controls", (n, None)),
        c.array("next_states", (n, ds)),
        c.array("episodes", (n,), kind="int"),
        meta,
    )
