"""Command-line interface ``rxspike`` (also ``python -m rxspike.cli``).

One function per subcommand: ``_add_<name>`` declares its arguments and ``_cmd_<name>`` runs it,
returning the exit status. New subcommands register themselves in :data:`_SUBCOMMANDS`.
"""

from __future__ import annotations

import argparse
import errno
import math
import os
import sys
from collections.abc import Callable, Sequence

from rxspike._args import (
    add_json_flags,
    emit_json,
    non_negative_float,
    non_negative_int,
    plot_path,
    positive_int,
)
from rxspike._version import __version__
from rxspike.errors import CommandError
from rxspike.mountain_car.demo import add_demo, add_trace, cmd_demo, cmd_trace

__all__ = ["build_parser", "main"]


def _add_mountain_car(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    from rxspike.mountain_car.experiment import ACTION_RULES, CONTROLLERS, NEAR_GOAL

    p = sub.add_parser(
        "mountain-car",
        help="run one Mountain Car parking episode",
        description="Run one episode of the paper's Mountain Car parking problem and print a "
        "summary (first steps reaching x >= 0.4 and 0.5, position range, final position, "
        f"steps within +-{NEAR_GOAL} of the goal after arrival, wall time).",
    )
    p.add_argument(
        "--controller", choices=CONTROLLERS, default="spiking", help="controller (default: spiking)"
    )
    p.add_argument(
        "--horizon",
        type=positive_int,
        default=None,
        help="planning horizon T in steps, for the spiking and reference controllers "
        "(default: 20)",
    )
    p.add_argument("--goal", type=float, default=0.5, help="goal position y* (default: 0.5)")
    p.add_argument("--steps", type=positive_int, default=100, help="episode length (default: 100)")
    p.add_argument(
        "--seed",
        type=non_negative_int,
        default=None,
        help="seed for the environment (observation noise) and the controller",
    )
    p.add_argument(
        "--obs-noise",
        type=non_negative_float,
        nargs="?",
        const=1e-4,
        default=None,
        metavar="VAR",
        help="observation noise variance; without a value the paper's 1e-4 "
        "(default: exact observations)",
    )
    p.add_argument(
        "--action-rule",
        choices=ACTION_RULES,
        default=None,
        help="action of the spiking and reference controllers: posterior mean of u (the "
        "paper: reaches and overshoots the goal), or the control whose engine force is the "
        "expected force (parks at the goal) (default: mean)",
    )
    add_json_flags(p, "the episode record")
    p.add_argument(
        "--plot",
        type=plot_path,
        metavar="PATH",
        default=None,
        help="save a position/engine-force figure here (needs matplotlib)",
    )
    p.add_argument("--no-progress", action="store_true", help="never draw the progress bar")
    return p


def _cmd_mountain_car(args: argparse.Namespace) -> int:
    from rxspike.mountain_car.experiment import (
        make_controller,
        plot_episode,
        run_mountain_car,
        summary,
    )

    if args.controller == "naive":
        for flag, value in (("--horizon", args.horizon), ("--action-rule", args.action_rule)):
            if value is not None:
                raise CommandError(f"{flag} applies to the spiking and reference controllers only")
    if not math.isfinite(args.goal):
        raise CommandError(f"--goal must be finite, got {args.goal}")
    controller = make_controller(
        args.controller,
        horizon=20 if args.horizon is None else args.horizon,
        goal=args.goal,
        action_rule="mean" if args.action_rule is None else args.action_rule,
        seed=args.seed,
    )
    result = run_mountain_car(
        controller,
        args.steps,
        goal=args.goal,
        obs_noise=args.obs_noise,
        seed=args.seed,
        progress=False if args.no_progress else None,
    )
    try:
        if args.plot is not None:
            plot_episode(result, args.plot)
    except (ImportError, OSError) as exc:
        raise CommandError(str(exc)) from exc
    emit_json(args, result.to_dict(), summary(result))
    return 0


_SUBCOMMANDS: dict[str, tuple[Callable, Callable[[argparse.Namespace], int]]] = {
    "mountain-car": (_add_mountain_car, _cmd_mountain_car),
    "demo": (add_demo, cmd_demo),
    "trace": (add_trace, cmd_trace),
}


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with all subcommands."""
    parser = argparse.ArgumentParser(
        prog="rxspike",
        description="Reactive Gaussian message passing with spiking nonlinear factors: "
        "experiments of the spike-based belief propagation paper.",
    )
    parser.add_argument("--version", action="version", version=f"rxspike {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (add, run) in _SUBCOMMANDS.items():
        sub_parser = add(sub)
        sub_parser.set_defaults(_run=run, _name=name)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``), run the subcommand, return the exit status.

    Expected failures (bad values, missing matplotlib, an unwritable output file) print
    ``rxspike <command>: error: ...`` to stderr and return 2; Ctrl-C prints
    ``rxspike <command>: interrupted`` and returns 130; a closed stdout (``| head``) ends
    quietly with 141 (128 + SIGPIPE). Errors during the episode itself propagate with their
    traceback.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "_run", None) is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        status = args._run(args)
        sys.stdout.flush()  # a closed pipe shows here, not at interpreter exit
        return status
    except CommandError as exc:
        print(f"rxspike {args._name}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return _interrupted(args._name)
    except BrokenPipeError:
        _silence_stdout()
        return 128 + 13
    except Exception as exc:
        if _caused_by_interrupt(exc):  # e.g. numba turns Ctrl-C into a SystemError
            return _interrupted(args._name)
        if isinstance(exc, OSError) and exc.errno == errno.EPIPE:
            _silence_stdout()
            return 128 + 13
        raise


def _interrupted(name: str) -> int:
    print(f"\nrxspike {name}: interrupted", file=sys.stderr)
    return 130


def _caused_by_interrupt(exc: BaseException) -> bool:
    """Whether a KeyboardInterrupt is in the chain of causes and contexts of ``exc``."""
    seen: set[int] = set()
    stack: list[BaseException | None] = [exc]
    while stack:
        current = stack.pop()
        if current is None or id(current) in seen:
            continue
        if isinstance(current, KeyboardInterrupt):
            return True
        seen.add(id(current))
        stack += [current.__cause__, current.__context__]
    return False


def _silence_stdout() -> None:
    """Point stdout at /dev/null so that the interpreter's final flush does not fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout without a file descriptor (captured in tests)
        pass

if __name__ == "__main__":
    sys.exit(main())
