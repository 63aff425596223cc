"""Experiment sweeps: seeds x settings, every episode a Dask task, resumable, rows on disk.

:class:`Grid` describes the episodes (from TOML or command-line settings), an
:class:`Application` says what one episode is (each application ships its own),
:func:`run_sweep` runs them (a ``distributed.LocalCluster`` by default, an existing scheduler,
or serially) into a results folder, :func:`read_rows` reads the rows back and
:mod:`rxspike.sweep.report` summarises them. Dask ``distributed`` is the ``sweep`` extra and
is imported only when a sweep runs on it. See ``docs/sweeps.md``.
"""

from __future__ import annotations

from rxspike.sweep.application import Application, load_application
from rxspike.sweep.episode import actions_hash, episode_row
from rxspike.sweep.execute import SweepOutcome, run_sweep
from rxspike.sweep.grid import Grid, parse_values, row_key
from rxspike.sweep.results import read_rows, write_summary

__all__ = [
    "Application",
    "Grid",
    "SweepOutcome",
    "actions_hash",
    "episode_row",
    "load_application",
    "parse_values",
    "read_rows",
    "row_key",
    "run_sweep",
    "write_summary",
]
