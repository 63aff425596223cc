"""The episode's steps as a stream: a runner hook that emits one event per step.

:class:`StepStream` is an :class:`~rxspike.agent.runner.EpisodeHook`; pass it to
:func:`~rxspike.agent.run_episode` (``hooks=(stream,)``) and subscribe to :attr:`StepStream.steps`
to be told of every step as it happens (a live view, a recorder), instead of reading the
:class:`~rxspike.agent.runner.EpisodeResult` afterwards::

    stream = StepStream()
    stream.steps.subscribe(lambda event: print(event.step, event.observation))
    run_episode(env, controller, 100, hooks=(stream,))

It emits :class:`StepEvent` objects: step 0 after the reset (the initial observation), then
step ``k`` after the ``k``-th action, and completes when the episode ends. Nothing is built
while nobody subscribes.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from reactivex import Observable
from reactivex.subject import Subject

from rxspike.agent.runner import EpisodeHook, EpisodeResult

__all__ = ["StepEvent", "StepStream"]


@dataclass(frozen=True, eq=False)
class StepEvent:
    """One step of an episode.

    Attributes:
        step: 0 for the initial observation, else the number of actions executed.
        observation: What the controller observed, float ``(dy,)``.
        action: The action executed at this step, float ``(da,)`` (None at step 0).
        reward: The environment's reward (None at step 0).
        free_energy: The controller's free energy after taking in the observation (nats), or
            None (step 0, or a controller that reports none).
        info: The environment's ``info`` dict of this step.
        result: The episode's record so far (its series hold this step).
    """

    step: int
    observation: np.ndarray
    action: np.ndarray | None
    reward: float | None
    free_energy: float | None
    info: Mapping[str, Any]
    result: EpisodeResult


class StepStream(EpisodeHook):
    """A runner hook whose :attr:`steps` observable emits a :class:`StepEvent` per step and
    completes at the end of the episode (also when the episode stopped with an error). Use one
    per episode."""

    def __init__(self) -> None:
        self._subject: Subject[StepEvent] = Subject()

    @property
    def steps(self) -> Observable[StepEvent]:
        """The step events (hot: a late subscriber gets the steps from then on)."""
        return self._subject

    def begin(self, result: EpisodeResult, observation: np.ndarray, info: dict[str, Any]) -> None:
        if self._subject.observers:
            self._subject.on_next(StepEvent(
                0, np.asarray(observation, dtype=np.float64).reshape(-1), None, None, None, info,
                result,
            ))

    def step(
        self,
        result: EpisodeResult,
        action: np.ndarray,
        observation: np.ndarray,
        reward: float,
        info: dict[str, Any],
    ) -> None:
        if self._subject.observers:
            self._subject.on_next(StepEvent(
                result.steps, np.asarray(observation, dtype=np.float64).reshape(-1),
                np.asarray(action, dtype=np.float64).reshape(-1), float(reward),
                result.free_energy[-1], info, result,
            ))

    def end(self, result: EpisodeResult) -> None:
        self._subject.on_completed()
