# %% [markdown]
# # The paper's Mountain Car experiment: Fig. 3 and Fig. 1 (right)
#
# As a script, it writes the figures:
#
#     python examples/mountain_car.py [--out-dir figures] [--goal 0.5] [--horizon 20]
#
# `fig3_reference_vs_spiking.png` shows the position with the goal line and the engine force per
# step, for the reference and the spiking controller, and `fig3_reference_vs_spiking.npz` the
# data it plots; `fig1_naive.png` shows that full throttle never reaches the goal. As a notebook
# (`jupytext --to notebook examples/mountain_car.py`) it draws them inline; the environment
# variable `RXSPIKE_EXAMPLE_ARGS` then holds the options (e.g. `--steps 30`). Needs matplotlib
# (`pip install rxspike[plot]`).

# %%
from __future__ import annotations

import argparse
import io
import os
import shlex
import sys
import tempfile
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from rxspike.agent import EpisodeResult
from rxspike.mountain_car import mountain_car_agent, run_mountain_car
from rxspike.mountain_car.experiment import NaiveController

NOTEBOOK = "ipykernel" in sys.modules  # run as a notebook: show the figures, write no files

# %% [markdown]
# ## Episodes
#
# One noiseless episode per controller; the environment's seed only matters with observation
# noise, the spiking network's build seed decides its encoders, gains and initial voltages.


# %%
def episode(controller, goal: float, steps: int) -> EpisodeResult:
    """One noiseless episode of ``steps`` steps towards ``goal``."""
    return run_mountain_car(controller, steps, goal=goal, progress=False, seed=0)


def reference_and_spiking(
    goal: float, horizon: int, steps: int, seed: int
) -> dict[str, EpisodeResult]:
    """The episodes of Fig. 3 by panel title: the reference agent (analytic transition) and
    the spiking agent (the NEF network built from ``seed``)."""
    return {
        "reference active inference": episode(
            mountain_car_agent("reference", horizon=horizon, goal=goal), goal, steps
        ),
        "spiking (NEF) transition": episode(
            mountain_car_agent("spiking", horizon=horizon, goal=goal, seed=seed), goal, steps
        ),
    }


# %% [markdown]
# ## Figures
#
# Figure 3 has one column per controller: the position (with the goal) and the engine force
# `F_a` per step. `plotted_data` reads back what a figure plots, line by line, so that a test
# can compare a fresh figure with the data of the published one rather than its pixels.


# %%
def figure3(results: dict[str, EpisodeResult], goal: float) -> Figure:
    """Position and engine force per step, one column per episode of ``results``."""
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
    return fig


def figure1(result: EpisodeResult, goal: float) -> Figure:
    """The naive policy's positions against the goal."""
    fig = Figure(figsize=(5, 3.5), constrained_layout=True)
    ax = fig.subplots()
    ax.plot(np.arange(1, result.steps + 1), result.series["positions"], color="tab:orange")
    ax.axhline(goal, color="tab:green", linestyle="--", label=f"goal {goal}")
    ax.set_title("naive policy: full throttle to the right")
    ax.set_xlabel("step")
    ax.set_ylabel("position")
    ax.legend(loc="lower right")
    return fig


def plotted_data(fig: Figure) -> dict[str, np.ndarray]:
    """Every line of ``fig`` as an ``(n, 2)`` array of its (x, y) data, keyed
    ``axes{i}.line{j}`` (axes and lines in drawing order)."""
    return {
        f"axes{i}.line{j}": np.asarray(line.get_xydata(), dtype=float)
        for i, ax in enumerate(fig.axes)
        for j, line in enumerate(ax.get_lines())
    }


def _atomic_write(path: Path, write) -> None:
    """``write(file)`` into a temporary file next to ``path``, then rename it to ``path``."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        os.chmod(tmp, 0o644)  # mkstemp makes it private
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def save(fig: Figure, path: Path) -> None:
    """``fig`` as a PNG at ``path`` (120 dpi), written atomically."""
    _atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=120))


def save_with_data(fig: Figure, path: Path) -> None:
    """``fig`` at ``path`` and its :func:`plotted_data` next to it (``.npz``, no pickle)."""
    _atomic_write(path.with_suffix(".npz"), lambda fh: np.savez(fh, **plotted_data(fig)))
    save(fig, path)


def show(fig: Figure) -> None:
    """Draw ``fig`` inline in the notebook."""
    from IPython.display import Image, display

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90)
    display(Image(buffer.getvalue()))


def arguments() -> argparse.Namespace:
    """The command line; in a notebook, ``RXSPIKE_EXAMPLE_ARGS``."""
    parser = argparse.ArgumentParser(description="Reproduce the paper's Fig. 3 and Fig. 1.")
    parser.add_argument("--out-dir", type=Path, default=Path("."))
    parser.add_argument("--goal", type=float, default=0.5)
    parser.add_argument("--horizon", type=int, default=20)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0, help="build seed of the spiking network")
    if NOTEBOOK:
        return parser.parse_args(shlex.split(os.environ.get("RXSPIKE_EXAMPLE_ARGS", "")))
    return parser.parse_args()


# %% [markdown]
# ## Run
#
# The reference and the spiking agent, then the naive policy (full throttle to the right).

# %%
if __name__ == "__main__":
    args = arguments()
    results = reference_and_spiking(args.goal, args.horizon, args.steps, args.seed)
    naive = episode(NaiveController(), args.goal, args.steps)
    for title, r in [*results.items(), ("naive", naive)]:
        f = r.fields
        print(
            f"{title}: first x>=0.4 at {f['first_step_at']['0.4']}, x>=0.5 at "
            f"{f['first_step_at']['0.5']}, x in [{f['min_position']:.3f}, "
            f"{f['max_position']:.3f}], final x {f['final_position']:.3f}"
        )

# %% [markdown]
# Both agents first drive left, away from the goal, to gather momentum, then climb, overshoot
# the goal and roll back (the posterior-mean action rule does not park the car).

# %%
if __name__ == "__main__":
    fig3 = figure3(results, args.goal)
    fig1 = figure1(naive, args.goal)
    if NOTEBOOK:
        show(fig3)
        show(fig1)
    else:
        args.out_dir.mkdir(parents=True, exist_ok=True)
        save_with_data(fig3, args.out_dir / "fig3_reference_vs_spiking.png")
        save(fig1, args.out_dir / "fig1_naive.png")
        print(f"figures written to {args.out_dir.resolve()}")
