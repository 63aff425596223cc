"""Summaries of a results folder: success rate per setting, and plots against each parameter.

An episode *succeeds* when it reached its goal (``first_step_at_goal`` is a step); an error
row counts as a failure. The *time to goal* is ``first_step_at_goal`` in steps, averaged
over the successful episodes. A *setting* is one combination of the swept parameters other
than the seeds (``seed``, ``build_seed``): the seeds are the repetitions of a setting.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rxspike._plotting import save_figure

__all__ = [
    "SEED_PARAMETERS",
    "SettingStats",
    "error_lines",
    "plot_report",
    "print_report",
    "setting_stats",
    "swept_parameters",
]

SEED_PARAMETERS = ("seed", "build_seed")
"""Parameters whose values are repetitions of one setting, not settings."""


def _canon(value: Any) -> str:
    return json.dumps(value, sort_keys=True)


def swept_parameters(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Parameter names with more than one value among ``rows`` (absent counts as a value),
    in order of first appearance."""
    names: dict[str, None] = {}
    for row in rows:
        names.update(dict.fromkeys(row["parameters"]))
    return [n for n in names if len({_canon(r["parameters"].get(n)) for r in rows}) > 1]


@dataclass(frozen=True)
class SettingStats:
    """One setting: its ``values`` (name -> value of the swept non-seed parameters), the
    number of ``episodes``, ``errors`` and ``successes``, ``success_rate`` in [0, 1] and
    ``mean_time_to_goal`` (steps, None without a success)."""

    values: dict[str, Any]
    episodes: int
    errors: int
    successes: int
    success_rate: float
    mean_time_to_goal: float | None


def _stats(values: dict[str, Any], rows: list[dict[str, Any]]) -> SettingStats:
    times = [r["first_step_at_goal"] for r in rows if r.get("first_step_at_goal") is not None]
    return SettingStats(
        values=values,
        episodes=len(rows),
        errors=sum(r.get("status") != "ok" for r in rows),
        successes=len(times),
        success_rate=len(times) / len(rows),
        mean_time_to_goal=float(np.mean(times)) if times else None,
    )


def setting_stats(
    rows: Sequence[dict[str, Any]], by: Sequence[str] | None = None
) -> list[SettingStats]:
    """Statistics per combination of the parameters ``by`` (default: the swept parameters
    other than :data:`SEED_PARAMETERS`), sorted by their values (numbers first)."""
    if by is None:
        by = [n for n in swept_parameters(rows) if n not in SEED_PARAMETERS]
    groups: dict[str, tuple[dict[str, Any], list[dict[str, Any]]]] = {}
    for row in rows:
        values = {n: row["parameters"].get(n) for n in by}
        groups.setdefault(_canon(values), (values, []))[1].append(row)
    stats = [_stats(values, members) for values, members in groups.values()]
    return sorted(stats, key=lambda s: [_order(s.values[n]) for n in by])


def _order(value: Any) -> tuple[int, float, str]:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return (0, float(value), "")
    return (1, 0.0, _canon(value))


def _text(value: Any) -> str:
    return json.dumps(value) if isinstance(value, (dict, list)) else str(value)


def print_report(rows: Sequence[dict[str, Any]], console: Any = None) -> list[SettingStats]:
    """Print the success table (one line per setting) with rich and, when some episodes
    failed, a table of their errors (each distinct first line of an error, how many episodes
    gave it and the parameters of the first); returns the statistics."""
    from rich.console import Console
    from rich.table import Table

    stats = setting_stats(rows)
    names = list(stats[0].values) if stats else []
    table = Table(title=f"{len(rows)} episodes, {len(stats)} settings")
    for name in names:
        table.add_column(name)
    for header in ("episodes", "errors", "successes", "success rate", "mean time to goal"):
        table.add_column(header, justify="right")
    for s in stats:
        time_to_goal = "-" if s.mean_time_to_goal is None else f"{s.mean_time_to_goal:.1f}"
        table.add_row(
            *(_text(s.values[n]) for n in names),
            str(s.episodes),
            str(s.errors),
            str(s.successes),
            f"{s.success_rate:.0%}",
            time_to_goal,
        )
    console = console or Console()
    console.print(table)
    messages: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        if row.get("status") != "ok":
            messages.setdefault(_one_line(row.get("error")), []).append(row)
    if messages:
        errors = Table(title=f"errors: {sum(map(len, messages.values()))} episode(s)")
        for header in ("episodes", "error", "first episode"):
            errors.add_column(header, justify="right" if header == "episodes" else "left")
        for text, members in messages.items():
            errors.add_row(str(len(members)), text, _parameter_text(members[0]["parameters"]))
        console.print(errors)
    return stats


def _one_line(text: Any) -> str:
    lines = [line.strip() for line in str(text).splitlines() if line.strip()]
    return lines[0] if lines else "(no message)"


def _parameter_text(parameters: dict[str, Any]) -> str:
    return " ".join(f"{k}={_text(v)}" for k, v in parameters.items()) or "(no parameters)"


def error_lines(rows: Sequence[dict[str, Any]], limit: int = 3) -> list[str]:
    """One line for each of the first ``limit`` error rows: the episode's parameters and the
    first line of its error; then, if there are more, how many more."""
    failed = [r for r in rows if r.get("status") != "ok"]
    out = [
        f"{_parameter_text(r.get('parameters', {}))}: {_one_line(r.get('error'))}"
        for r in failed[:limit]
    ]
    if len(failed) > limit:
        out.append(f"... and {len(failed) - limit} more error row(s)")
    return out


def _numeric(values: list[Any]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def plot_report(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """Save one row of two panels per swept non-seed parameter: success rate and mean time
    to goal against that parameter (pooled over the others; one line per controller when the
    controller is swept too; a logarithmic axis, linear around 0, for non-negative numbers
    spanning a factor of 10 or more). Needs matplotlib (the ``plot`` extra).

    Raises:
        ImportError: matplotlib is missing (with the install hint).
        ValueError: no parameter other than the seeds is swept.
    """
    try:
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise ImportError(
            "the sweep plot needs matplotlib: install it with `pip install rxspike[plot]`"
        ) from exc
    params = [n for n in swept_parameters(rows) if n not in SEED_PARAMETERS]
    if not params:
        raise ValueError("sweep report: only seeds vary, there is no parameter to plot against")
    fig = Figure(figsize=(9, 3 * len(params)), constrained_layout=True)
    axes = np.atleast_2d(fig.subplots(len(params), 2, squeeze=False))
    for (ax_rate, ax_time), name in zip(axes, params, strict=True):
        series = "controller" if "controller" in params and name != "controller" else None
        for stats_by in _series(rows, name, series):
            label, points = stats_by
            xs = [p.values[name] for p in points]
            x: np.ndarray
            if _numeric(xs):
                order = np.argsort(xs)
                x = np.asarray(xs, dtype=np.float64)[order]
                points = [points[i] for i in order]
            else:
                x = np.arange(len(xs))
                for ax in (ax_rate, ax_time):
                    ax.set_xticks(x, [_text(v) for v in xs])
                    ax.set_xlim(-0.5, len(xs) - 0.5)
            rate = [p.success_rate for p in points]
            ttg = [np.nan if p.mean_time_to_goal is None else p.mean_time_to_goal for p in points]
            line = "-" if _numeric(xs) else "none"  # no lines between categories
            ax_rate.plot(x, rate, marker="o", linestyle=line, label=label)
            ax_time.plot(x, ttg, marker="o", linestyle=line, label=label)
        for ax, ylabel in ((ax_rate, "success rate"), (ax_time, "mean time to goal (steps)")):
            ax.set_xlabel(name)
            ax.set_ylabel(ylabel)
            if series is not None:
                ax.legend(loc="best")
        ax_rate.set_ylim(-0.05, 1.05)
        values = [r["parameters"].get(name) for r in rows]
        if _numeric(values) and min(values) >= 0 and max(values) >= 10 * _min_positive(values):
            for ax in (ax_rate, ax_time):
                ax.set_xscale("symlog", linthresh=_min_positive(values))
    path = Path(path)
    save_figure(fig, path)
    return path


def _min_positive(values: list[float]) -> float:
    positive = [v for v in values if v > 0]
    return min(positive) if positive else 1.0


def _series(
    rows: Sequence[dict[str, Any]], name: str, series: str | None
) -> list[tuple[str | None, list[SettingStats]]]:
    if series is None:
        return [(None, setting_stats(rows, [name]))]
    out: list[tuple[str | None, list[SettingStats]]] = []
    for value in dict.fromkeys(_canon(r["parameters"].get(series)) for r in rows):
        members = [r for r in rows if _canon(r["parameters"].get(series)) == value]
        out.append((f"{series}={json.loads(value)}", setting_stats(members, [name])))
    return out
