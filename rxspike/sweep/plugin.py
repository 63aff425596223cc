"""The worker plugin of a sweep (imports :mod:`distributed`, so it is loaded only on Dask)."""

from __future__ import annotations

import sys

from distributed import WorkerPlugin

from rxspike._jit import announce_compilation
from rxspike.sweep.application import Application

__all__ = ["EpisodeImports"]


class EpisodeImports(WorkerPlugin):
    """Run the application's ``setup`` (its imports: environment, agent, runner) when a worker
    joins, so that no episode pays for the imports. numba kernels are still loaded from the
    disk cache (or compiled) by the worker's first episode that needs them, which its row
    records; a worker that compiles says so on its stderr first."""

    def __init__(self, application: Application) -> None:
        self.application = application
        self.name = f"rxspike-sweep-imports-{application.name}"

    def setup(self, worker: object) -> None:
        announce_compilation(_compiling_notice)
        self.application.setup()


def _compiling_notice() -> None:
    print(
        "rxspike sweep worker: compiling numba kernels (first run only)...",
        file=sys.stderr,
        flush=True,
    )
