"""Sweep results on disk: rows as JSON lines (``OUT/rows.jsonl``) and a CSV summary.

Rows are appended one line each as episodes finish and flushed at once, so a sweep that is
stopped keeps every finished row. A torn last line (the process killed mid-write) is dropped
with a warning when the folder is opened again (and removed from the file, atomically, when
it is opened to write); the CSV summary is written atomically.
"""

from __future__ import annotations

import csv
import json
import warnings
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from rxspike._atomic import atomic_open
from rxspike.errors import DamagedFileWarning

__all__ = ["ROWS_FILE", "SUMMARY_FILE", "RowStore", "read_rows", "write_summary"]

ROWS_FILE = "rows.jsonl"
"""The name of a sweep's append-only rows file (one JSON row per episode) in its directory."""
SUMMARY_FILE = "summary.csv"
"""The name of a sweep's summary (one CSV row per setting) in its directory."""

_METRICS = (
    "status",
    "steps_run",
    "first_step_at_goal",
    "first_step_at_0.4",
    "first_step_at_0.5",
    "min_position",
    "max_position",
    "final_position",
    "steps_in_goal_band",
    "wall_s",
    "task_s",
    "cpu_s",
    "evaluations",
    "spikes",
    "actions_sha256",
    "worker",
    "numba_compiled",
    "rxspike_version",
    "error",
)


def _row_problem(row: object) -> str | None:
    """Why ``row`` (a decoded line) is not a sweep row, or None."""
    if not isinstance(row, dict):
        return "is not a JSON object"
    if not isinstance(row.get("key"), str):
        return "has no string 'key'"
    if not isinstance(row.get("parameters", {}), dict):
        return "has 'parameters' that are not a table"
    if not isinstance(row.get("status", ""), str):
        return "has a 'status' that is not a string"
    return None


def _parse(path: Path) -> tuple[list[dict[str, Any]], list[str]]:
    """(rows, problems): the rows of the complete, valid lines, and one sentence per line
    that had to be dropped (a torn last line, a line that is not a row)."""
    rows: list[dict[str, Any]] = []
    problems: list[str] = []
    if not path.exists():
        return rows, problems
    with path.open("rb") as fh:
        for number, line in enumerate(fh, start=1):
            if not line.endswith(b"\n"):
                problems.append(f"line {number} is torn (a run stopped while writing it)")
                break
            try:
                row = json.loads(line.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
                problems.append(f"line {number} is not JSON ({type(exc).__name__})")
                continue
            problem = _row_problem(row)
            if problem is None:
                rows.append(row)
            else:
                problems.append(f"line {number} {problem}")
    return rows, problems


def _warn(path: Path, problems: list[str], what: str) -> None:
    if problems:
        shown = "; ".join(problems[:3]) + ("; ..." if len(problems) > 3 else "")
        warnings.warn(
            f"{path}: {what} {len(problems)} line(s): {shown}", DamagedFileWarning, stacklevel=3
        )


def read_rows(folder: str | Path) -> list[dict[str, Any]]:
    """The rows of a results folder, one per key (the last written wins), in file order. A
    torn last line and lines that are not rows are skipped with a
    :class:`~rxspike.errors.DamagedFileWarning` naming the file and the lines.

    Raises:
        FileNotFoundError: the folder has no ``rows.jsonl``.
    """
    path = Path(folder) / ROWS_FILE
    if not path.exists():
        raise FileNotFoundError(f"{folder}: no {ROWS_FILE} (not a sweep results folder?)")
    rows, problems = _parse(path)
    _warn(path, problems, "skipped")
    return list({row["key"]: row for row in rows}.values())


class RowStore:
    """Append-only row file of one results folder.

    Opening it drops torn or unreadable lines and, with ``drop_failed``, the error rows (so
    that they run again); the file is rewritten atomically in that case.
    """

    def __init__(self, folder: str | Path, drop_failed: bool = False) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / ROWS_FILE
        rows, problems = _parse(self.path)
        _warn(self.path, problems, "dropped")
        kept = list({row["key"]: row for row in rows}.values())
        if drop_failed:
            kept = [row for row in kept if row.get("status") == "ok"]
        if problems or len(kept) != len(rows):
            with atomic_open(self.path, "w", encoding="utf-8") as fh:
                fh.writelines(json.dumps(row) + "\n" for row in kept)
        self.rows = {row["key"]: row for row in kept}
        self._fh = self.path.open("a", encoding="utf-8")

    def __contains__(self, key: str) -> bool:
        return key in self.rows

    def append(self, row: dict[str, Any]) -> None:
        """Write one row (it must have a ``key`` not yet in the file) and flush it."""
        if row["key"] in self.rows:
            raise ValueError(f"row {row['key']} is already in {self.path}")
        self._fh.write(json.dumps(row) + "\n")
        self._fh.flush()
        self.rows[row["key"]] = row

    def close(self) -> None:
        """Close the file (the rows stay readable through :attr:`rows`)."""
        self._fh.close()

    def __enter__(self) -> RowStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_NOT_COLUMNS = {"key", "parameters", "first_step_at", "traceback"}


def _cell(value: Any) -> Any:
    return json.dumps(value) if isinstance(value, (dict, list)) else value


def _columns(names: list[str], extras: list[str]) -> tuple[list[str], dict[str, str]]:
    """(header, column of each metric and extra field): a field whose name is taken by a
    parameter (e.g. ``goal``, ``horizon``: set as parameters and reported by the run) is the
    column ``run_<name>``."""
    header = ["key", *names]
    column = {}
    for name in [*_METRICS, *extras]:
        label = name
        while label in header:
            label = f"run_{label}"
        header.append(label)
        column[name] = label
    return header, column


def _flat(
    row: dict[str, Any], names: list[str], extras: list[str], column: dict[str, str]
) -> dict[str, Any]:
    params = row.get("parameters", {})
    out: dict[str, Any] = {"key": row.get("key")}
    for name in names:
        out[name] = _cell(params.get(name))
    first = row.get("first_step_at") or {}
    for metric in _METRICS:
        if metric.startswith("first_step_at_") and metric != "first_step_at_goal":
            out[column[metric]] = first.get(metric.removeprefix("first_step_at_"))
        else:
            out[column[metric]] = row.get(metric)
    for name in extras:
        out[column[name]] = _cell(row.get(name))
    return out


def write_summary(rows: Iterable[dict[str, Any]], path: str | Path) -> Path:
    """Write one CSV line per row: the key, every parameter, the main metrics, then every other
    field of the rows (sorted by name; dicts and lists as JSON). Column names are unique: a
    field named like a parameter is the column ``run_<name>`` (the run's value; the parameter
    is the value asked for). Returns the path."""
    rows = list(rows)
    names = sorted({name for row in rows for name in row.get("parameters", {})})
    extras = sorted({k for row in rows for k in row} - _NOT_COLUMNS - set(_METRICS))
    header, column = _columns(names, extras)
    path = Path(path)
    with atomic_open(path, "w", encoding="utf-8", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=header)
        writer.writeheader()
        for row in rows:
            writer.writerow(_flat(row, names, extras, column))
    return path
