"""The ``rxspike learn`` subcommand: record transitions of an environment, fit, save."""

from __future__ import annotations

import argparse
import contextlib
import os
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from rxspike._args import (
    add_json_flags,
    emit_json,
    non_negative_int,
    output_path,
    plot_path,
    positive_int,
    write_json,
)
from rxspike._progress import AUTO, Lines, wants_lines
from rxspike.errors import BuildError, CommandError

if TYPE_CHECKING:
    from rxspike.learning.coverage import CoverageReport
    from rxspike.learning.fit import LearnedTransition

__all__ = ["add_learn", "cmd_learn", "learn_summary"]


def add_learn(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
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
        type=positive_int,
        default=None,
        help="neurons per population of the unstructured form (one population per state "
        "component; default 500)",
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


def _populations(sf: Any) -> dict[str, int]:
    """Neurons of each population of the spiking function ``sf`` (``term[piece]``, then
    ``output`` for the network form's output population)."""
    sizes = {
        f"{name}[{i}]": piece.ensemble.n_neurons
        for name, pieces in zip(sf.term_names, sf.pieces, strict=True)
        for i, piece in enumerate(pieces)
    }
    if sf.form == "network" and sf.output is not None:
        sizes["output"] = sf.output.n_neurons
    return sizes


def _population_text(sizes: dict[str, int]) -> str:
    """``2 populations of 200 neurons + output 100`` or ``gravity[0] 300, ..., output 100``."""
    inner = {k: v for k, v in sizes.items() if k != "output"}
    out = f" + output {sizes['output']}" if "output" in sizes else ""
    if len(set(inner.values())) == 1:
        (n,) = set(inner.values())
        many = "population" if len(inner) == 1 else "populations"
        text = f"{len(inner)} {many} of {n} neurons"
    else:
        text = ", ".join(f"{k} {v}" for k, v in inner.items())
    return f"{text}{out} ({sum(sizes.values())} neurons)"


def learn_summary(learned: LearnedTransition, coverage: CoverageReport) -> dict[str, Any]:
    """The JSON summary: the learned transition's meta (``neurons``: all of them),
    ``populations`` (neurons per population), held-out RMSE, Q and coverage."""
    return {
        **learned.meta,
        "populations": _populations(learned.function),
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
        profile_for,
        record_and_learn,
        save_learned,
        save_transitions,
    )

    if args.transitions < 10:
        raise CommandError(f"--transitions must be >= 10, got {args.transitions}")
    if not 0.0 < args.held_out < 1.0:
        raise CommandError(f"--held-out must be in (0, 1), got {args.held_out}")
    if args.neurons is not None and args.structured is not False:
        # the structured form's populations have the sizes its profile gives them
        if args.structured or profile_for(args.env).structure is not None:
            raise CommandError(
                "--neurons applies to the unstructured form (add --unstructured); the "
                "structured form's populations have the sizes its structure gives them"
            )
    if not (np.isfinite(args.reg) and args.reg > 0):
        raise CommandError(f"--reg must be finite and > 0, got {args.reg}")
    _check_distinct(args)
    try:
        learned, data = record_and_learn(
            args.env,
            args.transitions,
            args.seed,
            structured=args.structured,
            form=args.form,
            n_neurons=500 if args.neurons is None else args.neurons,
            held_out=args.held_out,
            reg=args.reg,
            report=_phase_lines(),
        )
    except ValueError as exc:
        raise CommandError(str(exc)) from exc
    except BuildError as exc:
        raise CommandError(f"fit failed: {exc}") from exc
    except GymError as exc:
        raise CommandError(f"environment {args.env!r}: {exc}") from exc
    coverage = coverage_report(learned.function, data.inputs)
    summary = learn_summary(learned, coverage)
    writes: list[tuple[str, Callable[[str], object]]] = [
        (args.out, lambda path: save_learned(learned, path))
    ]
    if args.data_out is not None:
        writes.append((args.data_out, lambda path: save_transitions(data, path)))
    if args.coverage_plot is not None:
        writes.append(
            (args.coverage_plot, lambda path: plot_coverage(learned.function, data.inputs, path))
        )
    if args.json_out is not None:
        writes.append((args.json_out, lambda path: write_json(path, summary)))
    _write_all(writes)
    rmse = ", ".join(f"{v:.3g}" for v in learned.held_out_rmse)
    text = (
        f"{learned.meta['kind']} {learned.meta['form']}-form transition of {args.env}: "
        f"{_population_text(summary['populations'])}, {learned.meta['n_train']} transitions "
        f"fitted in "
        f"{learned.meta['fit_s']:.2f} s\n"
        f"  held-out one-step RMSE per state component ({learned.meta['n_held_out']} "
        f"transitions): {rmse}\n"
        f"  Q diagonal: {', '.join(f'{v:.3g}' for v in np.diag(learned.noise))}\n"
        f"  saved to {args.out}\n"
        f"coverage of the populations' input domains:\n{coverage.summary()}"
    )
    emit_json(argparse.Namespace(json_out=None, json=args.json), summary, text)  # written
    return 0


def _phase_lines() -> Callable[[str], None] | None:
    """Without a terminal, a line on stderr as each phase starts (with the time so far)."""
    return Lines("learn", interval=0.0).update if wants_lines(AUTO) else None


def _check_distinct(args: argparse.Namespace) -> None:
    """Every output flag names its own file (one would overwrite the other)."""
    seen: dict[str, str] = {}
    for flag in ("--out", "--data-out", "--coverage-plot", "--json-out"):
        path = getattr(args, flag.lstrip("-").replace("-", "_"))
        if path is None:
            continue
        key = os.path.realpath(path)
        if key in seen:
            raise CommandError(f"{flag} and {seen[key]} name the same file {path!r}")
        seen[key] = flag


def _write_all(writes: list[tuple[str, Callable[[str], object]]]) -> None:
    """Write every output (each atomically) or none: when one fails, the files this call
    wrote already are removed again (a file they replaced is not restored)."""
    done: list[str] = []
    try:
        for path, write in writes:
            write(path)
            done.append(path)
    except (ImportError, OSError, ValueError) as exc:
        for path in done:
            with contextlib.suppress(OSError):
                os.unlink(path)
        raise CommandError(str(exc)) from exc
