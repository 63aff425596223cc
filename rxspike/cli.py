"""Command-line interface ``rxspike`` (also ``python -m rxspike.cli``).

One pair of functions per subcommand: ``add_<name>`` declares its arguments and ``cmd_<name>``
runs it, returning the exit status; :data:`_SUBCOMMANDS` lists them. The application's
subcommands (``mountain-car``, ``demo``) live in :mod:`rxspike.mountain_car.commands`, loaded
when the parser is built; the generic ``trace`` is here.
"""

from __future__ import annotations

import argparse
import errno
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any, cast

from rxspike._args import (
    ArgumentParser,
    non_negative_int,
    plot_path,
    positive_float,
    positive_int,
)
from rxspike._interrupts import caused_by_interrupt
from rxspike._jit import announce_compilation
from rxspike._version import __version__
from rxspike.errors import CommandError

__all__ = ["COMPILING_NOTICE", "SWEEP_APPLICATION", "build_parser", "main"]

SWEEP_APPLICATION = "rxspike.mountain_car.sweep:APPLICATION"
"""What ``rxspike sweep`` sweeps unless ``--app`` says otherwise: the paper's Mountain Car."""


def _add_trace(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    p = sub.add_parser("trace", help="summarise, plot or replay a trace file",
                       description="Read a trace written by rxspike (JSON lines or Chrome trace).")
    actions = p.add_subparsers(dest="trace_command", metavar="ACTION", required=True)
    s = actions.add_parser("summarize", help="message counts per edge, spikes per population")
    s.add_argument("path", help="trace file (.json or .jsonl)")
    s.add_argument("--top", type=non_negative_int, default=None,
                   help="show only the N busiest edges")
    q = actions.add_parser("plot", help="spike raster and message timeline (needs matplotlib)")
    q.add_argument("path", help="trace file (.json or .jsonl)")
    q.add_argument("--out", type=plot_path, required=True, metavar="FILE.png",
                   help="image to write")
    v = actions.add_parser("view", help="replay the trace in the browser (needs the web extra)",
                           description="Serve the run's page on http://127.0.0.1:PORT/ with a "
                           "time slider (prints the address, opens no browser).")
    v.add_argument("path", help="trace file (.json or .jsonl)")
    v.add_argument("--port", type=positive_int, default=None,
                   help="port (default: a free one)")
    v.add_argument("--edge", default=None, metavar="NAME.DIRECTION",
                   help="edge whose messages the page shows (default: the run's, or "
                        "s1.marginal)")
    v.add_argument("--delay", type=positive_float, default=0.2,
                   help="seconds per step while playing (default: 0.2)")
    v.add_argument("--exit-after", type=positive_float, default=None, metavar="SECONDS",
                   help="stop serving after SECONDS (default: serve until Ctrl-C)")
    return p


TRACE_SCENES = {"mountain-car": "rxspike.mountain_car.web:HillScene"}
"""Scenes ``rxspike trace view`` draws, by the name a trace's run record gives (only these are
imported; a trace names no code)."""


def _scene_for(meta: dict[str, Any]) -> object:
    from importlib import import_module

    from rxspike.web.replay import BlankScene

    target = TRACE_SCENES.get(str(meta.get("scene")))
    if target is None:
        return BlankScene()
    module, _, name = target.partition(":")
    return getattr(import_module(module), name)(meta.get("goal"))


def _cmd_trace(args: argparse.Namespace) -> int:
    from rxspike.tracing import plot_trace, summarize

    try:
        if args.trace_command == "summarize":
            print(summarize(args.path).to_text(top=args.top))
        elif args.trace_command == "view":
            from rxspike.web import require_bokeh

            require_bokeh()
            from rxspike.web.replay import serve_trace

            serve_trace(args.path, _scene_for, port=args.port, edge=args.edge,
                        delay=args.delay, exit_after=args.exit_after)
        else:
            plot_trace(args.path, args.out)
            print(f"figure written to {args.out}")
    except (ValueError, OSError, ImportError) as exc:
        raise CommandError(str(exc)) from exc
    return 0


_Declare = Callable[
    ["argparse._SubParsersAction[argparse.ArgumentParser]"], argparse.ArgumentParser
]
"""Adds a subcommand's parser to the command line's subparsers."""


def _subcommands() -> dict[str, tuple[_Declare, Callable[[argparse.Namespace], int]]]:
    """name -> (declare, run) of every subcommand (the application's loaded here, on demand; it
    registers its environment and its learning profile for ``learn`` and ``sweep``)."""
    from rxspike.learning.command import add_learn, cmd_learn
    from rxspike.mountain_car.commands import (
        add_demo,
        add_mountain_car,
        cmd_demo,
        cmd_mountain_car,
    )
    from rxspike.neuromorphic.commands import add_energy, add_nir, cmd_energy, cmd_nir
    from rxspike.sweep.cli import add_sweep, cmd_sweep

    return {
        "mountain-car": (add_mountain_car, cmd_mountain_car),
        "demo": (add_demo, cmd_demo),
        "trace": (_add_trace, _cmd_trace),
        "learn": (add_learn, cmd_learn),
        "sweep": (partial(add_sweep, default_application=SWEEP_APPLICATION), cmd_sweep),
        "nir": (add_nir, cmd_nir),
        "energy": (add_energy, cmd_energy),
    }


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with all subcommands."""
    parser = ArgumentParser(
        prog="rxspike",
        description="Reactive Gaussian message passing with spiking nonlinear factors: "
        "experiments of the spike-based belief propagation paper.",
    )
    parser.add_argument("--version", action="version", version=f"rxspike {__version__}")
    # (the subparsers are of rxspike's ArgumentParser class, a subclass)
    sub = cast(
        "argparse._SubParsersAction[argparse.ArgumentParser]",
        parser.add_subparsers(dest="command", metavar="COMMAND"),
    )
    for name, (add, run) in _subcommands().items():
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
    argv = sys.argv[1:] if argv is None else list(argv)
    # the command's name before the parser (whose subcommands import numpy and the rest) exists,
    # so that Ctrl-C while loading names it too
    name = f"rxspike {argv[0]}" if argv and not argv[0].startswith("-") else "rxspike"
    restore = _insist_on_interrupts()
    announce_compilation(_compiling_notice)
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if getattr(args, "_run", None) is None:
            parser.print_help(sys.stderr)
            return 2
        name = f"rxspike {args._name}"
        status: int = args._run(args)
        sys.stdout.flush()  # a closed pipe shows here, not at interpreter exit
        return status
    except CommandError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return _interrupted(name)
    except BrokenPipeError:
        _silence_stdout()
        return 128 + 13
    except Exception as exc:
        if caused_by_interrupt(exc):  # e.g. numba turns Ctrl-C into a SystemError
            return _interrupted(name)
        if isinstance(exc, OSError) and exc.errno == errno.EPIPE:
            _silence_stdout()
            return 128 + 13
        raise
    finally:
        announce_compilation(None)
        restore()


COMPILING_NOTICE = "rxspike: compiling numba kernels (first run only; later runs load them)..."
"""The line on stderr before numba first compiles a kernel (a cold cache)."""


def _compiling_notice() -> None:
    print(COMPILING_NOTICE, file=sys.stderr, flush=True)


_CAUGHT = threading.Event()
"""Set once :func:`main` has caught the interrupt: the handlers then raise no more."""


def _insist_on_interrupts() -> Callable[[], None]:
    """Make Ctrl-C stick: Python raises KeyboardInterrupt wherever the main thread happens to
    be, and one raised inside a finaliser or a garbage-collector callback is printed and
    dropped ("Exception ignored in ..."), so the command would go on. After a Ctrl-C this
    raises it again every 0.5 s (SIGALRM) until :func:`main` has caught one (then a late
    alarm, already on its way, raises nothing). Returns the function that restores the
    previous handlers (a no-op where signals cannot be set)."""
    if not hasattr(signal, "setitimer") or threading.current_thread() != threading.main_thread():
        return lambda: None
    _CAUGHT.clear()

    def interrupt(signum: int, frame: object) -> None:
        if _CAUGHT.is_set():
            return
        signal.setitimer(signal.ITIMER_REAL, 0.5)
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, interrupt), signal.signal(signal.SIGALRM, interrupt)

    def restore() -> None:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGINT, previous[0])
        signal.signal(signal.SIGALRM, previous[1])

    return restore


def _interrupted(name: str) -> int:
    _CAUGHT.set()  # first: an alarm due now must not interrupt the message
    if hasattr(signal, "setitimer"):
        signal.setitimer(signal.ITIMER_REAL, 0)  # caught: no need to insist
    print(f"\n{name}: interrupted", file=sys.stderr)
    # CPython (3.11, 3.12) flags a KeyboardInterrupt that ends code run from a string
    # (exec/eval: numba and dataclasses generate code so) as unhandled even when it is caught,
    # and `python -m rxspike` then dies by SIGINT instead of returning 130; every evaluation
    # of a string clears that flag first
    eval("None")
    return 130


def _silence_stdout() -> None:
    """Point stdout at /dev/null so that the interpreter's final flush does not fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout without a file descriptor (captured in tests)
        pass

if __name__ == "__main__":
    sys.exit(main())
