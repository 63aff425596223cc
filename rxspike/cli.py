"""Command-line interface ``rxspike`` (also ``python -m rxspike.cli``).

One function per subcommand: ``_add_<name>`` declares its arguments and ``_cmd_<name>`` runs it,
returning the exit status. New subcommands register themselves in :data:`_SUBCOMMANDS`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from rxspike._args import non_negative_int, plot_path
from rxspike._version import __version__
from rxspike.errors import CommandError
from rxspike.mountain_car.demo import add_demo, add_trace, cmd_demo, cmd_trace
from rxspike.sweep.cli import add_sweep, cmd_sweep

__all__ = ["build_parser", "main"]


def _add_mountain_car(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    from rxspike.mountain_car.experiment import ACTION_RULES, CONTROLLERS

    p = sub.add_parser(
        "mountain-car",
        help="run one Mountain Car parking episode",
        description="Run one episode of the paper's Mountain Car parking problem and print a "
        "summary (first steps reaching x >= 0.4 and 0.5, position range, wall time).",
    )
    p.add_argument(
        "--controller", choices=CONTROLLERS, default="spiking", help="controller (default: spiking)"
    )
    p.add_argument(
        "--horizon", type=int, default=20, help="planning horizon T in steps (default: 20)"
    )
    p.add_argument("--goal", type=float, default=0.5, help="goal position y* (default: 0.5)")
    p.add_argument("--steps", type=int, default=100, help="episode length (default: 100)")
    p.add_argument(
        "--seed",
        type=non_negative_int,
        default=None,
        help="seed for the environment (observation noise) and the controller",
    )
    p.add_argument(
        "--obs-noise",
        type=float,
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
        default="mean",
        help="action of an active-inference agent: posterior mean of u, or the "
        "control whose engine force is the expected force (default: mean)",
    )
    p.add_argument("--json", metavar="PATH", default=None, help="write the episode record here")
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
    import gymnasium as gym

    from rxspike.mountain_car import ENV_ID, register_envs
    from rxspike.mountain_car.experiment import make_controller, plot_episode, run_episode

    if args.steps < 0:
        raise CommandError(f"--steps must be >= 0, got {args.steps}")
    try:
        controller = make_controller(
            args.controller,
            horizon=args.horizon,
            goal=args.goal,
            action_rule=args.action_rule,
            seed=args.seed,
        )
        register_envs()
        env = gym.make(
            ENV_ID, goal=args.goal, obs_noise=args.obs_noise, max_episode_steps=max(args.steps, 1)
        )
    except ValueError as exc:
        raise CommandError(str(exc)) from exc
    try:
        result = run_episode(
            env,
            controller,
            args.steps,
            progress=False if args.no_progress else None,
            seed=args.seed,
        )
    finally:
        env.close()
    try:
        if args.json is not None:
            result.to_json(args.json)
        if args.plot is not None:
            plot_episode(result, args.plot)
    except (ImportError, OSError, ValueError) as exc:
        raise CommandError(str(exc)) from exc
    print(result.summary())
    return 0


_SUBCOMMANDS: dict[str, tuple[Callable, Callable[[argparse.Namespace], int]]] = {
    "mountain-car": (_add_mountain_car, _cmd_mountain_car),
    "demo": (add_demo, cmd_demo),
    "trace": (add_trace, cmd_trace),
    "sweep": (add_sweep, cmd_sweep),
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
    ``rxspike <command>: error: ...`` to stderr and return 2; errors during the episode itself
    propagate with their traceback.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "_run", None) is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return args._run(args)
    except CommandError as exc:
        print(f"rxspike {args._name}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
