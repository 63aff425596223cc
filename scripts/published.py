"""Every number README.md and docs/*.md publish about a run, made by rerunning the run.

    python scripts/published.py            # the fresh values, as JSON on stdout
    python scripts/published.py --check    # compare the pages with fresh values (1: some differ)
    python scripts/published.py --write    # write the fresh values into the pages, and figure 3

A page marks a published value with an HTML comment right before it, invisible when rendered:
``step <!-- published: spiking.first_0.5 -->20``. One marker may name several keys that must
all have that value (``<!-- published: reference_T50.first_0.5 spiking_T50.first_0.5 -->49``).
A marker on a line of its own publishes the output of a command: the fenced block after it
(its timing lines, ``wall time``, are stated, not compared). A key is ``RUN.FIELD``: RUNS are
rxspike commands ending in a Mountain Car episode, SCRIPTED are runs made here in Python (Norse
in the loop, the accuracy on a grid and the size of Q, UT messages, NEF rate decoding, the NIR
round trip, the demo's output); each run's values are made by one
call, :func:`fresh_run`, so the tests can rerun the runs in parallel. Figure 3
(``docs/img/fig3_reference_vs_spiking.png``) is drawn by ``examples/mountain_car.py``, which
stores the plotted data next to it (``.npz``); ``--write`` redraws both.

Timings and benchmark rows are not published values: pages state them with the machine and
date that gave them. tests/test_published.py reruns all of this and fails on any difference.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import io
import json
import os
import re
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
FIG3 = ROOT / "docs" / "img" / "fig3_reference_vs_spiking.png"

# name -> the rxspike commands of the run; the last is the Mountain Car episode whose record
# gives the values, ``{tmp}`` a fresh temporary folder shared by the run's commands
RUNS: dict[str, tuple[tuple[str, ...], ...]] = {
    "spiking": (("mountain-car",),),
    "spiking_force": (("mountain-car", "--action-rule", "force"),),
    "spiking_T50": (("mountain-car", "--horizon", "50"),),
    "reference": (("mountain-car", "--controller", "reference"),),
    "reference_force": (("mountain-car", "--controller", "reference", "--action-rule", "force"),),
    "reference_T50": (("mountain-car", "--controller", "reference", "--horizon", "50"),),
    "naive": (("mountain-car", "--controller", "naive"),),
    # docs/learning.md: the default fit (5,000 transitions, network form), then its agent
    "learned": (
        ("learn", "--env", "rxspike/MountainCarParking-v0", "--transitions", "5000", "--seed",
         "0", "--out", "{tmp}/m.npz"),
        ("mountain-car", "--transition", "{tmp}/m.npz"),
    ),
    # docs/neuromorphic.md: the function NIR exports (seed 0, tau_ref = 0), planned with
    "tau_ref_0": (
        ("nir", "export", "{tmp}/g.nir", "--save", "{tmp}/g.npz"),
        ("mountain-car", "--transition", "{tmp}/g.npz"),
    ),
}
# the values every run of RUNS publishes about its episode, ``NAME.FIELD``
EPISODE_FIELDS = ("summary", "first_0.4", "first_0.5", "min_x", "max_x", "final_x", "arrival",
                  "near_goal", "from_arrival")
# docs/neuromorphic.md: ``rxspike energy`` on the default episode's record (run ``spiking``), and
# docs/tracing.md: the first 30 steps of the same episode (the web view's screenshot)
ENERGY_FIELDS = ("messages", "p_spikes", "q_spikes", "spikes_uj", "synaptic_m", "synaptic_uj",
                 "active_m", "inactive_m", "active_ns", "inactive_ns", "active_uj", "inactive_uj",
                 "total_uj", "step_mj", "episode_j", "checks", "trains", "macs", "analytic_nj",
                 "updates_pct", "analytic_ratio", "event_chip_uj")
RECORD_FIELDS = {"spiking": (*(f"energy_{f}" for f in ENERGY_FIELDS), "min_step", "x_at_30")}
# docs/neuromorphic.md, Norse in the loop: the agreement of benchmarks/norse_loop.py over
# NORSE_POINTS points (its Norse steps, ms), and an episode of NORSE_STEPS steps planned through
# Norse at NORSE_DT beside rxspike's event-driven run of the same function
NORSE_POINTS = 35
NORSE_DTS_MS = ("1", "0.5", "0.2", "0.1", "0.05")
NORSE_STEPS = 1
NORSE_DT = 1e-4
NORSE_FIELDS = (
    *(f"{f}_{dt}ms" for dt in NORSE_DTS_MS for f in ("rmse", "span_pct", "max", "p_pct", "q_pct")),
    "analytic_span_pct", "points", "steps", "messages", "rxspike_messages", "final_x",
    "rxspike_final_x",
)
# the accuracy of the Mountain Car's spiking g on the 17 x 5 x 9 grid of
# benchmarks/spiking_transition.py, RMSE over a span in %: docs/spiking-node.md, each term of
# the direct form and dv of both forms for seed 0, and their ranges over the seeds 0, 1, 2;
# docs/neuromorphic.md, dv over 0.396 for the seeds 0, 1, 2 with the paper's tau_ref = 2 ms,
# built with tau_ref = 0 and re-solved (rxspike.neuromorphic.without_refractory); and the
# N_Q = 100 row of docs/spiking-node.md's size of Q, dv of the network form for each seed and
# Q's spikes per point (the mean over the seeds, to tens)
ACCURACY_TERMS = ("gravity", "gravity_right", "friction", "engine", "dv_direct", "dv_network")
RANGE_TERMS = ("gravity", "friction", "engine", "dv_network")
GRID_FIELDS = (
    *ACCURACY_TERMS,
    *(f"{term}_{end}" for term in RANGE_TERMS for end in ("lo", "hi")),
    *(f"refractory_{kind}_{seed}" for kind in ("2ms", "0", "resolved") for seed in (0, 1, 2)),
    *(f"dv_network_{seed}" for seed in (0, 1, 2)), "q_spikes", "voltage_redraw",
)
# docs/spiking-node.md, the size of Q: dv's RMSE over its span on the same grid for
# OUTPUT_SIZES output neurons (seeds 0, 1, 2) and Q's spikes per point (the mean over the seeds,
# to tens); the default N_Q = 100 is the grid run's (``grid.dv_network_SEED``, ``grid.q_spikes``)
OUTPUT_SIZES = (30, 50, 200)
OUTPUT_SIZE_FIELDS = tuple(
    f for n in OUTPUT_SIZES for f in (*(f"dv_{n}_{seed}" for seed in (0, 1, 2)), f"q_spikes_{n}")
)
# docs/spiking-node.md: the default episode (as run ``spiking``) with the direct form
DIRECT_FIELDS = ("first_0.4", "first_0.5")
# docs/spiking-node.md: UT messages through the spiking g against the analytic g, seeds 0, 1, 2,
# the input beliefs of tests/spiking/test_spiking.py (``CASES``: s mean, s covariance, u mean,
# u variance) and its backward message on s_t (mean: s's plus UT_TARGET_SHIFT, covariance
# UT_TARGET_COV I)
UT_CASES = (
    ((-0.5, 0.0), ((1e-4, 0.0), (0.0, 1e-5)), 0.0, 1e12),
    ((-0.9, 0.05), ((1e-3, 0.0), (0.0, 1e-4)), 0.5, 1.0),
    ((0.3, 0.1), ((1e-2, 0.0), (0.0, 1e-3)), -1.0, 0.3),
)
UT_TARGET_SHIFT, UT_TARGET_COV = (0.02, 0.01), 1e-4
UT_FIELDS = ("pointwise_direct_0", "pointwise_network_0", "pointwise_direct", "pointwise_network",
             "cov_pct_direct", "cov_pct_network", "back_pct_direct", "back_pct_network")
# docs/nef.md: rate decoding of one population per case (neurons, domain, function, mean
# removed), its RMSE over the function's span on NEF_POINTS points evenly over the domain, in %,
# the median over the seeds 0 .. NEF_SEEDS - 1; and the mean and span of F_g on [0, 0.8] there
NEF_SEEDS, NEF_POINTS = 10, 1001
NEF_CASES: dict[str, tuple[int, tuple[float, float], str, bool]] = {
    "gravity_left": (300, (-1.2, 0.0), "gravity_force", False),
    "gravity_right": (300, (0.0, 0.8), "gravity_force", False),
    "gravity_right_centred": (300, (0.0, 0.8), "gravity_force", True),
    "friction": (100, (-0.4, 0.4), "friction_force", False),
    "engine": (100, (-3.0, 3.0), "engine_force", False),
}
NEF_FIELDS = (
    "seeds", "points", "gravity_right_mean", "gravity_right_span",
    *(f"{case}{f}" for case in NEF_CASES for f in ("", "_neurons", "_low", "_high")),
)
# docs/neuromorphic.md: the NIR round trip (write_nir, load_nir_function) of the function NIR
# exports (seed 0, tau_ref = 0), both forms, evaluated at NIR_POINTS points (those of
# tests/neuromorphic/test_nir.py) on one BLAS thread: the largest differences of a spike time
# (s) and of a value
NIR_POINTS = 24
NIR_FIELDS = ("points", "spike_s", "value")
# docs/tracing.md: ``rxspike demo --steps 5`` into a pipe, and the last frame of a 12-step
# spiking demo on a DEMO_COLUMNS x DEMO_LINES terminal
DEMO_COLUMNS, DEMO_LINES = 100, 46
DEMO_FIELDS = ("progress", "frame")
# lines of a command's output that are timings (stated with machine and date, not compared)
TIMING_LINES = re.compile(r"^\s*wall time ")
PAGES = ("README.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md")))

_MARKER = re.compile(r"<!-- published: ([\w. ]+?) -->")
_VALUE = re.compile(r"never|[-+]?\d+(?:,\d{3})*(?:\.\d+)?(?:e[-+]\d+)?")
_FENCE = re.compile(r"^(`{3,})[^\n]*\n(.*?)^\1[ \t]*$", re.MULTILINE | re.DOTALL)


@dataclass(frozen=True)
class Marker:
    """One published value of a page: its keys, the text the page prints, where it sits."""

    page: str
    keys: tuple[str, ...]
    text: str
    start: int  # character offsets of ``text`` in the page
    end: int
    block: bool  # the output of a command (a fenced block) rather than one number


def markers(page: str, text: str) -> list[Marker]:
    """The published values of one page (``page`` names it in messages).

    Raises:
        ValueError: a marker not followed by a value, or a block marker without a fence.
    """
    out = []
    for m in _MARKER.finditer(text):
        keys = tuple(m.group(1).split())
        line_start = text.rfind("\n", 0, m.start()) + 1
        line_end = text.find("\n", m.end())
        line_end = len(text) if line_end < 0 else line_end
        own_line = text[line_start:m.start()].strip() == "" and text[m.end():line_end].strip() == ""
        if own_line:
            fence = _FENCE.search(text, line_end)
            if fence is None:
                raise ValueError(f"{page}: <!-- published: {m.group(1)} --> has no block after it")
            out.append(Marker(page, keys, fence.group(2), fence.start(2), fence.end(2), True))
            continue
        value = _VALUE.match(text, m.end())
        if value is None:
            raise ValueError(
                f"{page}: <!-- published: {m.group(1)} --> is not followed by a number"
            )
        out.append(Marker(page, keys, value.group(), value.start(), value.end(), False))
    return out


def _comparable(block: str) -> list[str]:
    return [line for line in block.splitlines() if not TIMING_LINES.match(line)]


def differences(found: Iterable[Marker], fresh: dict[str, str]) -> list[str]:
    """One message per published value that differs from the fresh one (or has no key)."""
    out = []
    for mk in found:
        for key in mk.keys:
            where = f"{mk.page}: <!-- published: {key} -->"
            if key not in fresh:
                out.append(f"{where} names no published value (keys: {sorted(fresh)})")
            elif mk.block and _comparable(mk.text) != _comparable(fresh[key]):
                out.append(f"{where} shows\n{mk.text}but a fresh run prints\n{fresh[key]}")
            elif not mk.block and mk.text != fresh[key]:
                out.append(f"{where} says {mk.text}, a fresh run gives {fresh[key]}")
    return out


def _keep_timings(page_block: str, fresh_block: str) -> str:
    """``fresh_block`` with its timing lines replaced by the page's, in order (a page states
    its timings with the machine and date that gave them)."""
    stated = iter([line for line in page_block.splitlines() if TIMING_LINES.match(line)])
    lines = [
        next(stated, line) if TIMING_LINES.match(line) else line
        for line in fresh_block.splitlines()
    ]
    return "\n".join(lines) + "\n"


def rewritten(text: str, found: Sequence[Marker], fresh: dict[str, str]) -> str:
    """``text`` with every marked value replaced by the fresh value of its (first) key; the
    timing lines of a block stay as the page states them."""
    for mk in sorted(found, key=lambda m: m.start, reverse=True):
        value = fresh[mk.keys[0]]
        if mk.block:
            value = _keep_timings(mk.text, value)
        text = text[: mk.start] + value + text[mk.end :]
    return text


def run_cli(argv: Sequence[str]) -> str:
    """Run ``rxspike ARGV`` in this process; its stdout.

    Raises:
        RuntimeError: the command exited non-zero (its stderr in the message).
    """
    from rxspike.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(list(argv))
    if status != 0:
        raise RuntimeError(f"rxspike {' '.join(argv)} exited {status}: {err.getvalue()}")
    return out.getvalue()


def _step(value: int | None) -> str:
    return "never" if value is None else str(value)


def episode_values(name: str, stdout: str, record: dict) -> dict[str, str]:
    """The published values of one run's episode, as the pages print them (positions to 3
    decimals): :data:`EPISODE_FIELDS`."""
    f = record  # the episode record is flat: series and summary fields side by side
    values = {
        f"{name}.summary": stdout,
        f"{name}.first_0.4": _step(f["first_step_at"]["0.4"]),
        f"{name}.first_0.5": _step(f["first_step_at"]["0.5"]),
        f"{name}.min_x": f"{f['min_position']:.3f}",
        f"{name}.max_x": f"{f['max_position']:.3f}",
        f"{name}.final_x": f"{f['final_position']:.3f}",
        f"{name}.arrival": _step(f["arrival_step"]),
        f"{name}.near_goal": str(f["steps_near_goal"]),
    }
    arrival = f["arrival_step"]
    values[f"{name}.from_arrival"] = "0" if arrival is None else str(record["steps"] - arrival + 1)
    return values


def energy_values(name: str, record_path: Path) -> dict[str, str]:
    """``rxspike energy`` (Loihi, its default chip step) on the episode record at
    ``record_path``: per message (7 sigma points) the counts and estimates docs/neuromorphic.md
    prints (``NAME.energy_FIELD``, :data:`ENERGY_FIELDS`; energies in uJ, mJ, J and nJ as the
    field names say, counts of millions in ``_m``)."""
    energy_path = record_path.with_name("energy.json")
    run_cli(["energy", str(record_path), "--json-out", str(energy_path)])
    report = json.loads(energy_path.read_text())
    counts, msg = report["counts"]["per_message"], report["per_message"]
    spiking, analytic, chip_dt = msg["spiking"], msg["analytic"], report["chip_dt_s"]
    updates_j = spiking["active_updates_j"] + spiking["inactive_updates_j"]
    values = {
        "messages": f"{report['counts']['episode']['evaluations']:,}",
        "p_spikes": f"{counts['input_spikes']:,.0f}",
        "q_spikes": f"{counts['output_spikes']:,.0f}",
        "spikes_uj": f"{spiking['spikes_j'] * 1e6:.3f}",
        "synaptic_m": f"{counts['synaptic_events'] / 1e6:.2f}",
        "synaptic_uj": f"{spiking['synaptic_j'] * 1e6:.1f}",
        "active_m": f"{counts['active_neuron_seconds'] / chip_dt / 1e6:.2f}",
        "inactive_m": f"{counts['inactive_neuron_seconds'] / chip_dt / 1e6:.2f}",
        "active_ns": f"{counts['active_neuron_seconds']:.0f}",
        "inactive_ns": f"{counts['inactive_neuron_seconds']:.0f}",
        "active_uj": f"{spiking['active_updates_j'] * 1e6:.0f}",
        "inactive_uj": f"{spiking['inactive_updates_j'] * 1e6:.0f}",
        "total_uj": f"{spiking['total_j'] * 1e6:.0f}",
        "step_mj": f"{report['per_step']['spiking']['total_j'] * 1e3:.1f}",
        "episode_j": f"{report['episode']['spiking']['total_j']:.2f}",
        "checks": f"{counts['event_checks']:,.0f}",
        "trains": f"{counts['closed_form_trains']:,.0f}",
        "macs": f"{analytic['macs']:.0f}",
        "analytic_nj": f"{analytic['energy_j'] * 1e9:.2f}",
        "updates_pct": f"{100 * updates_j / spiking['total_j']:.0f}",
        "analytic_ratio": f"{round(spiking['total_j'] / analytic['energy_j'], -4):,.0f}",
        "event_chip_uj": f"{(spiking['synaptic_j'] + spiking['spikes_j']) * 1e6:.0f}",
    }
    return {f"{name}.energy_{k}": v for k, v in values.items()}


def _record_values(name: str, record_path: Path, record: dict) -> dict[str, str]:
    """The values of :data:`RECORD_FIELDS` of the run ``name`` (none for most runs)."""
    if name not in RECORD_FIELDS:
        return {}
    positions = record["positions"]  # positions[k - 1]: the state after step k
    low = min(range(len(positions)), key=positions.__getitem__)
    return {
        **energy_values(name, record_path),
        f"{name}.min_step": str(low + 1),
        f"{name}.x_at_30": f"{positions[29]:+.3f}",
    }


def _run_commands(name: str) -> dict[str, str]:
    """The run ``name`` of :data:`RUNS`: the values of its episode (the stdout of the episode
    command as the page shows it, and the fields of its record, ``--json-out``)."""
    *setup, episode = RUNS[name]
    with tempfile.TemporaryDirectory() as tmp:
        for command in setup:
            run_cli([a.format(tmp=tmp) for a in command])
        record_path = Path(tmp) / "episode.json"
        argv = [a.format(tmp=tmp) for a in episode]
        stdout = run_cli([*argv, "--no-progress", "--json-out", str(record_path)])
        record = json.loads(record_path.read_text())
        return {**episode_values(name, stdout, record), **_record_values(name, record_path,
                                                                          record)}


def load_script(folder: str, name: str) -> Any:
    """``FOLDER/NAME.py`` (``examples`` or ``benchmarks``) as a module (its notebook cells and
    its command line, guarded by ``__main__``, do not run)."""
    path = ROOT / folder / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"_{folder}_{name}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def load_example(name: str) -> Any:
    """``examples/NAME.py`` as a module."""
    return load_script("examples", name)


def norse_values() -> dict[str, str]:
    """Norse in the loop (``norse.FIELD``, :data:`NORSE_FIELDS`; on one torch thread): the
    agreement with rxspike's event-driven result of ``benchmarks/norse_loop.py --points
    NORSE_POINTS`` per Norse step (RMSE of v' and the largest difference to 3 digits; RMSE over
    dv's span and the P / Q spike counts against rxspike's, in %; the RMSE over dv's span of
    rxspike's own result against the analytic g at the same points), and an episode of
    :data:`NORSE_STEPS` steps planned through Norse at :data:`NORSE_DT` beside rxspike's own run
    of the same function (messages: evaluations of the transition)."""
    import numpy as np
    import torch

    from rxspike.approx import batched
    from rxspike.mountain_car import build_mountain_car, mountain_car_agent, physics
    from rxspike.mountain_car.experiment import run_mountain_car
    from rxspike.neuromorphic.norse_sim import NorseFunction

    class Counted(NorseFunction):
        """A NorseFunction that counts its evaluations."""

        evaluations = 0

        def evaluate(self, points: Any, *, executor: bool = False) -> dict[str, Any]:
            self.evaluations += 1
            return super().evaluate(points, executor=executor)

    bench = load_script("benchmarks", "norse_loop")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        g = build_mountain_car(seed=0, tau_ref=0.0)
        points = bench.box_points(NORSE_POINTS, 0)
        agreement = bench.agreement(g, points, bench.DTS)
        own_v = g.evaluate(points).values[:, 1]
        analytic_v = batched(physics.transition)(points[:, :2], points[:, 2:])[:, 1]
        norse = Counted(g, NORSE_DT)
        by_norse = run_mountain_car(mountain_car_agent("spiking", transition=norse),
                                    NORSE_STEPS, progress=False)
        by_rxspike = run_mountain_car(mountain_car_agent("spiking", transition=g),
                                      NORSE_STEPS, progress=False)
    finally:
        torch.set_num_threads(threads)
    span = bench.DV_SPAN
    values = {
        "analytic_span_pct": f"{100 * np.sqrt(np.mean((own_v - analytic_v) ** 2)) / span:.2f}",
        "points": str(agreement["points"]),
        "steps": str(NORSE_STEPS),
        "messages": str(norse.evaluations),
        "rxspike_messages": str(by_rxspike.fields["operations"]["episode"]["evaluations"]),
        "final_x": f"{by_norse.fields['final_position']:.4f}",
        "rxspike_final_x": f"{by_rxspike.fields['final_position']:.4f}",
    }
    for label, dt in zip(NORSE_DTS_MS, bench.DTS, strict=True):
        row = agreement["dt"][f"{dt:g}"]
        values.update({
            f"rmse_{label}ms": f"{row['rmse'][1]:.2e}",
            f"span_pct_{label}ms": f"{100 * row['rmse_over_dv_span']:.2f}",
            f"max_{label}ms": f"{max(row['max_abs']):.2e}",
            f"p_pct_{label}ms": f"{100 * row['input_spikes_rel']:.2f}",
            f"q_pct_{label}ms": f"{100 * row['output_spikes_rel']:.2f}",
        })
    return {f"norse.{k}": v for k, v in values.items()}


def _tens(x: float) -> str:
    """``x`` rounded to tens, with thousands separators (``1,360``)."""
    return f"{round(x, -1):,.0f}"


def _one_blas_thread() -> contextlib.AbstractContextManager[object]:
    """One BLAS thread (threadpoolctl, the ``sweep`` extra; without it the BLAS is left as it
    is): the decoder solves and the currents give the same last bits on every run, and a loaded
    2-core host does not spin BLAS threads over 300 x 300 solves."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    limits: contextlib.AbstractContextManager[object] = threadpool_limits(1, user_api="blas")
    return limits


def _accuracy(g: Any, points: Any) -> dict[str, Any]:
    """RMSE over span of the direct form's terms and of dv of both forms of ``g`` at
    ``points`` (x, v, u), the network value of v' (``"v"``, for the refractory rows) and the
    network's output spikes per point."""
    import numpy as np

    from rxspike.mountain_car import physics as mc

    def rel(err: Any, truth: Any) -> float:
        return float(np.sqrt(np.mean(err**2)) / np.ptp(truth))

    x, v, u = points.T
    direct = g.with_form("direct").evaluate(points).terms[:, :, 0]
    network = g.with_form("network").evaluate(points)
    truth = [mc.gravity_force(x), mc.friction_force(v), mc.engine_force(u)]
    dv = mc.velocity_increment(x, v, u)
    right = x >= 0
    return {
        "gravity": rel(direct[:, 0] - truth[0], truth[0]),
        "gravity_right": rel(direct[right, 0] - truth[0][right], truth[0][right]),
        "friction": rel(direct[:, 1] - truth[1], truth[1]),
        "engine": rel(direct[:, 2] - truth[2], truth[2]),
        "dv_direct": rel(direct.sum(axis=1) - dv, dv),
        "dv_network": rel(network.z[:, 0] - dv, dv),
        "v": network.values[:, 1],
        "q_spikes": network.output_spikes / len(points),
    }


def grid_values() -> dict[str, str]:
    """``grid.FIELD`` (:data:`GRID_FIELDS`), in % to 2 decimals: the accuracy of the
    Mountain Car's spiking g on the grid of ``benchmarks/spiking_transition.py`` (each term's
    RMSE over its span on the grid, dv's over dv's), and what dropping the refractory period
    costs (the RMSE of v' against the analytic g over dv's span, 0.396); ``grid.q_spikes``: the
    output population's spikes per grid point (mean over the seeds, to tens);
    ``grid.voltage_redraw``: how far v' moves on the grid (seed 0, network form; the largest
    absolute change, 1 decimal in scientific notation) when the initial voltages are redrawn
    per evaluation (``with_voltage_rng``, a Generator seeded 0)."""
    import numpy as np

    from rxspike.mountain_car import build_mountain_car
    from rxspike.mountain_car.physics import transition
    from rxspike.neuromorphic import without_refractory

    bench = load_script("benchmarks", "spiking_transition")
    points = bench.grid()
    truth_v = transition(points[:, :2], points[:, 2:])[:, 1]
    span = load_script("benchmarks", "energy").DV_SPAN
    values: dict[str, str] = {}
    by_seed = []
    for seed in (0, 1, 2):
        with _one_blas_thread():
            paper = build_mountain_car(seed=seed)
            by_seed.append(_accuracy(paper, points))
            if seed == 0:
                redrawn = paper.with_voltage_rng(np.random.default_rng(0)).evaluate(points)
                moved = np.abs(redrawn.values[:, 1] - by_seed[0]["v"]).max()
                values["voltage_redraw"] = f"{moved:.1e}"
            zero = build_mountain_car(seed=seed, tau_ref=0.0)
            rows = {"2ms": by_seed[-1]["v"],
                    "0": zero.evaluate(points).values[:, 1],
                    "resolved": without_refractory(paper).evaluate(points).values[:, 1]}
        for kind, v in rows.items():
            rmse = np.sqrt(np.mean((v - truth_v) ** 2))
            values[f"refractory_{kind}_{seed}"] = f"{100 * rmse / span:.2f}"
    for term in ACCURACY_TERMS:
        values[term] = f"{100 * by_seed[0][term]:.2f}"
    for seed, r in enumerate(by_seed):
        values[f"dv_network_{seed}"] = f"{100 * r['dv_network']:.2f}"
    values["q_spikes"] = _tens(float(np.mean([r["q_spikes"] for r in by_seed])))
    for term in RANGE_TERMS:
        seeds = [100 * r[term] for r in by_seed]
        values[f"{term}_lo"], values[f"{term}_hi"] = f"{min(seeds):.2f}", f"{max(seeds):.2f}"
    return {f"grid.{k}": v for k, v in values.items()}


def output_size_values() -> dict[str, str]:
    """``output_size.FIELD`` (:data:`OUTPUT_SIZE_FIELDS`): for each of :data:`OUTPUT_SIZES`
    output neurons, dv's RMSE over its span (in % to 2 decimals) of the network form on the
    grid of ``benchmarks/spiking_transition.py`` for the seeds 0, 1, 2, and the output
    population's spikes per grid point (the mean over the seeds, to tens)."""
    import numpy as np

    from rxspike.mountain_car import build_mountain_car
    from rxspike.mountain_car.physics import velocity_increment

    points = load_script("benchmarks", "spiking_transition").grid()
    dv = velocity_increment(*points.T)
    values = {}
    with _one_blas_thread():
        for n in OUTPUT_SIZES:
            spikes = []
            for seed in (0, 1, 2):
                ev = build_mountain_car(seed=seed, n_output=n).evaluate(points)
                rmse = np.sqrt(np.mean((ev.z[:, 0] - dv) ** 2)) / np.ptp(dv)
                values[f"dv_{n}_{seed}"] = f"{100 * rmse:.2f}"
                spikes.append(ev.output_spikes / len(points))
            values[f"q_spikes_{n}"] = _tens(float(np.mean(spikes)))
    return {f"output_size.{k}": v for k, v in values.items()}


def ut_values() -> dict[str, str]:
    """``ut.FIELD`` (:data:`UT_FIELDS`): the UT messages (``rxspike.approx.Unscented``) through
    the Mountain Car's spiking g, for each form against those through the analytic g, over
    :data:`UT_CASES` and the seeds 0, 1, 2: the largest pointwise error of g at the sigma points
    (``pointwise_FORM_0`` for seed 0 alone, ``pointwise_FORM`` over the seeds; 1 decimal in
    scientific notation), and the largest relative (Frobenius) difference, in % to 1 decimal, of
    the forward covariance (``cov_pct_FORM``) and of the backward precisions and weighted means
    on s and u (``back_pct_FORM``; a u flat in both, saturated, is left out as the test does)."""
    import numpy as np

    from rxspike.approx import Unscented, batched
    from rxspike.mountain_car import build_mountain_car
    from rxspike.mountain_car.physics import transition

    def rel(a: Any, b: Any) -> float:
        return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300))

    ut = Unscented()
    target_cov = UT_TARGET_COV * np.eye(2)
    worst: dict[str, float] = dict.fromkeys(UT_FIELDS, 0.0)
    with _one_blas_thread():
        for seed in (0, 1, 2):
            g = build_mountain_car(seed=seed)
            for form in ("direct", "network"):
                f = g.with_form(form)
                for s_mean, s_cov, u_mean, u_var in UT_CASES:
                    means = [np.array(s_mean), np.array([u_mean])]
                    covs = [np.array(s_cov), np.array([[u_var]])]
                    target = np.array(s_mean) + np.array(UT_TARGET_SHIFT)
                    ref = ut.statistics(batched(transition), means, covs)
                    ref_back = ut.backward(ref, mean=target, cov=target_cov)
                    stats = ut.statistics(f, means, covs)
                    back = ut.backward(stats, mean=target, cov=target_cov)
                    pts = stats.points
                    err = float(np.abs(f.evaluate(pts).values
                                       - transition(pts[:, :2], pts[:, 2:])).max())
                    keys = [f"pointwise_{form}", *([f"pointwise_{form}_0"] if seed == 0 else [])]
                    diffs = {key: err for key in keys}
                    diffs[f"cov_pct_{form}"] = 100 * rel(stats.cov_out, ref.cov_out)
                    diffs[f"back_pct_{form}"] = 100 * max(
                        (max(rel(back.precision[k], ref_back.precision[k]),
                             rel(back.xi[k], ref_back.xi[k]))
                         for k in range(2) if np.linalg.norm(ref_back.precision[k]) > 0),
                        default=0.0,
                    )
                    for key, value in diffs.items():
                        worst[key] = max(worst[key], value)
    return {f"ut.{k}": f"{v:.1e}" if k.startswith("pointwise") else f"{v:.1f}"
            for k, v in worst.items()}


def nef_values() -> dict[str, str]:
    """``nef.FIELD`` (:data:`NEF_FIELDS`): for each of :data:`NEF_CASES` the median over the
    seeds 0 .. :data:`NEF_SEEDS` - 1 of the rate decoding's RMSE over the function's span (in %
    to 2 decimals) on :data:`NEF_POINTS` points evenly over the domain, with the case's neurons
    and domain as the page states them; the mean and span of F_g on those points of [0, 0.8]
    (4 decimals); and the number of seeds and points."""
    import numpy as np

    from rxspike.mountain_car import physics
    from rxspike.nef import Ensemble, build_ensemble

    values = {"seeds": str(NEF_SEEDS), "points": str(NEF_POINTS)}
    with _one_blas_thread():
        for case, (neurons, (low, high), force, centred) in NEF_CASES.items():
            term = getattr(physics, force)

            def f(x: Any, term: Callable[[Any], Any] = term) -> Any:
                return term(x[:, 0])

            x = np.linspace(low, high, NEF_POINTS)[:, None]
            y = f(x)
            errors = []
            for seed in range(NEF_SEEDS):
                spec = Ensemble(neurons, domain=(low, high), function=f, remove_mean=centred)
                decoded = build_ensemble(spec, seed=seed).decode_rates(x)[:, 0]
                errors.append(np.sqrt(np.mean((decoded - y) ** 2)) / np.ptp(y))
            values.update({case: f"{100 * np.median(errors):.2f}", f"{case}_neurons": str(neurons),
                           f"{case}_low": f"{low:g}", f"{case}_high": f"{high:g}"})
            if case == "gravity_right":
                values["gravity_right_mean"] = f"{y.mean():.4f}"
                values["gravity_right_span"] = f"{np.ptp(y):.4f}"
    return {f"nef.{k}": v for k, v in values.items()}


def nir_points() -> Any:
    """The :data:`NIR_POINTS` points (x, v, u), shape ``(NIR_POINTS, 3)``, of the round trip
    (tests/neuromorphic/test_nir.py's): uniform over a box wider than every population's
    domain, so that every population and its clipping are exercised."""
    import numpy as np

    rng = np.random.default_rng(5)
    n = NIR_POINTS
    return np.column_stack(
        [rng.uniform(-2.2, 1.4, n), rng.uniform(-0.45, 0.45, n), rng.uniform(-5, 5, n)]
    )


def nir_values() -> dict[str, str]:
    """``nir.FIELD`` (:data:`NIR_FIELDS`): the function NIR exports (seed 0, tau_ref = 0),
    written to a NIR file and read back (``write_nir``, ``load_nir_function``) in both forms,
    each evaluated at :func:`nir_points` on one BLAS thread: the largest difference of a spike
    time (s) and of a value (1 decimal in scientific notation)."""
    import numpy as np

    from rxspike.mountain_car import build_mountain_car
    from rxspike.neuromorphic import load_nir_function, to_nir, write_nir

    points = nir_points()
    spike_s = value = 0.0
    with _one_blas_thread(), tempfile.TemporaryDirectory() as tmp:
        g = build_mountain_car(seed=0, tau_ref=0.0)
        for form in ("network", "direct"):
            f = g.with_form(form)
            path = Path(tmp) / f"{form}.nir"
            write_nir(to_nir(f), path)
            a, b = f.evaluate(points), load_nir_function(path).evaluate(points)
            for pa, pb in zip(a.spikes, b.spikes, strict=True):
                if not np.array_equal(pa.trains.counts, pb.trains.counts):
                    raise RuntimeError(f"the round trip changed {pa.population}'s spike counts")
                if pa.trains.times.size:
                    spike_s = max(spike_s, float(np.abs(pa.trains.times - pb.trains.times).max()))
            value = max(value, float(np.abs(a.values - b.values).max()))
    return {"nir.points": str(NIR_POINTS), "nir.spike_s": f"{spike_s:.1e}",
            "nir.value": f"{value:.1e}"}


def direct_values() -> dict[str, str]:
    """``direct.FIELD`` (:data:`DIRECT_FIELDS`): the spiking agent of the default episode (seed
    0, horizon 20, goal 0.5, 100 steps) with its transition in the direct form."""
    from rxspike.mountain_car import mountain_car_agent
    from rxspike.mountain_car.experiment import run_mountain_car

    agent = mountain_car_agent("spiking", seed=0, spiking_options={"form": "direct"})
    first = run_mountain_car(agent, 100, progress=False).fields["first_step_at"]
    return {"direct.first_0.4": _step(first["0.4"]), "direct.first_0.5": _step(first["0.5"])}


_ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


def demo_values() -> dict[str, str]:
    """``demo.progress``: the output of ``rxspike demo --steps 5`` into a pipe; ``demo.frame``:
    the last frame a 12-step spiking demo draws on a terminal of :data:`DEMO_COLUMNS` x
    :data:`DEMO_LINES` (the text of the screen, trailing blanks removed)."""
    from rxspike.mountain_car.demo import run_demo

    progress = run_cli(["demo", "--steps", "5"])
    screen = io.StringIO()
    run_demo(12, "spiking", stream=screen, live=True, width=DEMO_COLUMNS, height=DEMO_LINES)
    # each redraw starts by moving the cursor back over the previous frame ("\x1b[2K" erases a
    # line): the last frame is the text after the last erase
    last = _ANSI.sub("", screen.getvalue().rsplit("\x1b[2K", 1)[-1])
    frame = "\n".join(line.rstrip() for line in last.splitlines()).strip("\n") + "\n"
    return {"demo.progress": progress, "demo.frame": frame}


@dataclass(frozen=True)
class Scripted:
    """A run that is no list of commands: its fields, the modules it needs, what makes it."""

    fields: tuple[str, ...]
    needs: tuple[str, ...]
    make: Callable[[], dict[str, str]]


SCRIPTED: dict[str, Scripted] = {
    "norse": Scripted(NORSE_FIELDS, ("torch", "norse", "nir"), norse_values),
    "grid": Scripted(GRID_FIELDS, (), grid_values),
    "direct": Scripted(DIRECT_FIELDS, (), direct_values),
    "output_size": Scripted(OUTPUT_SIZE_FIELDS, (), output_size_values),
    "ut": Scripted(UT_FIELDS, (), ut_values),
    "nef": Scripted(NEF_FIELDS, (), nef_values),
    # its values are last bits: another BLAS thread count gives others
    "nir": Scripted(NIR_FIELDS, ("nir", "threadpoolctl"), nir_values),
    "demo": Scripted(DEMO_FIELDS, ("rich",), demo_values),
}
# modules a run of RUNS needs beyond rxspike's own dependencies
_RUN_NEEDS = {"tau_ref_0": ("nir",)}


def run_names() -> tuple[str, ...]:
    """Every run whose values the pages publish: :data:`RUNS`, then :data:`SCRIPTED`."""
    return (*RUNS, *SCRIPTED)


def run_keys(name: str) -> set[str]:
    """The keys the run ``name`` gives (without running it)."""
    fields = SCRIPTED[name].fields if name in SCRIPTED else (
        *EPISODE_FIELDS, *RECORD_FIELDS.get(name, ()))
    return {f"{name}.{field}" for field in fields}


def needs(name: str) -> tuple[str, ...]:
    """The modules the run ``name`` imports beyond rxspike's own dependencies (an extra)."""
    return SCRIPTED[name].needs if name in SCRIPTED else _RUN_NEEDS.get(name, ())


def fresh_run(name: str) -> dict[str, str]:
    """Rerun the run ``name``; its published values by key (exactly :func:`run_keys`)."""
    return SCRIPTED[name].make() if name in SCRIPTED else _run_commands(name)


def published_keys() -> set[str]:
    """Every key :func:`fresh_values` gives (without running anything)."""
    return set().union(*(run_keys(name) for name in run_names())) | {"tests.collected"}


def start_collecting() -> subprocess.Popen:
    """``pytest --collect-only -q`` of the whole suite, started (read it with
    :func:`collected`); it runs while the episodes run."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
         str(ROOT / "tests")],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )


def collected(proc: subprocess.Popen) -> str:
    """The number of tests the suite collects, from a :func:`start_collecting` process.

    Raises:
        RuntimeError: collection failed, or skipped whole modules (an extra such as ``nir``,
            or torch, is missing here, so the count is not the suite's).
    """
    out, _ = proc.communicate(timeout=900)
    last = out.strip().splitlines()[-1] if out.strip() else ""
    m = re.fullmatch(r"(\d+) tests? collected in .*", last)
    # a module skipped at collection is listed ("SKIPPED [1] tests/...") above a plain count
    skipped = "skipped" in last or re.search(r"^SKIPPED \[\d+\]", out, re.M) is not None
    if proc.returncode != 0 or m is None or skipped:
        raise RuntimeError(f"pytest --collect-only did not give a plain count: {last!r}")
    return m.group(1)


def fresh_values(names: Iterable[str] | None = None, *, tests: bool = True) -> dict[str, str]:
    """Rerun the runs ``names`` (default: all, :func:`run_names`) and count the tests; every
    published value by key."""
    proc = start_collecting() if tests else None
    values: dict[str, str] = {}
    try:
        for name in run_names() if names is None else names:
            values.update(fresh_run(name))
        if proc is not None:
            values["tests.collected"] = collected(proc)
    finally:
        if proc is not None and proc.poll() is None:  # a run failed: no count is wanted
            proc.kill()
            proc.wait()
    return values


def page_markers(read: Callable[[str], str] | None = None) -> list[Marker]:
    """The published values of README.md and every docs/*.md."""
    read = read or (lambda page: (ROOT / page).read_text())
    return [mk for page in PAGES for mk in markers(page, read(page))]


def write_pages(fresh: dict[str, str]) -> list[str]:
    """Write ``fresh`` into the pages (atomically); the pages changed."""
    from rxspike._atomic import atomic_write_text

    changed = []
    for page in PAGES:
        text = (ROOT / page).read_text()
        new = rewritten(text, markers(page, text), fresh)
        if new != text:
            atomic_write_text(ROOT / page, new)
            changed.append(page)
    return changed


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--check", action="store_true", help="compare the pages, exit 1 on a "
                      "difference")
    mode.add_argument("--write", action="store_true", help="write the fresh values into the "
                      "pages and redraw figure 3")
    args = parser.parse_args()
    found = page_markers()
    fresh = fresh_values()
    if args.check:
        diffs = differences(found, fresh)
        print("\n".join(diffs) if diffs else f"{len(found)} published values up to date")
        return 1 if diffs else 0
    if args.write:
        unknown = [d for d in differences(found, fresh) if "names no published value" in d]
        if unknown:
            print("\n".join(unknown), file=sys.stderr)
            return 1
        for page in write_pages(fresh):
            print(f"wrote {page}")
        mc = load_example("mountain_car")
        fig = mc.figure3(mc.reference_and_spiking(goal=0.5, horizon=20, steps=100, seed=0), 0.5)
        mc.save_with_data(fig, FIG3)
        print(f"wrote {FIG3.relative_to(ROOT)} and its plotted data")
        return 0
    print(json.dumps(fresh, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
