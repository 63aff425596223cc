"""Norse in the loop: agreement with rxspike's event-driven simulator, and an agent episode.

Prints one JSON object:

* ``agreement``: for each Norse time step ``dt`` (s), the RMSE and the largest difference of
  each output of the Mountain Car transition (x', v') against rxspike's event-driven result at
  the same points (``--points``, default 238, drawn over the populations' boxes, seed 0; the
  function is the paper's P -> Q network built with ``tau_ref = 0``, seed 0), the RMSE over the
  span of dv (0.396), the relative difference of the input (P) and output (Q) spike counts,
  and the wall time per 7-point evaluation beside rxspike's (measured in this run).
* ``episode`` (unless ``--no-episode``): a 30-step episode of the agent planning through Norse
  at ``--dt`` (default 1e-4 s), beside the reference agent (analytic g) and rxspike's own
  event-driven run of the same function: the first steps with x >= 0.4 and 0.5 and the wall
  time.

    python benchmarks/norse_loop.py --json
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rxspike._args import add_json_flags, emit_json
from rxspike.mountain_car import build_mountain_car, mountain_car_agent
from rxspike.mountain_car.experiment import run_mountain_car
from rxspike.neuromorphic.norse_sim import NorseFunction

DV_SPAN = 0.396
DTS = (1e-3, 5e-4, 2e-4, 1e-4, 5e-5)


def box_points(n: int, seed: int) -> np.ndarray:
    """``n`` points (x, v, u) drawn uniformly over the populations' boxes, ``(n, 3)``."""
    rng = np.random.default_rng(seed)
    return np.column_stack(
        [rng.uniform(-2.0, 1.2, n), rng.uniform(-0.4, 0.4, n), rng.uniform(-3.0, 3.0, n)]
    )


def agreement(g, points: np.ndarray, dts: tuple[float, ...]) -> dict:
    t0 = time.perf_counter()
    ref = [g.evaluate(points[i : i + 7]) for i in range(0, len(points), 7)]
    rx_s = (time.perf_counter() - t0) / len(ref)
    values = np.concatenate([r.values for r in ref])
    p_ref = sum(r.input_spikes for r in ref)
    q_ref = sum(r.output_spikes for r in ref)
    out = {"rxspike_s_per_evaluation": round(rx_s, 5), "points": len(points), "dt": {}}
    for dt in dts:
        nf = NorseFunction(g, dt)
        t0 = time.perf_counter()
        runs = [nf.evaluate(points[i : i + 7]) for i in range(0, len(points), 7)]
        norse_s = (time.perf_counter() - t0) / len(runs)
        diff = np.concatenate([r["values"] for r in runs]) - values
        rmse = np.sqrt(np.mean(diff**2, axis=0))
        out["dt"][f"{dt:g}"] = {
            "rmse": [float(f"{v:.3e}") for v in rmse],
            "max_abs": [float(f"{v:.3e}") for v in np.abs(diff).max(axis=0)],
            "rmse_over_dv_span": float(f"{rmse[1] / DV_SPAN:.3e}"),
            "input_spikes_rel": round(sum(r["input_spikes"] for r in runs) / p_ref - 1, 5),
            "output_spikes_rel": round(sum(r["output_spikes"] for r in runs) / q_ref - 1, 5),
            "norse_s_per_evaluation": round(norse_s, 4),
        }
    return out


def _episode(controller, steps: int) -> dict:
    r = run_mountain_car(controller, steps, progress=False)
    return {"first_step_at": r.fields["first_step_at"], "final_position": r.fields[
        "final_position"], "wall_s": round(r.wall_s, 2)}


def episode(g, dt: float, steps: int) -> dict:
    return {
        "steps": steps,
        "norse_dt": dt,
        "reference": _episode(mountain_car_agent("reference"), steps),
        "rxspike": _episode(mountain_car_agent("spiking", transition=g), steps),
        "norse": _episode(mountain_car_agent("spiking", transition=NorseFunction(g, dt)), steps),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dt", type=float, default=1e-4, help="Norse step of the episode")
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--points", type=int, default=238, help="agreement points")
    parser.add_argument("--no-episode", action="store_true")
    add_json_flags(parser, "the results")
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    g = build_mountain_car(seed=0, tau_ref=0.0)
    record = {"agreement": agreement(g, box_points(args.points, 0), DTS)}
    if not args.no_episode:
        record["episode"] = episode(g, args.dt, args.steps)
    emit_json(args, record)


if __name__ == "__main__":
    main()
