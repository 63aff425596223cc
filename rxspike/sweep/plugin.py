"""The worker plugin of a sweep (imports :mod:`distributed`, so it is loaded only on Dask)."""

from __future__ import annotations

from distributed import WorkerPlugin

__all__ = ["EpisodeImports"]


class EpisodeImports(WorkerPlugin):
    """Import the episode's application modules (agent, environment, runner) when a worker
    joins, so that no episode pays for the imports. numba kernels are still loaded from the
    disk cache (or compiled) by the worker's first episode that needs them, which its row
    records."""

    name = "rxspike-sweep-imports"

    def setup(self, worker: object) -> None:
        from rxspike.sweep.episode import accepted_parameters

        accepted_parameters()  # imports rxspike.mountain_car, gymnasium and the runner
