"""What the Mountain Car's learner may assume: its exploration and the structure of g.

The structure is the paper's spec (:func:`rxspike.mountain_car.mountain_car_spec`) with every
term's function removed: it says only that ``dv`` is a sum of a term of ``x`` (two populations,
split at 0), a term of ``v`` and a term of ``u``, and that ``x_{t+1} = x_t + v_{t+1}``; the
term values are fitted to data. Exploration: random controls in ``[-3, 3]`` (where ``tanh``
is not yet saturated) held for 1 to 10 steps, episodes of 50 steps from initial states drawn
uniformly in ``x in [-1.2, 0.6]``, ``v in [-0.07, 0.07]``. Importing :mod:`rxspike.mountain_car`
registers the profile.
"""

from __future__ import annotations

from dataclasses import replace
from os import PathLike
from typing import Any

from rxspike._npz import NpzContent, describe_file
from rxspike.agent.agent import ActiveInferenceAgent
from rxspike.errors import BuildError
from rxspike.learning.data import RandomHold, initial_state_options
from rxspike.learning.profile import LearningProfile, register_profile
from rxspike.mountain_car.agent import mountain_car_agent
from rxspike.mountain_car.env import ENV_ID
from rxspike.mountain_car.spiking import mountain_car_spec
from rxspike.spiking import SpikingFunctionSpec
from rxspike.spiking.io import function_from_content

__all__ = [
    "CONTROL_RANGE",
    "INITIAL_STATE_BOX",
    "PROFILE",
    "learned_controller",
    "mountain_car_structure",
]

CONTROL_RANGE = (-3.0, 3.0)
"""Range of the random exploration controls u."""

INITIAL_STATE_BOX = ((-1.2, -0.07), (0.6, 0.07))
"""``(low, high)`` of the random initial states ``(x, v)``."""


def mountain_car_structure(**spec_options: Any) -> SpikingFunctionSpec:
    """The paper's spec without functions (``spec_options`` as :func:`mountain_car_spec`)."""
    spec = mountain_car_spec(**spec_options)
    return replace(
        spec,
        terms=tuple(replace(term, function=None) for term in spec.terms),
        name="learned mountain car g",
    )


PROFILE = LearningProfile(
    policy=lambda: RandomHold(*CONTROL_RANGE, hold=(1, 10)),
    reset_options=initial_state_options(*INITIAL_STATE_BOX),
    episode_steps=50,
    structure=mountain_car_structure,
)
"""The Mountain Car's exploration profile (registered for its env id): random controls held
for 1-10 steps, random initial states in ``INITIAL_STATE_BOX``, 50-step episodes, and the
paper's structure (:func:`mountain_car_structure`) for structured learning."""

register_profile(ENV_ID, PROFILE)


def learned_controller(
    path: str | PathLike[str],
    *,
    horizon: int = 20,
    goal: float = 0.5,
    action_rule: str = "mean",
    errors: str = "terminate",
) -> ActiveInferenceAgent:
    """The paper's agent planning with the transition saved at ``path`` (``rxspike learn``,
    or any file of :func:`~rxspike.spiking.save_spiking_function`), or with the NIR graph in
    ``path`` (:func:`rxspike.neuromorphic.load_nir_function`): an HDF5 file is read as a NIR
    graph, a zip archive as a saved function, whatever its name.

    Only ``g`` is replaced: the model keeps the paper's ``Q = R = 1e-4 I`` so that the agent
    differs from the reference agent by its transition alone (the learned ``Q`` stored in the
    file is reported by ``rxspike learn``). The agent's ``name`` and the ``kind`` of its
    ``transition_record`` say which: ``"learned"``, ``"saved"`` (a spiking function without
    the learned part) or ``"nir"``.

    Raises:
        ValueError: the file is missing, neither a saved spiking function nor a NIR graph
            (saying what it is), or not a function of ``(s, u)`` with sizes ``(2, 1)`` and two
            outputs.
    """
    try:
        kind = describe_file(path)
    except OSError as exc:
        raise ValueError(f"--transition: cannot load a spiking function: {exc}") from exc
    if kind not in ("a zip archive", "an HDF5 file"):
        raise ValueError(
            f"--transition: {path}: not an rxspike spiking-function file (.npz) or NIR graph "
            f"(.nir): it is {kind}"
        )
    nir_file = kind == "an HDF5 file"
    try:
        if nir_file:
            from rxspike.neuromorphic.files import load_nir_function

            g = load_nir_function(path)
            meta: dict[str, Any] = {}
        else:
            content = NpzContent(path, "spiking function")
            g = function_from_content(content)
            # the build seed, if the file is a learned one
            meta = content.json("x_meta") if content.has("x_meta") else {}
    except ImportError as exc:
        raise ValueError(f"--transition {path}: {exc}") from exc
    except (OSError, BuildError, KeyError, ValueError) as exc:
        raise ValueError(f"--transition: cannot load a spiking function: {exc}") from exc
    if g.input_sizes != (2, 1) or g.dim_out != 2:
        raise ValueError(
            f"--transition {path}: the Mountain Car needs g(s, u) with input sizes (2, 1) and 2 "
            f"outputs, the file holds input sizes {g.input_sizes} and {g.dim_out} outputs"
        )
    agent = mountain_car_agent(
        "spiking", horizon=horizon, goal=goal, action_rule=action_rule, transition=g,
        errors=errors,
    )
    if nir_file:
        agent.name = "nir"
        agent.transition_record = {"kind": "nir", "form": g.form, "seed": None}
        return agent
    # a file of `rxspike learn` carries the learned part (Q); else a saved spiking function
    agent.name = "learned" if content.has("x_noise") else "saved"
    agent.transition_record = {"kind": agent.name, "form": g.form, "seed": meta.get("seed")}
    return agent
