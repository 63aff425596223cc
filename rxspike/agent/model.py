"""What an active-inference agent believes about the world: its generative model and its goal.

Units and shapes: states ``s`` have dimension ``ds``, controls ``u`` dimension ``du``,
observations ``y`` dimension ``dy``; one step of the model is one step of the environment.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from rxspike.errors import GraphError
from rxspike.gaussian import Gaussian

__all__ = ["GoalSchedule", "StateSpaceModel"]


def _matrix(value: object, shape: tuple[int, int], what: str) -> np.ndarray:
    arr = np.array(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = arr * np.eye(shape[0])
    if arr.shape != shape:
        raise GraphError(f"StateSpaceModel.{what}: shape {arr.shape}, expected {shape}")
    if not np.isfinite(arr).all():
        raise GraphError(f"StateSpaceModel.{what}: contains NaN or inf")
    return arr


@dataclass(frozen=True)
class StateSpaceModel:
    """``s_k ~ N(f(s_{k-1}, u_k), Q)``, ``y_k ~ N(h(s_k), R)``.

    Args:
        transition: ``f(s, u) -> s_next``; per point on arrays ``(ds,)``, ``(du,)``, or batched
            on ``(n, ds)``, ``(n, du)`` when ``transition.batched`` is true (a spiking function
            is batched: all sigma points in one call).
        state_dim: ``ds``.
        control_dim: ``du``.
        transition_noise: ``Q``, ``(ds, ds)`` (a scalar means ``Q * I``).
        observation: ``C`` ``(dy, ds)`` for a linear observation ``h(s) = C s`` (default the
            identity), or a callable ``h(s) -> y`` (per point or batched, as ``transition``).
        observation_noise: ``R``, ``(dy, dy)`` (a scalar means ``R * I``).
        observation_dim: ``dy``; needed only when ``observation`` is a callable.
    """

    transition: Callable[..., np.ndarray]
    state_dim: int
    control_dim: int
    transition_noise: np.ndarray | float = 1e-4
    observation: np.ndarray | Callable[..., np.ndarray] | None = None
    observation_noise: np.ndarray | float = 1e-4
    observation_dim: int | None = None

    def __post_init__(self) -> None:
        if not callable(self.transition):
            raise GraphError("StateSpaceModel.transition must be callable")
        ds, du = int(self.state_dim), int(self.control_dim)
        if ds < 1 or du < 1:
            raise GraphError(f"StateSpaceModel: state_dim={ds} and control_dim={du} must be >= 1")
        object.__setattr__(self, "state_dim", ds)
        object.__setattr__(self, "control_dim", du)
        object.__setattr__(self, "transition_noise", _matrix(self.transition_noise, (ds, ds), "Q"))
        if self.observation is None:
            object.__setattr__(self, "observation", np.eye(ds))
        if callable(self.observation):
            if self.observation_dim is None:
                raise GraphError("StateSpaceModel: a callable observation needs observation_dim")
            dy = int(self.observation_dim)
        else:
            obs = np.array(self.observation, dtype=np.float64)
            if obs.ndim != 2 or obs.shape[1] != ds:
                raise GraphError(
                    f"StateSpaceModel.observation: shape {obs.shape}, expected (dy, {ds})"
                )
            dy = obs.shape[0]
            object.__setattr__(self, "observation", obs)
        object.__setattr__(self, "observation_dim", dy)
        object.__setattr__(
            self, "observation_noise", _matrix(self.observation_noise, (dy, dy), "R")
        )


@dataclass(frozen=True)
class GoalSchedule:
    """The preference prior ``p'(y_k)`` over future observations, as in the paper.

    At planning time ``t`` (``t`` actions executed so far) the horizon step ``k = 1..T`` is
    absolute step ``t + k``; its goal prior is ``N(mean, near_variance I)`` from the deadline on
    (``t + k >= deadline``) and ``N(mean, far_variance I)`` before. With ``deadline = T`` (the
    default: ``None`` means the horizon length) this is the paper's schedule: tight for
    ``T - t <= k <= T``. The deadline is absolute: after it every future step is tight.

    A shrinking horizon (``margin`` set): steps after ``deadline + margin`` are not planned
    for: their goal prior is the broad ``far_variance`` again, so the graph keeps its ``T``
    slices (nothing is rebuilt) while only the steps up to ``deadline + margin`` carry the
    goal. Near the deadline the effective horizon is ``deadline + margin - t`` steps.

    Args:
        mean: Preferred observation ``y*`` (``(dy,)``), e.g. ``(x, 0)``: be at x, at rest.
        far_variance: Variance before the deadline (broad: exploration allowed), default 1e8.
        near_variance: Variance from the deadline on (sharp), default 1e-8.
        deadline: Absolute step from which the goal is tight; ``None``: the horizon length.
        margin: ``None`` (default): every step from the deadline on is tight (the paper).
            An integer ``>= 0``: plan only up to step ``deadline + margin`` (see above).
    """

    mean: np.ndarray
    far_variance: float = 1e8
    near_variance: float = 1e-8
    deadline: int | None = None
    margin: int | None = None
    _messages: dict[float, Gaussian] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        mean = np.atleast_1d(np.array(self.mean, dtype=np.float64))
        if mean.ndim != 1 or not np.isfinite(mean).all():
            raise GraphError(f"GoalSchedule.mean must be a finite vector, got {self.mean!r}")
        for what in ("far_variance", "near_variance"):
            value = getattr(self, what)
            if not (np.isfinite(value) and value > 0):
                raise GraphError(f"GoalSchedule.{what} must be finite and > 0, got {value!r}")
        object.__setattr__(self, "mean", mean)
        for what in ("deadline", "margin"):
            value = getattr(self, what)
            if value is not None and (int(value) != value or value < 0):
                raise GraphError(f"GoalSchedule.{what} must be an integer >= 0, got {value!r}")

    def variances(self, t: int, horizon: int) -> np.ndarray:
        """Goal variance of each horizon step ``k = 1..horizon`` at planning time ``t``."""
        deadline = horizon if self.deadline is None else self.deadline
        step = t + np.arange(1, horizon + 1)
        tight = step >= deadline
        if self.margin is not None:
            tight &= step <= deadline + self.margin
        return np.where(tight, self.near_variance, self.far_variance)

    def message(self, variance: float) -> Gaussian:
        """The goal message ``N(mean, variance I)`` (cached: the same object for the same
        variance, so an unchanged goal costs nothing in a planning wave)."""
        msg = self._messages.get(variance)
        if msg is None:
            d = self.mean.size
            msg = Gaussian(self.mean, variance * np.eye(d))
            self._messages[variance] = msg
        return msg
