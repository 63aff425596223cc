"""The ``rxspike sweep`` subcommand: run a grid into a folder, or report on a folder."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rxspike._args import output_dir, output_path, plot_path
from rxspike._progress import AUTO
from rxspike.errors import CommandError

__all__ = ["add_sweep", "cmd_sweep"]


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def add_sweep(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], default_application: str
) -> argparse.ArgumentParser:
    """Declare ``rxspike sweep``; ``--app`` defaults to ``default_application`` (a
    ``MODULE:NAME`` spec, loaded only when a sweep runs)."""
    p = sub.add_parser(
        "sweep",
        help="run a grid of episodes on a Dask cluster, or report on the results",
        description="Run every episode of a grid (a TOML file and/or --set flags) as a Dask "
        "task, writing one JSON line per episode into OUT/rows.jsonl as it finishes and "
        "OUT/summary.csv at the end; rows already in OUT are skipped (resume). With --report "
        "DIR, print success rates per setting and plot them. See docs/sweeps.md.",
    )
    p.set_defaults(_default_application=default_application)
    p.add_argument("grid", nargs="?", default=None, metavar="GRID.toml", help="grid file")
    p.add_argument(
        "--set",
        dest="settings",
        action="append",
        default=[],
        metavar="NAME=VALUES",
        help="set a parameter: one value fixes it, V1,V2,... or START:STOP sweeps it "
        "(repeatable; overrides the grid file)",
    )
    p.add_argument("--out", metavar="DIR", type=output_dir, default=None, help="results folder")
    p.add_argument(
        "--app",
        metavar="MODULE:NAME",
        default=default_application,
        help="the application whose episodes are swept, an rxspike.sweep.Application "
        "(default: %(default)s)",
    )
    p.add_argument("--scheduler", metavar="ADDRESS", default=None, help="existing scheduler")
    p.add_argument(
        "--workers",
        type=_positive_int,
        default=None,
        metavar="N",
        help="local cluster size (default: one per core); with --scheduler, wait for N workers",
    )
    p.add_argument("--serial", action="store_true", help="run in this process, no Dask")
    p.add_argument("--retry-failed", action="store_true", help="run earlier error rows again")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar (on a terminal) or progress lines (elsewhere)")
    p.add_argument("--report", metavar="DIR", default=None, help="report on a results folder")
    p.add_argument(
        "--plot",
        type=plot_path,
        metavar="PATH",
        default=None,
        help="with --report: plot here (default DIR/report.png)",
    )
    return p


def _report(args: argparse.Namespace) -> int:
    from rxspike.sweep.report import SEED_PARAMETERS, plot_report, print_report, swept_parameters
    from rxspike.sweep.results import read_rows

    try:
        rows = read_rows(args.report)
    except FileNotFoundError as exc:
        raise CommandError(str(exc)) from exc
    if not rows:
        raise CommandError(f"{args.report}: no rows yet")
    plot = bool([n for n in swept_parameters(rows) if n not in SEED_PARAMETERS])
    path = Path(args.plot) if args.plot else Path(args.report) / "report.png"
    if plot and args.plot is None:  # the default path, checked as --plot is, before the table
        try:
            output_path(str(path))
        except argparse.ArgumentTypeError as exc:
            raise CommandError(f"{exc} (give --plot PATH elsewhere)") from exc
    print_report(rows)
    if not plot:
        print("no plot: only the seeds vary")
        return 0
    try:
        plot_report(rows, path)
    except (ImportError, OSError) as exc:
        raise CommandError(str(exc)) from exc
    print(f"plot written to {path}")
    return 0


_RUN_ONLY = ("settings", "--set"), ("serial", "--serial"), ("scheduler", "--scheduler"), (
    "workers", "--workers"), ("retry_failed", "--retry-failed"), ("no_progress", "--no-progress")


def _check_flags(args: argparse.Namespace, default_application: str | None) -> None:
    """Reject flags that contradict each other (one would be ignored)."""
    if args.report is not None:
        if args.grid is not None or args.out is not None:
            raise CommandError("--report DIR takes no grid and no --out")
        for name, flag in _RUN_ONLY:
            if getattr(args, name):
                raise CommandError(f"{flag} applies to running a sweep, not to --report")
        if default_application is not None and args.app != default_application:
            raise CommandError("--app applies to running a sweep, not to --report")
        return
    if args.plot is not None:
        raise CommandError("--plot applies to --report DIR only")
    if args.out is None:
        raise CommandError("give --out DIR (or --report DIR)")
    if args.grid is None and not args.settings:
        raise CommandError("give a grid file or --set NAME=VALUES")
    if args.serial and (args.scheduler or args.workers):
        raise CommandError("--serial takes no --scheduler or --workers")


def cmd_sweep(args: argparse.Namespace) -> int:
    """Run ``rxspike sweep``; returns the exit status: 0 when every episode of the grid has an
    ok row, 1 when some have error rows (the first errors are printed on stderr, one line
    each, with the episode's parameters; all are in OUT/rows.jsonl and ``--report``)."""
    from rxspike.sweep.application import load_application
    from rxspike.sweep.grid import Grid, parse_values

    _check_flags(args, getattr(args, "_default_application", None))
    if args.report is not None:
        return _report(args)
    try:
        grid = Grid.from_toml(args.grid) if args.grid is not None else Grid()
        grid = grid.with_values(parse_values(text) for text in args.settings)
        application = load_application(args.app)
        grid.check(application)
    except (OSError, ValueError) as exc:
        raise CommandError(str(exc)) from exc
    from rxspike.sweep.execute import require_distributed, run_sweep
    from rxspike.sweep.report import error_lines

    if not args.serial:
        try:
            require_distributed()
        except ImportError as exc:
            raise CommandError(str(exc)) from exc
    try:
        outcome = run_sweep(
            grid,
            args.out,
            application=application,
            scheduler=args.scheduler,
            workers=args.workers,
            serial=args.serial,
            retry_failed=args.retry_failed,
            progress=False if args.no_progress else AUTO,
        )
    except OSError as exc:  # an unreachable scheduler, an unwritable folder
        where = f"scheduler {args.scheduler}: " if args.scheduler else ""
        raise CommandError(f"{where}{exc}") from exc
    print(
        f"{outcome.total} episodes: {outcome.skipped} already in {args.out}, "
        f"{outcome.done} run ({outcome.failed} failed); summary in {outcome.summary}"
    )
    failed = [row for row in outcome.rows if row.get("status") != "ok"]
    if not failed:
        return 0
    print(
        f"rxspike sweep: {len(failed)} of {outcome.total} episodes failed (rerun them with "
        f"--retry-failed; all errors: rxspike sweep --report {args.out}):",
        file=sys.stderr,
    )
    for line in error_lines(failed):
        print(f"  {line}", file=sys.stderr)
    return 1
