"""What a view or a replay shows of a Mountain Car step, as plain JSON data.

One function per record: :func:`run_fields` (the run's description: controller, transition,
goal, steps, horizon), :func:`step_fields` (the car at one step: position, velocity, action,
engine force, free energy, the plan, the raster's evaluation) and :func:`end_fields` (the end
state: goal reached at step N). The terminal demo writes them into its trace
(``tracer.step_record``, ``tracer.run_record``); the web page shows them live and
``rxspike trace view`` replays them. :class:`RasterEvaluation` follows the evaluation the raster
shows by subscribing to the first planning node's spike stream.
"""

from __future__ import annotations

from typing import Any

from reactivex.disposable import Disposable

from rxspike.agent.runner import EpisodeResult
from rxspike.agent.steps import StepEvent

__all__ = ["RasterEvaluation", "end_fields", "planning_spike_node", "run_fields", "step_fields"]


def planning_spike_node(controller: Any) -> Any | None:
    """The spiking node of the plan's first transition (``s_t -> s_{t+1}``, the one the action
    follows), or None for a controller without a spiking planner."""
    planner = getattr(controller, "planner", None)
    transitions = getattr(planner, "transitions", None) or []
    node = transitions[0] if transitions else None
    return node if hasattr(node, "spikes") else None


class RasterEvaluation:
    """The id of the latest evaluation of the plan's first spiking transition, followed by
    subscribing to its ``spikes`` stream (so only while this object is open: a spiking node
    numbers its evaluations only while someone listens).

    Attributes:
        evaluation: The latest evaluation id seen, or None.
    """

    def __init__(self, controller: Any) -> None:
        self.evaluation: int | None = None
        node = planning_spike_node(controller)
        self._subscription: Disposable | None = None if node is None else node.spikes.subscribe(
            self._seen
        )

    def _seen(self, batch: Any) -> None:
        self.evaluation = int(batch.evaluation)

    def close(self) -> None:
        """Unsubscribe (idempotent)."""
        if self._subscription is not None:
            self._subscription.dispose()
            self._subscription = None


def run_fields(controller: Any, *, steps: int, goal: float) -> dict[str, Any]:
    """The run's description: ``controller`` (name), ``transition`` (``{"kind", "form",
    "seed"}`` or None), ``goal``, ``steps`` (the episode's length) and ``horizon`` (None: the
    controller does not plan)."""
    record = getattr(controller, "transition_record", None)
    horizon = getattr(controller, "horizon", None)
    return {
        "controller": str(controller.name),
        "transition": None if record is None else dict(record),
        "goal": float(goal),
        "steps": int(steps),
        "horizon": None if horizon is None else int(horizon),
    }


def step_fields(event: StepEvent, controller: Any, evaluation: int | None) -> dict[str, Any]:
    """The car at ``event``'s step: ``position`` and ``velocity`` (the true state, as in the
    episode's JSON ``positions``), ``action`` (the control ``u``), ``force`` (engine force
    ``F_a``), ``free_energy`` (nats), ``plan`` (the planned positions of the last plan, or None)
    and ``evaluation`` (the raster's evaluation id, or None). Step 0 has no action or force."""
    state = event.info.get("state", event.observation)
    planned = getattr(controller, "planned_positions", None)
    plan = planned() if callable(planned) else None
    return {
        "position": float(state[0]),
        "velocity": float(state[1]),
        "action": None if event.action is None else float(event.action[0]),
        "force": None if event.step == 0 else float(event.info["engine_force"]),
        "free_energy": event.free_energy,
        "plan": None if plan is None else [float(x) for x in plan],
        "evaluation": evaluation,
    }


def end_fields(result: EpisodeResult) -> dict[str, Any]:
    """The end state: ``steps`` run, ``arrival_step`` (first step within ``NEAR_GOAL`` of the
    goal, or None), ``final_position`` and ``steps_near_goal`` (from the record's fields)."""
    f = result.fields
    return {
        "steps": result.steps,
        "arrival_step": f.get("arrival_step"),
        "final_position": f.get("final_position"),
        "steps_near_goal": f.get("steps_near_goal"),
    }
