"""The ``rxspike learn`` subcommand: record transitions of an environment, fit, save."""

from __future__ import annotations

import argparse

import numpy as np

from rxspike._args import add_json_flags, emit_json, non_negative_int, output_path, plot_path
from rxspike.errors import BuildError, CommandError

__all__ = ["add_learn", "cmd_learn", "learn_summary"]


def add_learn(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Declare ``rxspike learn``."""
    p = sub.add_parser(
        "learn",
        help="learn a spiking transition from an environment's transitions",
        description="Record transitions of a gymnasium environment (observation = state, Box "
        "actions) with random exploration, fit the decoders of spiking populations to them "
        "and save the learned transition (.npz); print its held-out one-step error.",
    )
    p.add_argument("--env", required=True, help="gymnasium id (registered by its package)")
    p.add_argument(
        "--transitions", type=non_negative_int, default=5000, help="transitions (default 5000)"
    )
    p.add_argument("--seed", type=non_negative_int, default=0, help="seed (default 0)")
    p.add_argument(
        "--out", type=output_path, required=True, help="where to save the learned transition (.npz)"
    )
    kind = p.add_mutually_exclusive_group()
    kind.add_argument(
        "--structured",
        dest="structured",
        action="store_const",
        const=True,
        help="fit the environment's registered structure (default when it has one)",
    )
    kind.add_argument(
        "--unstructured",
        dest="structured",
        action="store_const",
        const=False,
        help="one population over all inputs per state component",
    )
    p.add_argument(
        "--neurons",
        type=non_negative_int,
        default=500,
        help="neurons per population of the unstructured form (default 500)",
    )
    p.add_argument(
        "--form", choices=("network", "direct"), default="network", help="default: network"
    )
    p.add_argument(
        "--held-out", type=float, default=0.2, help="fraction kept for the error (default 0.2)"
    )
    p.add_argument(
        "--reg",
        type=float,
        default=0.1,
        help="ridge of the decoder solve, times the largest rate (default: nengo's 0.1)",
    )
    p.add_argument(
        "--data-out", type=output_path, default=None, help="also save the transitions here (.npz)"
    )
    p.add_argument(
        "--coverage-plot",
        type=plot_path,
        default=None,
        metavar="PATH",
        help="save a figure of the data in each population's domain (needs matplotlib)",
    )
    add_json_flags(p, "the summary")
    return p


def learn_summary(learned: object, coverage: object) -> dict:
    """The JSON summary: the learned transition's meta, held-out RMSE, Q and coverage."""
    return {
        **learned.meta,
        "held_out_rmse": learned.held_out_rmse.tolist(),
        "noise": learned.noise.tolist(),
        "coverage": coverage.to_dict(),
    }


def cmd_learn(args: argparse.Namespace) -> int:
    """Run ``rxspike learn``."""
    from gymnasium.error import Error as GymError

    from rxspike.learning import (
        coverage_report,
        plot_coverage,
        record_and_learn,
        save_learned,
        save_transitions,
    )

    if args.transitions < 10:
        raise CommandError(f"--transitions must be >= 10, got {args.transitions}")
    if not 0.0 < args.held_out < 1.0:
        raise CommandError(f"--held-out must be in (0, 1), got {args.held_out}")
    if args.neurons < 1:
        raise CommandError("--neurons must be >= 1")
    if not (np.isfinite(args.reg) and args.reg > 0):
        raise CommandError(f"--reg must be finite and > 0, got {args.reg}")
    try:
        learned, data = record_and_learn(
            args.env,
            args.transitions,
            args.seed,
            structured=args.structured,
            form=args.form,
            n_neurons=args.neurons,
            held_out=args.held_out,
            reg=args.reg,
        )
    except ValueError as exc:
        raise CommandError(str(exc)) from exc
    except BuildError as exc:
        raise CommandError(f"fit failed: {exc}") from exc
    except GymError as exc:
        raise CommandError(f"environment {args.env!r}: {exc}") from exc
    coverage = coverage_report(learned.function, data.inputs)
    summary = learn_summary(learned, coverage)
    try:
        save_learned(learned, args.out)
        if args.data_out is not None:
            save_transitions(data, args.data_out)
        if args.coverage_plot is not None:
            plot_coverage(learned.function, data.inputs, args.coverage_plot)
    except (ImportError, OSError, ValueError) as exc:
        raise CommandError(str(exc)) from exc
    rmse = ", ".join(f"{v:.3g}" for v in learned.held_out_rmse)
    text = (
        f"{learned.meta['kind']} {learned.meta['form']}-form transition of {args.env}: "
        f"{learned.meta['neurons']} neurons, {learned.meta['n_train']} transitions fitted in "
        f"{learned.meta['fit_s']:.2f} s\n"
        f"  held-out one-step RMSE per state component ({learned.meta['n_held_out']} "
        f"transitions): {rmse}\n"
        f"  Q diagonal: {', '.join(f'{v:.3g}' for v in np.diag(learned.noise))}\n"
        f"  saved to {args.out}\n"
        f"coverage of the populations' input domains:\n{coverage.summary()}"
    )
    emit_json(args, summary, text)
    return 0
