"""The paper's application: the Mountain Car parking task on the generic rxspike layers.

Everything specific to the Mountain Car lives here: the physics (:mod:`.physics`), the gymnasium
environment and its rendering (:mod:`.env`, :mod:`.render`; importing this package registers
``rxspike/MountainCarParking-v0``), the spiking transition spec (:mod:`.spiking`), the agent
factory (:mod:`.agent`), the episode's controllers, record and figure on the generic runner
(:mod:`.experiment`) and the live demo's scene and subcommands (:mod:`.demo`).
"""

from __future__ import annotations

from rxspike.mountain_car.agent import (
    TRANSITIONS,
    engine_force_rule,
    mountain_car_agent,
    mountain_car_model,
)
from rxspike.mountain_car.env import (
    ACTION_BOUND,
    ENV_ID,
    INITIAL_STATE,
    MountainCarParkingEnv,
    register_envs,
)
from rxspike.mountain_car.experiment import make_controller, run_mountain_car
from rxspike.mountain_car.render import render_frame
from rxspike.mountain_car.spiking import build_mountain_car, mountain_car_spec

__all__ = [
    "ACTION_BOUND",
    "ENV_ID",
    "INITIAL_STATE",
    "TRANSITIONS",
    "MountainCarParkingEnv",
    "build_mountain_car",
    "engine_force_rule",
    "make_controller",
    "mountain_car_agent",
    "mountain_car_model",
    "mountain_car_spec",
    "register_envs",
    "render_frame",
    "run_mountain_car",
]
