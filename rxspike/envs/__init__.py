"""Gymnasium environments of rxspike.

``register_envs()`` registers ``rxspike/MountainCarParking-v0`` (idempotent); it is also the
``gymnasium.envs`` entry point declared in pyproject.toml.
"""

from __future__ import annotations

import gymnasium as gym

from rxspike.envs.mountain_car import ACTION_BOUND, INITIAL_STATE, MountainCarParkingEnv
from rxspike.envs.render import render_frame

__all__ = [
    "ACTION_BOUND",
    "ENV_ID",
    "INITIAL_STATE",
    "MountainCarParkingEnv",
    "register_envs",
    "render_frame",
]

ENV_ID = "rxspike/MountainCarParking-v0"
"""Gymnasium id of the Mountain Car parking environment."""


def register_envs() -> None:
    """Register the rxspike environments with gymnasium; calling it again does nothing."""
    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="rxspike.envs.mountain_car:MountainCarParkingEnv",
            max_episode_steps=100,
        )
