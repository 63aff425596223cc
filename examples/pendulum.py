# %% [markdown]
# # Balance gymnasium's Pendulum-v1 upright with the active-inference agent
#
#     python examples/pendulum.py [--episodes 3] [--steps 60] [--horizon 10]
#
# Not the Mountain Car: the agent's model is the pendulum's own physics (gymnasium's equations,
# written out below), with the state `s = (theta, theta_dot)` (theta = 0 upright) and a bounded
# torque `2 tanh(u)`. The env observes `(cos theta, sin theta, theta_dot)`: a nonlinear
# observation, so the agent takes a callable `h(s)` and makes each episode's initial belief from
# the first observation. The action rule applies the expected torque `E_q[2 tanh(u)]` in the
# env's units. One agent serves every episode: `reset` starts the next one without rebuilding
# its graphs.
#
# As a notebook (`jupytext --to notebook examples/pendulum.py`) the options come from the
# environment variable `RXSPIKE_EXAMPLE_ARGS` (e.g. `--episodes 1 --steps 20`).

# %%
from __future__ import annotations

import argparse
import os
import shlex
import sys

import gymnasium as gym
import numpy as np

from rxspike.agent import (
    ActiveInferenceAgent,
    EpisodeHook,
    ExpectedEffect,
    GoalSchedule,
    StateSpaceModel,
    run_episode,
)
from rxspike.gaussian import Gaussian

NOTEBOOK = "ipykernel" in sys.modules
MAX_TORQUE, DT, G = 2.0, 0.05, 10.0  # Pendulum-v1 (mass 1, length 1)

# %%
parser = argparse.ArgumentParser(description="Balance Pendulum-v1 with the agent.")
parser.add_argument("--episodes", type=int, default=3)
parser.add_argument("--steps", type=int, default=60)
parser.add_argument("--horizon", type=int, default=10)
args = parser.parse_args(
    shlex.split(os.environ.get("RXSPIKE_EXAMPLE_ARGS", "")) if NOTEBOOK else None
)

# %% [markdown]
# ## The model: the pendulum's physics and what the env shows


# %%
def pendulum(s: np.ndarray, u: np.ndarray) -> np.ndarray:
    """One env step of gymnasium's pendulum (without its speed clip) under torque 2 tanh(u)."""
    theta, omega = s
    omega = omega + (1.5 * G * np.sin(theta) + 3.0 * MAX_TORQUE * np.tanh(u[0])) * DT
    return np.array([theta + omega * DT, omega])


def observe(s: np.ndarray) -> np.ndarray:
    """What the env shows: (cos theta, sin theta, theta_dot)."""
    return np.array([np.cos(s[0]), np.sin(s[0]), s[1]])


def belief_from(observation: np.ndarray) -> Gaussian:
    """p(s_0) from the first observation: the angle from its cosine and sine."""
    theta = np.arctan2(observation[1], observation[0])
    return Gaussian([theta, observation[2]], 1e-6 * np.eye(2))


# %% [markdown]
# ## The agent
#
# Goal: upright and at rest from the next step on; the action rule hands the env the expected
# torque.


# %%
def make_agent(horizon: int) -> ActiveInferenceAgent:
    """The active-inference agent with horizon ``horizon`` steps."""
    model = StateSpaceModel(
        pendulum, state_dim=2, control_dim=1, transition_noise=1e-6,
        observation=observe, observation_dim=3, observation_noise=1e-6,
    )
    torque = ExpectedEffect(
        lambda u: MAX_TORQUE * np.tanh(u),
        lambda a: np.arctanh(np.clip(np.asarray(a) / MAX_TORQUE, -1 + 1e-9, 1 - 1e-9)),
        env_units=True,  # act() returns the torque the env takes
    )
    return ActiveInferenceAgent(
        model,
        GoalSchedule(mean=[1.0, 0.0, 0.0], near_variance=1e-2, deadline=1),  # upright, at rest
        initial_belief=belief_from,
        horizon=horizon,
        control_prior=Gaussian([0.0], [[4.0]]),
        action_rule=torque,
        name="active-inference",
    )


class Angle(EpisodeHook):
    """Adds the angle per step and the final angle to the episode record."""

    def step(self, result, action, observation, reward, info) -> None:
        result.record("theta", float(np.arctan2(observation[1], observation[0])))

    def end(self, result) -> None:
        result.fields["final_theta"] = result.series["theta"][-1] if result.steps else None


# %% [markdown]
# ## Episodes
#
# Each starts within 0.3 rad of upright (the env's own draw from the episode's seed).

# %%
env = gym.make("Pendulum-v1")
agent = make_agent(args.horizon)
for episode in range(args.episodes):
    result = run_episode(
        env, agent, args.steps, hooks=[Angle()], seed=episode,
        options={"x_init": 0.3, "y_init": 0.5},  # start within 0.3 rad of upright
    )
    theta = np.abs(result.series["theta"])
    start = np.arctan2(result.initial_observation[1], result.initial_observation[0])
    print(
        f"episode {episode}: start {start:+.3f} rad, final "
        f"{result.fields['final_theta']:+.4f} rad, max |torque| "
        f"{np.abs(result.actions).max():.2f}, return {result.total_reward:.2f}, "
        f"steps within 0.05 rad {int((theta < 0.05).sum())}/{result.steps}"
    )
env.close()
