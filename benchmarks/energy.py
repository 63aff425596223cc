"""The accuracy-energy curve of the spiking Mountain Car transition.

Sweeps the neurons per population (the paper's sizes 300/300/100/100, Q 100, times a factor
from 1/32 to 2, at least 4 neurons each)
and the maximum firing rates of the populations, all with ``tau_ref = 0`` (the functions NIR
represents exactly). For each point and each of the build seeds 0..4 it measures:

* the held-out RMSE of dv (a 17 x 5 x 9 grid over the boxes, none of it the fit's evaluation
  points) against the analytic transition, over dv's span (0.396);
* a ``--steps``-step episode of the agent planning with that function (default 30): whether it
  reaches x >= 0.5, and its operation counts per message;
* the estimated energy per message on Loihi (``rxspike.neuromorphic.energy_estimate``, chip
  step 0.1 ms) with its parts, beside the analytic transition at the same sigma points (fp32
  multiply-adds) and rxspike's measured CPU time per message (this run).

Prints one JSON object (``points``: one entry per size and rate, means over the seeds;
``seeds_reaching_goal`` of 5); ``--plot PATH`` draws the curve (RMSE against energy per
message, one marker per point, hollow where fewer than 5 seeds reach the goal). Every energy
is an estimate (memory traffic, static power and the host are left out).

    python benchmarks/energy.py --json --plot docs/img/energy_curve.png
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from rxspike._args import add_json_flags, emit_json
from rxspike.mountain_car import mountain_car_agent, mountain_car_spec
from rxspike.mountain_car.experiment import run_mountain_car
from rxspike.mountain_car.physics import transition
from rxspike.neuromorphic.energy import DEFAULT_CHIP_DT, analytic_flops, energy_estimate
from rxspike.spiking import build_spiking_function
from rxspike.spiking.counts import OperationCounts

DV_SPAN = 0.396
BASE = {"n_gravity": 300, "n_friction": 100, "n_engine": 100, "n_output": 100}


def grid() -> tuple[np.ndarray, np.ndarray]:
    """The held-out grid over the boxes, 17 x 5 x 9: states `(765, 2)` and controls `(765, 1)`."""
    x, v, u = np.meshgrid(np.linspace(-2, 1.2, 17), np.linspace(-0.4, 0.4, 5),
                          np.linspace(-3, 3, 9), indexing="ij")
    return np.column_stack([x.ravel(), v.ravel()]), u.ravel()[:, None]


def _build(scale: float, rates: tuple[float, float], seed: int):
    sizes = {k: max(round(v * scale), 4) for k, v in BASE.items()}
    spec = replace(mountain_car_spec(tau_ref=0.0, **sizes), max_rates=rates)
    return build_spiking_function(spec, seed)


def point(scale: float, rates: tuple[float, float], seeds: int, steps: int) -> dict:
    s, u = grid()
    rmse, reached, counts = [], 0, OperationCounts()
    for seed in range(seeds):
        g = _build(scale, rates, seed)
        dv = (g(s, u) - transition(s, u))[:, 1]
        rmse.append(float(np.sqrt(np.mean(dv**2)) / DV_SPAN))
        result = run_mountain_car(mountain_car_agent("spiking", transition=g), steps,
                                  progress=False)
        reached += result.fields["first_step_at"]["0.5"] is not None
        counts = counts + OperationCounts(**result.fields["operations"]["episode"])
    per = counts.evaluations
    loihi = energy_estimate(counts, "loihi", chip_dt=DEFAULT_CHIP_DT, per=per)
    return {
        "scale": scale,
        "neurons": g.n_neurons,
        "max_rates": list(rates),
        "rmse_over_span": float(f"{np.mean(rmse):.4e}"),
        "rmse_over_span_seeds": [float(f"{r:.3e}") for r in rmse],
        "seeds_reaching_goal": reached,
        "energy_per_message_uj": float(f"{loihi['total_j'] * 1e6:.4g}"),
        "parts_uj": {k[:-2]: float(f"{v * 1e6:.4g}") for k, v in loihi.items()
                     if k.endswith("_j") and k != "total_j"},
        "spikes_per_message": round((counts.input_spikes + counts.output_spikes) / per, 1),
        "synaptic_events_per_message": round(counts.synaptic_events / per, 1),
        "cpu_ms_per_message": round(1e3 * counts.cpu_s / per, 3),
        "analytic_nj_per_message": float(
            f"{analytic_flops(counts.points)['energy_j'] / per * 1e9:.4g}"),
    }


def plot(points: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    rates = sorted({tuple(p["max_rates"]) for p in points})
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for rate, colour in zip(rates, colours, strict=False):
        row = sorted((p for p in points if tuple(p["max_rates"]) == rate),
                     key=lambda p: p["energy_per_message_uj"])
        e = [p["energy_per_message_uj"] for p in row]
        r = [100 * p["rmse_over_span"] for p in row]
        ax.plot(e, r, "-", color=colour, label=f"max rates {rate[0]:g}-{rate[1]:g} Hz")
        for p, x, y in zip(row, e, r, strict=True):
            full = p["seeds_reaching_goal"] == 5
            ax.plot(x, y, "o", color=colour, mfc=colour if full else "white")
            ax.annotate(f"{p['neurons']} ({p['seeds_reaching_goal']}/5)", (x, y), fontsize=7,
                        xytext=(3, 3), textcoords="offset points")
    ax.set_xscale("log")
    ax.set_yscale("log")
    from matplotlib.ticker import FuncFormatter, NullFormatter

    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        axis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("estimated energy per message on Loihi (uJ, chip step 0.1 ms)")
    ax.set_ylabel("held-out RMSE of dv (% of span)")
    ax.set_title("Accuracy against energy (hollow: not every seed reaches x >= 0.5)", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scales", default="0.03125,0.0625,0.125,0.25,0.5,1,2",
                        help="population size factors (default: 0.03125,0.0625,0.125,0.25,"
                             "0.5,1,2)")
    parser.add_argument("--rates", default="50-100,100-200,200-400",
                        help="max-rate ranges in Hz (default: 50-100,100-200,200-400)")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--plot", default=None, metavar="PATH")
    add_json_flags(parser, "the curve")
    args = parser.parse_args()
    scales = [float(v) for v in args.scales.split(",")]
    rates = [tuple(float(v) for v in r.split("-")) for r in args.rates.split(",")]
    start = time.perf_counter()
    points = [point(sc, rt, args.seeds, args.steps) for rt in rates for sc in scales]
    record = {
        "chip": "loihi",
        "chip_dt_s": DEFAULT_CHIP_DT,
        "estimate": "per-operation energies x counts; memory traffic, static power and the "
                    "host are left out",
        "seeds": args.seeds,
        "steps": args.steps,
        "points": points,
        "wall_s": round(time.perf_counter() - start, 1),
    }
    if args.plot:
        plot(points, args.plot)
    emit_json(args, record)


if __name__ == "__main__":
    main()
