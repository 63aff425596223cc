"""What tracing costs: the agent with tracing off against a build without the hooks, and on.

The "no hooks" build is made in this run from the engine's own source: the
``if self.tracer is not None: ...`` blocks are cut out of ``Interface.run`` and
``_Marginal.run`` (and the spiking function's evaluate) and the edited functions replace the
originals, so both variants run the same code but for the hook. Prints one JSON object:
the fastest episode per variant over several alternating repeats, and the slowdown of
tracing-off against no-hooks (goal <= 5%).

    python benchmarks/tracing.py --json
"""

from __future__ import annotations

import argparse
import inspect
import textwrap
import time

import numpy as np

from rxspike._args import add_json_flags, emit_json
from rxspike.engine import edge as edge_module
from rxspike.engine import node as node_module
from rxspike.mountain_car import mountain_car_agent
from rxspike.mountain_car.experiment import run_mountain_car
from rxspike.spiking import function as function_module
from rxspike.tracing import Tracer


def _without_hook(cls: type, name: str) -> object:
    """``cls.name`` recompiled with its ``if self.tracer is not None:`` block removed."""
    source = textwrap.dedent(inspect.getsource(getattr(cls, name)))
    lines, out, skip_indent = source.splitlines(), [], None
    for line in lines:
        indent = len(line) - len(line.lstrip())
        if skip_indent is not None:
            if line.strip() and indent <= skip_indent:
                skip_indent = None
            else:
                continue
        if line.strip() == "if self.tracer is not None:":
            skip_indent = indent
            continue
        out.append(line)
    assert len(out) < len(lines), f"{cls.__name__}.{name} has no tracer hook"
    namespace = dict(vars(inspect.getmodule(cls)))
    exec("\n".join(out), namespace)  # the engine's own source, minus the hook
    return namespace[name]


PATCHES = [
    (node_module.Interface, "run"),
    (edge_module._Marginal, "run"),
    (function_module.SpikingFunction, "evaluate"),
]


def episode(kind: str, steps: int, tracer: Tracer | None) -> float:
    agent = mountain_car_agent(kind, seed=0)
    if tracer is not None:
        agent.set_tracer(tracer)
    start = time.perf_counter()
    run_mountain_car(agent, steps, goal=0.5, progress=False, seed=0)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_json_flags(parser, "the results")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--steps", type=int, default=100)
    args = parser.parse_args()
    originals = {(cls, name): getattr(cls, name) for cls, name in PATCHES}
    stripped = {(cls, name): _without_hook(cls, name) for cls, name in PATCHES}
    results: dict[str, dict[str, float]] = {}
    for kind in ("reference", "spiking"):
        episode(kind, 5, None)  # warm up (numba kernels, caches)
        times: dict[str, list[float]] = {"no_hooks": [], "tracing_off": [], "tracing_on": []}
        for repeat in range(args.repeats):
            # alternate the order (ABBA) so that drift on a shared machine cancels out
            for variant in (
                ("no_hooks", "tracing_off") if repeat % 2 == 0 else ("tracing_off", "no_hooks")
            ):
                patch = stripped if variant == "no_hooks" else originals
                for (cls, name), fn in patch.items():
                    setattr(cls, name, fn)
                times[variant].append(episode(kind, args.steps, None))
            for (cls, name), fn in originals.items():
                setattr(cls, name, fn)
            with Tracer() as tracer:
                times["tracing_on"].append(episode(kind, args.steps, tracer))
        med = {k: float(np.min(v)) for k, v in times.items()}  # least-disturbed run
        results[kind] = {
            "no_hooks_s": round(med["no_hooks"], 4),
            "tracing_off_s": round(med["tracing_off"], 4),
            "tracing_on_memory_s": round(med["tracing_on"], 4),
            "off_slowdown": round(med["tracing_off"] / med["no_hooks"] - 1.0, 4),
        }
    results["goal_off_slowdown_max"] = 0.05
    emit_json(args, results)


if __name__ == "__main__":
    main()
