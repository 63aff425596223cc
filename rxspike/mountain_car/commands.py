"""The Mountain Car's subcommands: ``rxspike mountain-car`` (one episode and its summary) and
``rxspike demo`` (the live view). Flags are checked by argparse before any work, so an error
names the flag; :mod:`rxspike.cli` registers the pairs ``add_<name>`` / ``cmd_<name>``.
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import TYPE_CHECKING

from rxspike._args import (
    add_json_flags,
    emit_json,
    non_negative_float,
    non_negative_int,
    output_path,
    plot_path,
    positive_int,
    trace_path,
)
from rxspike._progress import AUTO
from rxspike.errors import CommandError
from rxspike.mountain_car.experiment import ACTION_RULES, CONTROLLERS, NEAR_GOAL
from rxspike.tracing.tracer import SPIKE_POLICIES

if TYPE_CHECKING:
    from rxspike.agent.runner import Controller

__all__ = ["add_demo", "add_mountain_car", "cmd_demo", "cmd_mountain_car"]

_AGENTS_ONLY = "applies to the spiking and reference controllers only"


def _episode_parser(
    sub: argparse._SubParsersAction[argparse.ArgumentParser],
    name: str,
    summary: str,
    description: str,
) -> argparse.ArgumentParser:
    """The subcommand's parser with the flags both share: controller, horizon, goal, steps,
    seed."""
    p = sub.add_parser(name, help=summary, description=description)
    p.add_argument("--controller", choices=CONTROLLERS, default=None,
                   help="controller (default: spiking)")
    p.add_argument("--horizon", type=positive_int, default=None,
                   help="planning horizon T in steps, for the spiking and reference controllers "
                        "(default: 20)")
    p.add_argument("--goal", type=float, default=0.5, help="goal position y* (default: 0.5)")
    p.add_argument("--steps", type=positive_int, default=100,
                   help="episode length (default: 100)")
    p.add_argument("--seed", type=non_negative_int, default=None,
                   help="seed of the environment (observation noise) and the controller")
    return p


def _horizon(args: argparse.Namespace, *agent_flags: str) -> int:
    """The horizon to build with; rejects agent-only flags given with the naive controller
    and a non-finite goal (and sets the default controller)."""
    if args.controller is None:
        args.controller = "spiking"
    if args.controller == "naive":
        for flag in ("--horizon", *agent_flags):
            if getattr(args, flag.lstrip("-").replace("-", "_")) is not None:
                raise CommandError(f"{flag} {_AGENTS_ONLY}")
    if not math.isfinite(args.goal):
        raise CommandError(f"--goal must be finite, got {args.goal}")
    return 20 if args.horizon is None else args.horizon


def add_mountain_car(
    sub: argparse._SubParsersAction[argparse.ArgumentParser],
) -> argparse.ArgumentParser:
    """Declare ``rxspike mountain-car``."""
    p = _episode_parser(sub, "mountain-car", "run one Mountain Car parking episode",
                        "Run one episode of the paper's Mountain Car parking problem and print a "
                        "summary (first steps reaching x >= 0.4 and 0.5, position range, final "
                        f"position, steps within +-{NEAR_GOAL} of the goal after arrival, wall "
                        "time).")
    p.add_argument(
        "--obs-noise", type=non_negative_float, nargs="?", const=1e-4, default=None,
        metavar="VAR",
        help="observation noise variance; without a value the paper's 1e-4 "
        "(default: exact observations)",
    )
    p.add_argument(
        "--action-rule", choices=ACTION_RULES, default=None,
        help="action of the spiking and reference controllers: posterior mean of u (the "
        "paper: reaches and overshoots the goal), or the control whose engine force is the "
        "expected force (parks at the goal) (default: mean)",
    )
    p.add_argument("--transition", metavar="MODEL.npz|GRAPH.nir", default=None,
                   help="plan with a transition learned by `rxspike learn` (an agent like the "
                        "spiking one, with the learned g), or with a NIR graph (`rxspike nir "
                        "export`, or made elsewhere in its P -> Q layout)")
    p.add_argument(
        "--errors", choices=("terminate", "fallback"), default=None,
        help="what a failed planning or filtering step does: end the run with its error, or "
        "roll its wave back and act on the last plan (recorded in the summary and in --json's "
        "faults) (default: terminate)",
    )
    add_json_flags(p, "the episode record")
    p.add_argument("--plot", type=plot_path, metavar="PATH", default=None,
                   help="save a position/engine-force figure here (needs matplotlib)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar (on a terminal) or progress lines (elsewhere)")
    return p


def cmd_mountain_car(args: argparse.Namespace) -> int:
    """Run ``rxspike mountain-car``."""
    from rxspike.mountain_car.experiment import (
        make_controller,
        plot_episode,
        run_mountain_car,
        summary,
    )

    if args.transition is not None and args.controller not in (None, "spiking"):
        raise CommandError(
            f"--transition plans with the given g in place of the spiking agent's; it does not "
            f"combine with --controller {args.controller}"
        )
    horizon = _horizon(args, "--action-rule", "--transition", "--errors")
    action_rule = "mean" if args.action_rule is None else args.action_rule
    controller: Controller
    errors = "terminate" if args.errors is None else args.errors
    if args.transition is not None:
        from rxspike.mountain_car.learning import learned_controller

        try:
            controller = learned_controller(
                args.transition, horizon=horizon, goal=args.goal, action_rule=action_rule,
                errors=errors,
            )
        except ValueError as exc:
            raise CommandError(str(exc)) from exc
    else:
        controller = make_controller(
            args.controller, horizon=horizon, goal=args.goal, action_rule=action_rule,
            seed=args.seed, errors=errors,
        )
    settings = {
        "controller": args.controller if args.transition is None else controller.name,
        "action_rule": None if args.controller == "naive" else action_rule,
        "seed": args.seed,
        "obs_noise": args.obs_noise,
    }
    if args.transition is not None:
        settings["transition"] = args.transition
    result = run_mountain_car(
        controller,
        args.steps,
        goal=args.goal,
        obs_noise=args.obs_noise,
        seed=args.seed,
        progress=False if args.no_progress else AUTO,
        settings=settings,
    )
    try:
        if args.plot is not None:
            plot_episode(result, args.plot)
    except (ImportError, OSError) as exc:
        raise CommandError(str(exc)) from exc
    emit_json(args, result.to_dict(), summary(result))
    return 0


def add_demo(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    """Declare ``rxspike demo``."""
    p = _episode_parser(sub, "demo", "live terminal view of a Mountain Car run",
                        "Drive the car with a controller and show the hill, the car, the plan, "
                        "the force, message counts per edge and a spike raster, redrawn after "
                        "every step. When stdout is not a terminal, print one progress line per "
                        "step instead. With --web, serve the same run as a page in the browser.")
    p.add_argument("--trace", type=trace_path, metavar="PATH", default=None,
                   help="write a trace: .json (Chrome trace, opens in Perfetto) or .jsonl")
    p.add_argument("--trace-spikes", choices=SPIKE_POLICIES, default=None,
                   help="with --trace: spikes kept in the trace file (default: center, the "
                        "centre sigma point of the first evaluation of each step)")
    p.add_argument("--delay", type=non_negative_float, default=0.05,
                   help="seconds between live frames (default: 0.05; with --web: after each "
                        "step while a page is open)")
    p.add_argument("--json-out", type=output_path, metavar="FILE", default=None,
                   help="write the episode record (JSON) to FILE when the run is done")
    web = p.add_argument_group("browser view (needs the web extra: pip install 'rxspike[web]')")
    web.add_argument("--web", action="store_true",
                     help="serve the live view on http://127.0.0.1:PORT/ instead of drawing in "
                          "the terminal (prints the address, opens no browser)")
    web.add_argument("--port", type=positive_int, default=None,
                     help="port of the web view (default: a free one)")
    web.add_argument("--edge", default=None, metavar="NAME.DIRECTION",
                     help="planning-graph edge whose messages the page shows (default: "
                          "s1.marginal, the planned next state)")
    web.add_argument("--start-paused", action="store_true",
                     help="wait for Resume or Step on the page before the first step")
    web.add_argument("--exit-when-done", action="store_true",
                     help="stop serving when the run is done (default: serve until Ctrl-C)")
    return p


def cmd_demo(args: argparse.Namespace) -> int:
    """Run ``rxspike demo``."""
    from rxspike.mountain_car.demo import run_demo

    horizon = _horizon(args)
    if args.trace_spikes is not None and args.trace is None:
        raise CommandError("--trace-spikes applies to a --trace file only")
    if args.trace_spikes is None:
        args.trace_spikes = "center"
    if args.web:
        return _web_demo(args, horizon)
    for flag in ("--port", "--edge"):
        if getattr(args, flag.lstrip("-")) is not None:
            raise CommandError(f"{flag} applies to the web view only (add --web)")
    for flag in ("--start-paused", "--exit-when-done"):
        if getattr(args, flag.lstrip("-").replace("-", "_")):
            raise CommandError(f"{flag} applies to the web view only (add --web)")
    result = run_demo(args.steps, args.controller, args.trace, sys.stdout, goal=args.goal,
                      horizon=horizon, seed=args.seed, delay=args.delay,
                      trace_spikes=args.trace_spikes)
    if args.json_out is not None:
        from rxspike.mountain_car.web import write_json_atomic

        write_json_atomic(args.json_out, result.to_dict())
    if args.trace is not None:
        print(f"trace written to {args.trace}")
    return 0


def _web_demo(args: argparse.Namespace, horizon: int) -> int:
    """``rxspike demo --web``."""
    try:
        from rxspike.web import require_bokeh

        require_bokeh()
        from rxspike.mountain_car.web import run_web_demo
        from rxspike.web.replay import DEFAULT_EDGE, parse_edge

        edge = DEFAULT_EDGE if args.edge is None else args.edge
        parse_edge(edge)
        run_web_demo(args.steps, args.controller, port=args.port, goal=args.goal,
                     horizon=horizon, seed=args.seed, delay=args.delay, edge=edge,
                     trace_path=args.trace, trace_spikes=args.trace_spikes,
                     json_out=args.json_out, start_paused=args.start_paused,
                     exit_when_done=args.exit_when_done)
    except (ImportError, OSError) as exc:
        raise CommandError(str(exc)) from exc
    except ValueError as exc:
        raise CommandError(f"--edge: {exc}" if "edge" in str(exc) else str(exc)) from exc
    if args.trace is not None:
        print(f"trace written to {args.trace}")
    return 0
