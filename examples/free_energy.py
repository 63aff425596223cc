# %% [markdown]
# # Which transition explains the Mountain Car best? Cumulative free energy on one trajectory
#
#     python examples/free_energy.py [--steps 60] [--skip-network]
#
# One trajectory is recorded from the environment (observation noise 1e-4, as in the paper's
# noisy setting) under a fixed bang-bang control sequence. The same actions and observations
# are then replayed through the agent's state filter (`rxspike.agent.StateFilter`) with three
# transition models: the analytic g, the spiking g in its direct form and in its network form
# (`build_mountain_car(form="network")`; about 55 ms per evaluation, so `--skip-network` leaves
# it out). Each step's free energy is the surprise of the observation under that model,
# `~ -log p(y_t | y_1:t-1, u_t)` (sigma points: an approximation); a lower sum means the model
# explains the trajectory better. A transition learned by `rxspike.learning` would be one more
# entry of `models` below.
#
# As a notebook (`jupytext --to notebook examples/free_energy.py`) the options come from the
# environment variable `RXSPIKE_EXAMPLE_ARGS` (e.g. `--steps 10 --skip-network`).

# %%
from __future__ import annotations

import argparse
import os
import shlex
import sys

import gymnasium as gym
import numpy as np

from rxspike.agent import StateFilter
from rxspike.approx import Unscented
from rxspike.gaussian import Gaussian
from rxspike.mountain_car import ENV_ID, build_mountain_car, mountain_car_model, register_envs

NOTEBOOK = "ipykernel" in sys.modules

# %%
parser = argparse.ArgumentParser(description="Cumulative free energy of three transitions.")
parser.add_argument("--steps", type=int, default=60)
parser.add_argument("--seed", type=int, default=0)
parser.add_argument("--skip-network", action="store_true")
args = parser.parse_args(
    shlex.split(os.environ.get("RXSPIKE_EXAMPLE_ARGS", "")) if NOTEBOOK else None
)

# %% [markdown]
# ## One noisy trajectory
#
# Open loop: swing left for 12 steps, then right for 12, and so on.


# %%
def record(steps: int, seed: int) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]:
    """Initial observation, actions and observations of one noisy, open-loop episode."""
    register_envs()
    env = gym.make(ENV_ID, obs_noise=1e-4, max_episode_steps=steps)
    y0, _ = env.reset(seed=seed)
    actions, observations = [], []
    for t in range(steps):
        u = np.array([1.0 if (t // 12) % 2 else -1.0])  # swing left, then right, ...
        y, _, terminated, truncated, _ = env.step(u)
        actions.append(u)
        observations.append(np.asarray(y, dtype=float))
        if terminated or truncated:
            break
    return np.asarray(y0, dtype=float), actions, observations


y0, actions, observations = record(args.steps, args.seed)

# %% [markdown]
# ## Replay through each model's state filter


# %%
def replay(model, y0: np.ndarray, actions, observations) -> list[float | None]:
    """Per-step free energies of the state filter of ``model`` on the recorded trajectory."""
    filt = StateFilter(model, Unscented())
    belief = Gaussian(y0, 1e-4 * np.eye(2))
    energies = []
    for u, y in zip(actions, observations, strict=True):
        belief = filt.update(belief, u, y)
        energies.append(filt.free_energy)
    filt.dispose()
    return energies


models = {
    "analytic": mountain_car_model(),
    "spiking (direct)": mountain_car_model(build_mountain_car(seed=0)),
}
if not args.skip_network:
    models["spiking (network)"] = mountain_car_model(build_mountain_car(seed=0, form="network"))
print(f"{len(actions)} steps; cumulative free energy (nats, lower explains the data better)")
for name, model in models.items():
    energies = replay(model, y0, actions, observations)
    defined = [e for e in energies if e is not None]
    print(
        f"  {name:<18} {sum(defined):12.2f}  "
        f"(mean {np.mean(defined):.3f} per step, {len(energies) - len(defined)} undefined)"
    )
