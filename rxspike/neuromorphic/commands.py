"""Subcommands ``rxspike nir`` (export, info) and ``rxspike energy`` (estimates from counts).

:mod:`rxspike.cli` registers the pairs ``add_<name>`` / ``cmd_<name>``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from rxspike._args import add_json_flags, emit_json, non_negative_int, output_path, positive_int
from rxspike.errors import BuildError, CommandError

__all__ = ["add_energy", "add_nir", "cmd_energy", "cmd_nir"]


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from exc
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive time, got {text}")
    return value


def add_nir(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    """Declare ``rxspike nir``."""
    p = sub.add_parser("nir", help="export a spiking function to NIR, or describe a NIR file",
                       description="NIR (Neuromorphic Intermediate Representation) files of "
                       "spiking functions: the way to neuromorphic toolchains and hardware.")
    actions = p.add_subparsers(dest="nir_command", metavar="ACTION", required=True)
    e = actions.add_parser("export", help="write a spiking function as a NIR graph (HDF5)",
                           description="Export the Mountain Car's spiking transition (built "
                           "here with tau_ref = 0, or read from a saved or learned .npz) to a "
                           "NIR file.")
    e.add_argument("out", metavar="OUT.nir", type=output_path, help="NIR file to write")
    e.add_argument("--model", metavar="FILE.npz", default=None,
                   help="a saved spiking function (save_spiking_function, `--save`) or a "
                        "learned MODEL.npz (`rxspike learn`); default: build the paper's g")
    e.add_argument("--seed", type=non_negative_int, default=None,
                   help="build seed when no --model is given (default: 0)")
    e.add_argument("--form", choices=("network", "direct"), default=None,
                   help="realisation to export (default: the function's own; the built g: "
                        "network)")
    e.add_argument("--zero-tau-ref", action="store_true",
                   help="re-solve a --model with tau_ref > 0 for tau_ref = 0 first (NIR has "
                        "no refractory period; without this flag such a model is refused)")
    e.add_argument("--save", metavar="FUNC.npz", type=output_path, default=None,
                   help="also save the exported function as .npz (reload with --model)")
    i = actions.add_parser("info", help="import a NIR file and describe it",
                           description="Import a NIR file as rxspike does (checks its P -> Q "
                           "shape) and print its form, populations and read-out.")
    i.add_argument("path", metavar="FILE.nir")
    add_json_flags(i, "the description")
    return p


def _exported_function(args: argparse.Namespace) -> Any:
    from rxspike.neuromorphic.refractory import without_refractory

    if args.model is None:
        from rxspike.mountain_car import build_mountain_car

        if args.zero_tau_ref:
            raise CommandError("--zero-tau-ref applies to a --model (the built g has tau_ref 0)")
        seed = 0 if args.seed is None else args.seed
        return build_mountain_car(seed=seed, tau_ref=0.0, form=args.form or "network")
    if args.seed is not None:
        raise CommandError("--seed applies to the built g, not to a --model (built already)")
    from rxspike.spiking import load_spiking_function

    try:
        sf = load_spiking_function(args.model)
    except (OSError, ValueError, KeyError) as exc:
        raise CommandError(f"--model {args.model}: cannot load a spiking function: {exc}") from exc
    if args.form is not None:
        try:
            sf = sf.with_form(args.form)
        except BuildError as exc:
            raise CommandError(f"--model {args.model}: {exc}") from exc
    return without_refractory(sf) if args.zero_tau_ref else sf


def _describe(sf: Any, path: str) -> dict[str, Any]:
    return {
        "path": path,
        "name": sf.name,
        "form": sf.form,
        "input_sizes": list(sf.input_sizes),
        "populations": {
            name: p.ensemble.n_neurons
            for name, p in zip(sf.population_names(), [p for ps in sf.pieces for p in ps],
                               strict=True)
        },
        "output_neurons": None if sf.output is None else sf.output.n_neurons,
        "neurons": sum(p.ensemble.n_neurons for ps in sf.pieces for p in ps)
        + (sf.output.n_neurons if sf.form == "network" else 0),
        "readout": {"settle": sf.readout.settle, "window": sf.readout.window,
                    "tau_s": sf.readout.tau_s},
    }


def cmd_nir(args: argparse.Namespace) -> int:
    """Run ``rxspike nir``."""
    from rxspike.neuromorphic.files import load_nir_function, save_nir_function

    try:
        if args.nir_command == "export":
            sf = _exported_function(args)
            save_nir_function(sf, args.out)  # first: it needs the nir extra
            if args.save is not None:
                from rxspike.spiking import save_spiking_function

                save_spiking_function(sf, args.save)
            d = _describe(sf, args.out)
            pops = ", ".join(f"{k} {v}" for k, v in d["populations"].items())
            q = "" if sf.form != "network" else f", output {d['output_neurons']}"
            print(f"wrote {args.out}: {sf.form} form, populations {pops}{q}")
            return 0
        sf = load_nir_function(args.path)
    except (BuildError, OSError, ImportError) as exc:  # ImportError: no nir extra
        raise CommandError(str(exc)) from exc
    d = _describe(sf, args.path)
    emit_json(args, d, "\n".join(f"{k}: {v}" for k, v in d.items()))
    return 0


def add_energy(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    """Declare ``rxspike energy``."""
    p = sub.add_parser("energy", help="estimate the energy per message of a spiking episode",
                       description="Turn the operation counts of a spiking Mountain Car "
                       "episode (a `rxspike mountain-car --json` record, or an episode run "
                       "here) into energy estimates from published per-operation energies "
                       "(docs/neuromorphic.md), beside the analytic transition's "
                       "multiply-adds and the measured CPU time. Every figure is an "
                       "estimate: memory traffic, static power and the host are left out.")
    p.add_argument("episode", nargs="?", metavar="EPISODE.json", default=None,
                   help="an episode record with operation counts (default: run one)")
    p.add_argument("--steps", type=positive_int, default=None,
                   help="steps of the episode run when no record is given (default: 30)")
    p.add_argument("--chip", choices=("loihi", "truenorth", "loihi2-system"), default="loihi",
                   help="per-operation energies (default: loihi)")
    p.add_argument("--chip-dt", type=_positive_float, default=None, metavar="SECONDS",
                   help="chip time step of the neuron updates (default: 1e-4)")
    add_json_flags(p, "the estimates")
    return p


def _operations(args: argparse.Namespace) -> dict[str, Any]:
    if args.episode is not None and args.steps is not None:
        raise CommandError("--steps applies to the episode run here, not to a given record")
    if args.episode is not None:
        try:
            record = json.loads(Path(args.episode).read_text(encoding="utf-8"))
            ops = record["operations"]
            ops["episode"]["evaluations"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise CommandError(
                f"{args.episode}: not an episode record with operation counts (write one with "
                f"`rxspike mountain-car --json-out FILE`): {exc!r}"
            ) from exc
        steps = record.get("steps")
        return {"operations": ops, "steps": steps if isinstance(steps, int) else None,
                "source": args.episode}
    from rxspike.mountain_car.experiment import make_controller, run_mountain_car

    steps = 30 if args.steps is None else args.steps
    result = run_mountain_car(make_controller("spiking"), steps, progress=False)
    return {"operations": result.fields["operations"], "steps": result.steps,
            "source": f"spiking episode, {steps} steps, seed 0"}


def energy_report(
    operations: dict[str, Any], steps: int | None, chip: str, chip_dt: float
) -> dict[str, Any]:
    """Estimates per message, per step (of ``steps``; None: left out) and per episode from an
    episode's operation counts (``operations`` as
    :func:`rxspike.spiking.counts.operations_summary` writes it)."""
    from rxspike.neuromorphic.energy import analytic_flops, energy_estimate
    from rxspike.spiking.counts import OperationCounts

    total = OperationCounts(**operations["episode"])
    messages = max(total.evaluations, 1)
    steps = steps or None
    out: dict[str, Any] = {"chip": chip, "chip_dt_s": chip_dt, "estimate": True}
    for label, per in (("per_message", messages), ("per_step", steps), ("episode", 1)):
        if per is None:
            continue
        spiking = energy_estimate(total, chip, chip_dt=chip_dt, per=per)
        analytic = analytic_flops(total.points)
        out[label] = {
            "spiking": spiking,
            "analytic": {**analytic, "macs": analytic["macs"] / per,
                         "energy_j": analytic["energy_j"] / per},
            "cpu_s": total.cpu_s / per,
        }
    out["counts"] = operations
    return out


def _text(report: dict[str, Any]) -> str:
    lines = [f"energy estimates ({report['chip']}, chip step {report['chip_dt_s']:g} s; "
             "estimates: memory traffic, static power and the host left out)"]
    for label in ("per_message", "per_step", "episode"):
        if label not in report:
            continue
        r = report[label]
        s = r["spiking"]
        parts = ", ".join(f"{k[:-2]} {v * 1e6:.3g} uJ" for k, v in s.items()
                          if k.endswith("_j") and k != "total_j" and v is not None)
        lines.append(f"  {label.replace('_', ' ')}: spiking {s['total_j'] * 1e6:.4g} uJ "
                     f"({parts}); analytic {r['analytic']['energy_j'] * 1e9:.4g} nJ "
                     f"({r['analytic']['macs']:.0f} fp32 multiply-adds); rxspike CPU "
                     f"{r['cpu_s'] * 1e3:.3g} ms")
    return "\n".join(lines)


def cmd_energy(args: argparse.Namespace) -> int:
    """Run ``rxspike energy``."""
    from rxspike.neuromorphic.energy import DEFAULT_CHIP_DT

    source = _operations(args)
    chip_dt = DEFAULT_CHIP_DT if args.chip_dt is None else args.chip_dt
    report = energy_report(source["operations"], source["steps"], args.chip, chip_dt)
    report["source"] = source["source"]
    emit_json(args, report, _text(report))
    return 0
