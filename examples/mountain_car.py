"""Reproduce the paper's figures: Fig. 3 (reference vs spiking agent) and Fig. 1 right (naive).

    python examples/mountain_car.py [--out-dir figures] [--goal 0.5] [--horizon 20]

Writes ``fig3_reference_vs_spiking.png`` (position with the goal line, engine force per step,
for the reference and the spiking controller) and ``fig1_naive.png`` (full throttle never
reaches the goal). Needs matplotlib (``pip install rxspike[plot]``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from rxspike.agent import EpisodeResult
from rxspike.mountain_car import mountain_car_agent, run_mountain_car
from rxspike.mountain_car.experiment import NaiveController


def episode(controller, goal: float, steps: int) -> EpisodeResult:
    """One noiseless episode (the environment's seed only matters with observation noise)."""
    return run_mountain_car(controller, steps, goal=goal, progress=False, seed=0)


def figure3(results: dict[str, EpisodeResult], goal: float, path: Path) -> None:
    fig = Figure(figsize=(10, 5), constrained_layout=True)
    axes = fig.subplots(2, len(results), sharex=True, squeeze=False)
    for col, (title, r) in enumerate(results.items()):
        steps = np.arange(1, r.steps + 1)
        ax_x, ax_f = axes[0, col], axes[1, col]
        ax_x.plot(steps, r.series["positions"], color="tab:orange", label="position x")
        ax_x.axhline(goal, color="tab:green", linestyle="--", label=f"goal {goal}")
        ax_x.set_title(title)
        ax_x.set_ylabel("position")
        ax_x.legend(loc="lower right")
        ax_f.step(steps, r.series["forces"], where="mid", color="tab:blue")
        ax_f.set_ylabel("engine force F_a")
        ax_f.set_xlabel("step")
    fig.savefig(path, dpi=120)


def figure1(result: EpisodeResult, goal: float, path: Path) -> None:
    fig = Figure(figsize=(5, 3.5), constrained_layout=True)
    ax = fig.subplots()
    ax.plot(np.arange(1, result.steps + 1), result.series["positions"], color="tab:orange")
    ax.axhline(goal, color="tab:green", linestyle="--", label=f"goal {goal}")
    ax.set_title("naive policy: full throttle to the right")
    ax.set_xlabel("step")
    ax.set_ylabel("position")
    ax.legend(loc="lower right")
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out-dir", type=Path, default=Path("."))
    parser.add_argument("--goal", type=float, default=0.5)
    parser.add_argument("--horizon", type=int, default=20)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0, help="build seed of the spiking network")
    args = parser.parse_args()
    args.out_dir.mkdir(parents=True, exist_ok=True)
    results = {
        "reference active inference": episode(
            mountain_car_agent("reference", horizon=args.horizon, goal=args.goal),
            args.goal,
            args.steps,
        ),
        "spiking (NEF) transition": episode(
            mountain_car_agent("spiking", horizon=args.horizon, goal=args.goal, seed=args.seed),
            args.goal,
            args.steps,
        ),
    }
    naive = episode(NaiveController(), args.goal, args.steps)
    figure3(results, args.goal, args.out_dir / "fig3_reference_vs_spiking.png")
    figure1(naive, args.goal, args.out_dir / "fig1_naive.png")
    for title, r in [*results.items(), ("naive", naive)]:
        f = r.fields
        print(
            f"{title}: first x>=0.4 at {f['first_step_at']['0.4']}, x>=0.5 at "
            f"{f['first_step_at']['0.5']}, x in [{f['min_position']:.3f}, "
            f"{f['max_position']:.3f}], final x {f['final_position']:.3f}"
        )
    print(f"figures written to {args.out_dir.resolve()}")


if __name__ == "__main__":
    main()
