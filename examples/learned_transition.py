# %% [markdown]
# # A transition learned from interaction, and the agent that plans with it
#
#     python examples/learned_transition.py [--transitions 2000] [--form direct] [--steps 40]
#         [--out-dir figures]
#
# Nobody writes `g` here: random-policy transitions of the Mountain Car are recorded, the NEF
# populations of the paper's structure (a term of `x`, of `v` and of `u`) are fitted to them by
# least squares (`rxspike.learning`, see docs/learning.md), and the paper's agent plans with the
# result. As a script it writes `learned_dv.png` (the learned velocity increment against the
# true one), `learned_coverage.png` (where the data fall in each population's box) and
# `learned_episode.png` (the agent's positions); as a notebook
# (`jupytext --to notebook examples/learned_transition.py`) it draws them inline, and the
# environment variable `RXSPIKE_EXAMPLE_ARGS` holds the options (e.g. `--transitions 500
# --steps 5`). Needs matplotlib (`pip install rxspike[plot]`).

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

from rxspike.learning import coverage_report, plot_coverage, record_and_learn
from rxspike.mountain_car import ENV_ID, mountain_car_agent, run_mountain_car
from rxspike.mountain_car.physics import transition

NOTEBOOK = "ipykernel" in sys.modules  # run as a notebook: show the figures, write no files

# %%
parser = argparse.ArgumentParser(description="Learn the Mountain Car's transition, then plan.")
parser.add_argument("--transitions", type=int, default=2000, help="transitions to record")
parser.add_argument("--form", choices=("direct", "network"), default="direct",
                    help="spiking form of the learned function")
parser.add_argument("--seed", type=int, default=0, help="seed of the data and the populations")
parser.add_argument("--steps", type=int, default=40, help="episode length of the agent")
parser.add_argument("--out-dir", type=Path, default=Path("."))
args = parser.parse_args(
    shlex.split(os.environ.get("RXSPIKE_EXAMPLE_ARGS", "")) if NOTEBOOK else None
)
if not NOTEBOOK:
    args.out_dir.mkdir(parents=True, exist_ok=True)


def output(fig: Figure, name: str) -> None:
    """Show ``fig`` inline (notebook) or save it as ``out-dir/NAME`` (script)."""
    if NOTEBOOK:
        from IPython.display import Image, display

        buffer = io.BytesIO()
        fig.savefig(buffer, format="png", dpi=90)
        display(Image(buffer.getvalue()))
    else:
        fig.savefig(args.out_dir / name, dpi=120)
        print(f"wrote {args.out_dir / name}")


# %% [markdown]
# ## Record and fit
#
# The Mountain Car's learning profile explores with random controls held for a few steps, from
# random initial states; a fifth of the transitions is kept aside for the one-step error and the
# transition noise `Q`.

# %%
model, data = record_and_learn(ENV_ID, args.transitions, args.seed, form=args.form)
print(f"{len(data.states)} transitions; held-out one-step RMSE (x, v): {model.held_out_rmse}")
print("Q:", np.array2string(model.noise, precision=3))
print(coverage_report(model.function, data.inputs).summary())

# %% [markdown]
# ## What was learned
#
# The velocity increment `dv = v' - v` over the position, at rest, for three controls: the
# learned function (solid) against the true physics (dashed), which the fit never called.

# %%
xs = np.linspace(-1.2, 0.6, 91)
fig = Figure(figsize=(6, 3.5), constrained_layout=True)
ax = fig.subplots()
for u, color in [(-1.0, "tab:blue"), (0.0, "tab:gray"), (1.0, "tab:red")]:
    points = np.column_stack([xs, np.zeros_like(xs), np.full_like(xs, u)])
    learned = model.function.evaluate(points).values[:, 1]
    true = transition(points[:, :2], points[:, 2:])[:, 1]
    ax.plot(xs, learned, color=color, label=f"learned, u = {u:+.0f}")
    ax.plot(xs, true, color=color, linestyle="--")
ax.set_xlabel("position x (v = 0)")
ax.set_ylabel("dv per step")
ax.legend(loc="lower left", fontsize="small")
output(fig, "learned_dv.png")

# %% [markdown]
# Where the data are, per population (inputs beyond a box are clipped to it):

# %%
coverage_path = (Path(tempfile.mkdtemp()) if NOTEBOOK else args.out_dir) / "learned_coverage.png"
plot_coverage(model.function, data.inputs, coverage_path)
if NOTEBOOK:
    from IPython.display import Image, display

    display(Image(filename=str(coverage_path)))
else:
    print(f"wrote {coverage_path}")

# %% [markdown]
# ## Plan with it
#
# The paper's agent (horizon 20, goal 0.5) with the learned `g` in place of the built one.

# %%
agent = mountain_car_agent("spiking", horizon=20, goal=0.5, transition=model.function)
result = run_mountain_car(agent, args.steps, goal=0.5, progress=False, seed=0)
f = result.fields
print(
    f"first x>=0.4 at {f['first_step_at']['0.4']}, x>=0.5 at {f['first_step_at']['0.5']}, "
    f"x in [{f['min_position']:.3f}, {f['max_position']:.3f}], final x {f['final_position']:.3f}"
)
fig = Figure(figsize=(6, 3.5), constrained_layout=True)
ax = fig.subplots()
ax.plot(np.arange(1, result.steps + 1), result.series["positions"], color="tab:orange",
        label="position x")
ax.axhline(0.5, color="tab:green", linestyle="--", label="goal 0.5")
ax.set_xlabel("step")
ax.set_ylabel("position")
ax.set_title("the agent with the learned transition")
ax.legend(loc="lower right")
output(fig, "learned_episode.png")
