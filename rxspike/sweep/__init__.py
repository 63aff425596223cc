"""Experiment sweeps: seeds x settings, every episode a Dask task, resumable, rows on disk.

:class:`Grid` describes the episodes (from TOML or command-line settings), :func:`run_sweep`
runs them (a ``distributed.LocalCluster`` by default, an existing scheduler, or serially) into
a results folder, :func:`read_rows` reads the rows back and :mod:`rxspike.sweep.report`
summarises them. Dask ``distributed`` is the ``sweep`` extra and is imported only when a sweep
runs on it. See ``docs/sweeps.md``.
"""

from __future__ import annotations

from rxspike.sweep.episode import accepted_parameters, actions_hash, episode_row
from rxspike.sweep.execute import SweepOutcome, run_sweep
from rxspike.sweep.grid import Grid, parse_values, row_key
from rxspike.sweep.results import read_rows, write_summary

__all__ = [
    "Grid",
    "SweepOutcome",
    "accepted_parameters",
    "actions_hash",
    "episode_row",
    "parse_values",
    "read_rows",
    "row_key",
    "run_sweep",
    "write_summary",
]
