"""Benchmark the active-inference Mountain Car agent: episode wall time and per-step planning.

Prints one JSON object: for each controller (reference, spiking) and horizon (20, 50), the
100-step episode wall time (s), the median planning time per step (ms), the median state-filter
time per step (ms), the steps at which x >= 0.4 and x >= 0.5 were first reached, and the number
of batched transition evaluations. The spiking network build (and numba's first compilation,
done once per process) is excluded and reported separately.

    python benchmarks/agent.py --json
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import rxspike.mountain_car  # noqa: F401  (registers the environment)
from rxspike._args import add_json_flags, emit_json
from rxspike.mountain_car import ENV_ID, mountain_car_agent


def run(kind: str, horizon: int, steps: int) -> dict:
    t0 = time.perf_counter()
    agent = mountain_car_agent(kind, horizon=horizon, goal=0.5, seed=0)
    build_s = time.perf_counter() - t0
    env = gym.make(ENV_ID, goal=0.5, max_episode_steps=steps)
    obs, _ = env.reset(seed=0)
    agent.reset(obs)
    plan_ms, filter_ms, xs = [], [], []
    start = time.perf_counter()
    for _ in range(steps):
        t1 = time.perf_counter()
        action = agent.act()
        t2 = time.perf_counter()
        obs, _, _, _, info = env.step(action)
        t3 = time.perf_counter()
        agent.observe(obs)
        t4 = time.perf_counter()
        plan_ms.append(1e3 * (t2 - t1))
        filter_ms.append(1e3 * (t4 - t3))
        xs.append(float(info["state"][0]))
    wall = time.perf_counter() - start
    x = np.array(xs)

    def first(threshold: float) -> int | None:
        hit = np.nonzero(x >= threshold)[0]
        return int(hit[0]) + 1 if hit.size else None

    return {
        "episode_s": round(wall, 3),
        "plan_ms_per_step": round(float(np.median(plan_ms)), 3),
        "filter_ms_per_step": round(float(np.median(filter_ms)), 3),
        "build_s": round(build_s, 3),
        "first_step_at": {"0.4": first(0.4), "0.5": first(0.5)},
        "evaluations": agent.evaluations,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_json_flags(parser, "the results")
    parser.add_argument("--steps", type=int, default=100)
    args = parser.parse_args()
    # compile numba kernels once, outside the timings
    warm = mountain_car_agent("spiking", horizon=2, seed=0)
    warm.reset()
    warm.act()
    results = {
        f"{kind}_T{horizon}": run(kind, horizon, args.steps)
        for kind in ("reference", "spiking")
        for horizon in (20, 50)
    }
    results["goal"] = {"reference_T20_episode_s_max": 2.0, "spiking_T20_episode_s_max": 30.0}
    emit_json(args, results)


if __name__ == "__main__":
    main()
