"""Bounded memory (issue 22, deliverable 4): disposed graphs leave nothing behind.

What nodes compute once from their frozen parameters (validation marks, ``Q^-1`` and ``log det Q``
of the free energy, ``A^T Q^-1`` of a point-mass observation) is kept only as long as those
parameter arrays live. Oracle: ``tracemalloc``'s traced memory after a full collection.
"""

from __future__ import annotations

import gc
import tracemalloc

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from rxspike import Gaussian
from rxspike.models.state_space import FilterSlice

DIM = 50
GRAPHS = 1000
FLAT_BYTES = 1_000_000  # "flat": growth from the 10% mark to the end


def _run_one(seed: int) -> None:
    """Build a 50-D filter slice with its own A, Q, C, R (free energy subscribed), step it on
    one observation and dispose of it."""
    rng = np.random.default_rng([22, seed])
    A = np.eye(DIM) + 0.01 * rng.standard_normal((DIM, DIM))
    M = 0.1 * rng.standard_normal((DIM, DIM))
    Q = M @ M.T + np.eye(DIM)
    C = np.eye(DIM) + 0.01 * rng.standard_normal((DIM, DIM))
    R = (1.0 + rng.random()) * np.eye(DIM)
    filt = FilterSlice(A, Q, C, R, Gaussian(np.zeros(DIM), np.eye(DIM)), free_energy=True)
    filt.step(rng.standard_normal(DIM))
    assert filt.free_energy is not None and np.isfinite(filt.free_energy)
    filt.dispose()


@pytest.mark.slow  # the size: ~20 s of CPU (1,000 graphs under tracemalloc)
def test_disposed_50d_graphs_leave_traced_memory_flat() -> None:
    """1,000 built, stepped and disposed 50-D graphs with distinct parameters: traced memory
    grows by at most 1 MB from the 10% mark to the end (each graph's parameters alone are
    ~80 kB, so keeping them would show as ~70 MB)."""
    with threadpool_limits(1):  # 50x50 LAPACK calls: threads only contend on a loaded host
        _run_one(GRAPHS)  # imports, compiled kernels and first-use tables outside the trace
        gc.collect()
        tracemalloc.start()
        try:
            mark = None
            for seed in range(GRAPHS):
                _run_one(seed)
                if seed == GRAPHS // 10:
                    gc.collect()
                    mark = tracemalloc.get_traced_memory()[0]
            gc.collect()
            end = tracemalloc.get_traced_memory()[0]
        finally:
            tracemalloc.stop()
    assert mark is not None
    growth = end - mark
    print(f"\ntraced memory: {mark / 1e6:.3f} MB at 10%, {end / 1e6:.3f} MB at the end")
    assert growth <= FLAT_BYTES, f"traced memory grew by {growth / 1e6:.2f} MB"
