"""Learning the Mountain Car transition from random-policy transitions: a learning curve.

For each number of training transitions (default 500, 1000, 2000, 5000, 20000; recorded with
the Mountain Car's learning profile, seed 0) and both forms (structured: the paper's term
structure without functions; unstructured: one 3-d population per state component), the
decoders are fitted (timed: population build plus the joint solve) and measured on one fixed
held-out set (1000 transitions, another seed):

- ``spiking``: one-step RMSE of the learned spiking function (network form: term populations ->
  output population, weights from the fitted decoders), per state component;
- ``rate_ridge``: the same decoders read out from steady-state rates (no spikes);
- ``rate_ols``: an ordinary least-squares fit of the same tuning-curve features (rates at the
  training inputs, no ridge, no spikes), read out from rates: the NEF rate model. The features
  are collinear (the terms' constants are not identifiable; condition number about 1e21), so
  singular values below 1e-6 of the largest are dropped (``lstsq(rcond=1e-6)``; without that
  cut the held-out error of the structured fit is 3.3, not 7e-4);
- ``agent``: the paper's agent (T = 20, mean rule, 100 steps) planning with the learned
  function: first steps at x >= 0.4 / 0.5 and success (0.5 reached).

References on the same held-out set: the analytic g (the noise floor: 0 for the exact
observations used here), the spiking network built from the analytic g, and the reference
agent's first steps. A second table records, for the unstructured form, which population
sizes and numbers of transitions reach 0.5.

Progress (one JSON row per fit) goes to stderr.

Usage: python benchmarks/learn.py [--json | --json-out FILE] [--quick] [--agent-form F]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import gymnasium as gym
import numpy as np

import rxspike.mountain_car as mc
from rxspike._args import add_json_flags, emit_json
from rxspike.approx import batched
from rxspike.learning import (
    activity_matrix,
    data_box,
    fit_spiking_function,
    profile_for,
    rate_values,
    record_transitions,
    sum_space_targets,
    unstructured_spec,
)
from rxspike.mountain_car.experiment import run_mountain_car

SIZES = (500, 1000, 2000, 5000, 20000)
QUICK_SIZES = (500, 2000, 5000)
HELD_OUT = 1000
UNSTRUCTURED_NEURONS = 500
OLS_RCOND = 1e-6


def record(n: int, seed: int):
    profile = profile_for(mc.ENV_ID)
    env = gym.make(mc.ENV_ID)
    return record_transitions(
        env,
        n,
        seed,
        profile.policy(),
        episode_steps=profile.episode_steps,
        reset_options=profile.reset_options,
    )


def rmse(residual: np.ndarray) -> list[float]:
    return np.sqrt(np.mean(residual**2, axis=0)).tolist()


def fit(data, kind: str, seed: int, n_neurons: int = UNSTRUCTURED_NEURONS):
    if kind == "structured":
        spec, outputs = mc.mountain_car_structure(), None
    else:
        spec = unstructured_spec(*data_box(data), 2, n_neurons=n_neurons)
        outputs = [(0,), (1,)]
    t0 = time.perf_counter()
    sf = fit_spiking_function(
        spec, data.inputs, data.next_states, seed, form="network", term_outputs=outputs
    )
    return sf, outputs, time.perf_counter() - t0


def ols_rate_rmse(sf, outputs, train, test) -> list[float]:
    """Least squares without ridge on the same features (rates at the routed inputs), singular
    values below ``OLS_RCOND`` of the largest dropped."""
    a, columns = activity_matrix(sf, train.inputs)
    a_test, _ = activity_matrix(sf, test.inputs)
    z = sum_space_targets(sf, train.inputs, train.next_states)
    allowed = [tuple(range(sf.dim_sum))] * len(sf.pieces) if outputs is None else outputs
    piece_term = [t for t, ps in enumerate(sf.pieces) for _ in ps]
    z_test = np.zeros((test.inputs.shape[0], sf.dim_sum))
    for j in range(sf.dim_sum):
        use = [c for c, t in zip(columns, piece_term, strict=True) if j in allowed[t]]
        idx = np.concatenate([np.arange(c.start, c.stop) for c in use])
        d = np.linalg.lstsq(a[:, idx], z[:, j], rcond=OLS_RCOND)[0]
        z_test[:, j] = a_test[:, idx] @ d
    pred = test.inputs @ sf.linear.T + z_test @ sf.combine.T + sf.offset
    return rmse(test.next_states - pred)


def episode(g, steps: int = 100) -> dict:
    agent = mc.mountain_car_agent("reference", transition=g)
    t0 = time.perf_counter()
    first = run_mountain_car(agent, steps, progress=False).fields["first_step_at"]
    return {
        "first_step_at": first,
        "success": first["0.5"] is not None,
        "wall_s": time.perf_counter() - t0,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_json_flags(parser, "the learning curve")
    parser.add_argument("--quick", action="store_true", help=f"sizes {QUICK_SIZES}, no sweep")
    parser.add_argument("--agent-form", choices=("network", "direct"), default="network")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    sizes = QUICK_SIZES if args.quick else SIZES
    test = record(HELD_OUT, 10_000 + args.seed)
    built = mc.build_mountain_car(args.seed, form="network")
    analytic = batched(mc.physics.transition)
    out: dict = {
        "env": mc.ENV_ID,
        "held_out": HELD_OUT,
        "agent_form": args.agent_form,
        "references": {
            "analytic_rmse": rmse(test.next_states - analytic(test.states, test.controls)),
            "built_spiking_rmse": rmse(test.next_states - built.evaluate(test.inputs).values),
            "built_rate_rmse": rmse(test.next_states - rate_values(built, test.inputs)),
            "reference_agent": episode(analytic),
        },
        "curve": [],
    }
    for n in sizes:
        train = record(n, args.seed)
        for kind in ("structured", "unstructured"):
            sf, outputs, fit_s = fit(train, kind, args.seed)
            t0 = time.perf_counter()
            spiking = rmse(test.next_states - sf.evaluate(test.inputs).values)
            eval_s = time.perf_counter() - t0
            row = {
                "transitions": n,
                "form": kind,
                "neurons": sf.n_neurons,
                "fit_s": fit_s,
                "held_out_eval_s": eval_s,
                "spiking_rmse": spiking,
                "rate_ridge_rmse": rmse(test.next_states - rate_values(sf, test.inputs)),
                "rate_ols_rmse": ols_rate_rmse(sf, outputs, train, test),
                "agent": episode(sf.with_form(args.agent_form)),
            }
            out["curve"].append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
    if not args.quick:
        sweep = []
        for n in (500, 2000, 5000):
            train = record(n, args.seed)
            for neurons in (50, 100, 250):
                sf, _, fit_s = fit(train, "unstructured", args.seed, neurons)
                row = {
                    "transitions": n,
                    "neurons_per_population": neurons,
                    "spiking_rmse": rmse(test.next_states - sf.evaluate(test.inputs).values),
                    "agent": episode(sf.with_form(args.agent_form)),
                }
                sweep.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)
        out["unstructured_sweep"] = sweep
    emit_json(args, out, json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
