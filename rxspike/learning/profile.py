"""Per-environment defaults for learning a transition: exploration, initial states, structure.

An environment package registers a :class:`LearningProfile` for its gymnasium id (the paper's
application does so in its own package); :func:`record_and_learn` and the
``rxspike learn`` command use it. An environment without a profile is explored by uniform random
controls over its (bounded) action space from its own initial states, and can be learned only
in the unstructured form.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from rxspike.learning.data import Policy, Transitions, record_transitions
from rxspike.learning.fit import LearnedTransition, learn_transition
from rxspike.spiking import SpikingFunctionSpec

__all__ = ["LearningProfile", "profile_for", "record_and_learn", "register_profile"]


@dataclass(frozen=True)
class LearningProfile:
    """How to explore and what to assume about one environment.

    Attributes:
        policy: ``() -> Policy``: a fresh exploration policy (None: :class:`RandomHold` over
            the action space).
        reset_options: ``rng -> options`` for ``env.reset`` (random initial states), or None.
        episode_steps: reset after this many steps (None: when the env ends the episode).
        structure: ``() -> spec`` with function-free terms for the structured form, or None.
        make_kwargs: keyword arguments of ``gymnasium.make`` while recording.
    """

    policy: Callable[[], Policy] | None = None
    reset_options: Callable[[np.random.Generator], dict[str, Any]] | None = None
    episode_steps: int | None = None
    structure: Callable[[], SpikingFunctionSpec] | None = None
    make_kwargs: dict[str, Any] | None = None


_PROFILES: dict[str, LearningProfile] = {}


def register_profile(env_id: str, profile: LearningProfile) -> None:
    """Use ``profile`` for ``env_id`` (replaces an earlier one)."""
    _PROFILES[env_id] = profile


def profile_for(env_id: str) -> LearningProfile:
    """The registered profile of ``env_id``, or the default one."""
    return _PROFILES.get(env_id, LearningProfile())


def record_and_learn(
    env_id: str,
    transitions: int,
    seed: int,
    *,
    structured: bool | None = None,
    form: str = "network",
    n_neurons: int = 500,
    held_out: float = 0.2,
    reg: float = 0.1,
    report: Callable[[str], None] | None = None,
    **make_kwargs: Any,
) -> tuple[LearnedTransition, Transitions]:
    """Record ``transitions`` steps of ``env_id`` with its profile's exploration and fit them.

    Args:
        structured: the profile's structure (True), one population per state component over
            all inputs (False), or the structure when the profile has one (None).
        form: see :func:`~rxspike.learning.learn_transition`.
        n_neurons: see :func:`~rxspike.learning.learn_transition`.
        held_out: see :func:`~rxspike.learning.learn_transition`.
        reg: see :func:`~rxspike.learning.learn_transition`.
        report: called with one sentence as each phase (recording, fitting) starts.
        make_kwargs: passed to ``gymnasium.make`` (over the profile's).

    Raises:
        ValueError: ``structured=True`` for an environment whose profile has no structure.
    """
    import gymnasium as gym

    profile = profile_for(env_id)
    if structured and profile.structure is None:
        raise ValueError(
            f"{env_id}: no structured form is registered; learn it --unstructured or give a "
            f"spec to rxspike.learning.learn_transition"
        )
    use_structure = profile.structure is not None if structured is None else structured
    env = gym.make(env_id, **{**(profile.make_kwargs or {}), **make_kwargs})
    if report is not None:
        report(f"recording {transitions} transitions of {env_id}")
    try:
        data = record_transitions(
            env,
            transitions,
            seed,
            None if profile.policy is None else profile.policy(),
            episode_steps=profile.episode_steps,
            reset_options=profile.reset_options,
        )
    finally:
        env.close()
    spec = profile.structure() if use_structure and profile.structure is not None else None
    if report is not None:
        kind = "structured" if use_structure else "unstructured"
        report(f"fitting the {kind} {form}-form transition")
    learned = learn_transition(
        data, spec, seed, held_out=held_out, form=form, n_neurons=n_neurons, reg=reg
    )
    return learned, data
