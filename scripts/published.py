"""Every number README.md and docs/*.md publish about a run, made by rerunning the run.

    python scripts/published.py            # the fresh values, as JSON on stdout
    python scripts/published.py --check    # compare the pages with fresh values (1: some differ)
    python scripts/published.py --write    # write the fresh values into the pages, and figure 3

A page marks a published value with an HTML comment right before it, invisible when rendered:
``step <!-- published: spiking.first_0.5 -->20``. One marker may name several keys that must
all have that value (``<!-- published: reference_T50.first_0.5 spiking_T50.first_0.5 -->49``).
A marker on a line of its own publishes the output of a command: the fenced block after it
(its timing lines, ``wall time``, are stated, not compared). Figure 3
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
# lines of a command's output that are timings (stated with machine and date, not compared)
TIMING_LINES = re.compile(r"^\s*wall time ")
PAGES = ("README.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md")))

_MARKER = re.compile(r"<!-- published: ([\w. ]+?) -->")
_VALUE = re.compile(r"never|[-+]?\d+(?:,\d{3})*(?:\.\d+)?")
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


def run(name: str) -> tuple[str, dict]:
    """The run ``name`` of :data:`RUNS`: the episode command's stdout (as the page shows it)
    and its episode record (``--json-out``)."""
    *setup, episode = RUNS[name]
    with tempfile.TemporaryDirectory() as tmp:
        for command in setup:
            run_cli([a.format(tmp=tmp) for a in command])
        record_path = Path(tmp) / "episode.json"
        argv = [a.format(tmp=tmp) for a in episode]
        stdout = run_cli([*argv, "--no-progress", "--json-out", str(record_path)])
        return stdout, json.loads(record_path.read_text())


def _step(value: int | None) -> str:
    return "never" if value is None else str(value)


def episode_values(name: str, stdout: str, record: dict) -> dict[str, str]:
    """The published values of one run, as the pages print them (positions to 3 decimals)."""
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


def published_keys() -> set[str]:
    """Every key :func:`fresh_values` gives (without running anything)."""
    fields = ("summary", "first_0.4", "first_0.5", "min_x", "max_x", "final_x", "arrival",
              "near_goal", "from_arrival")
    return {f"{name}.{field}" for name in RUNS for field in fields} | {"tests.collected"}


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
    if proc.returncode != 0 or m is None or "skipped" in last:
        raise RuntimeError(f"pytest --collect-only did not give a plain count: {last!r}")
    return m.group(1)


def fresh_values(names: Iterable[str] = RUNS, *, tests: bool = True) -> dict[str, str]:
    """Rerun the runs ``names`` (and count the tests); every published value by key."""
    proc = start_collecting() if tests else None
    values: dict[str, str] = {}
    for name in names:
        values.update(episode_values(name, *run(name)))
    if proc is not None:
        values["tests.collected"] = collected(proc)
    return values


def load_example(name: str) -> object:
    """``examples/NAME.py`` as a module (its notebook cells guarded by ``__main__`` do not
    run)."""
    path = ROOT / "examples" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"_example_{name}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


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
