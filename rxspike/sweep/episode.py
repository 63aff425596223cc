"""One sweep episode: an application and a parameters dict in, one result row (a JSON-ready dict)
out.

The application (:class:`~rxspike.sweep.application.Application`) runs the episode and returns
its fields; this module adds what every row has (the parameters, the status, the timings, the
numba cache use, the version) and turns an episode that raises into an error row.
"""

from __future__ import annotations

import contextlib
import hashlib
import sys
import time
import traceback
from collections.abc import Sequence
from typing import Any

import numpy as np

from rxspike._interrupts import caused_by_interrupt
from rxspike._version import __version__
from rxspike.sweep.application import Application

__all__ = ["actions_hash", "episode_row", "error_row"]


def _dispatchers() -> list[Any]:
    """numba dispatchers defined in the loaded rxspike modules."""
    try:
        from numba.core.dispatcher import Dispatcher
    except ImportError:
        return []
    found = {}
    for name, module in list(sys.modules.items()):
        if module is None or not name.startswith("rxspike"):
            continue
        for value in list(vars(module).values()):
            if isinstance(value, Dispatcher):
                found[id(value)] = value
    return list(found.values())


def _numba_counts() -> dict[int, tuple[int, int]]:
    """Per dispatcher: (signatures compiled from source, signatures loaded from the disk cache)."""
    out = {}
    for d in _dispatchers():
        stats = d.stats
        out[id(d)] = (sum(stats.cache_misses.values()), sum(stats.cache_hits.values()))
    return out


def _numba_delta(before: dict[int, tuple[int, int]]) -> tuple[int, int]:
    compiled = loaded = 0
    for ident, (misses, hits) in _numba_counts().items():
        m0, h0 = before.get(ident, (0, 0))
        compiled += misses - m0
        loaded += hits - h0
    return compiled, loaded


def _one_blas_thread() -> contextlib.AbstractContextManager[object]:
    """Single-threaded BLAS for the episode (threadpoolctl), as on a Dask worker (whose nanny
    sets ``OPENBLAS_NUM_THREADS=1``): a least-squares decoder solve gives other last bits with
    another BLAS thread count, so the same episode gives bitwise-equal actions everywhere only
    with one count. Without threadpoolctl (the ``sweep`` extra) the BLAS is left as it is."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    limits: contextlib.AbstractContextManager[object] = threadpool_limits(
        limits=1, user_api="blas"
    )
    return limits


def actions_hash(actions: Sequence[Any] | np.ndarray) -> str:
    """SHA-256 of the actions (any shape, flattened) as little-endian float64 bytes: equal iff
    bitwise-equal."""
    return hashlib.sha256(np.asarray(actions, dtype="<f8").tobytes()).hexdigest()


def episode_row(application: Application, parameters: dict[str, Any]) -> dict[str, Any]:
    """Run one episode of ``application`` and return its row (never raises for a failing
    episode).

    Row keys: ``parameters``; ``status`` (``"ok"`` or ``"error"``), ``error`` (the exception's
    text, or None) and ``traceback``; the fields returned by ``application.run``;
    ``task_s`` (checks, build and episode) and ``cpu_s`` (CPU time of this process
    meanwhile), seconds; ``rxspike_version``; ``numba_compiled`` (whether this task compiled
    any numba kernel from source) with ``numba_signatures_compiled`` and
    ``numba_signatures_loaded`` (loaded from the disk cache). The executor adds ``key`` and
    ``worker``. The parameters are checked first (an unknown name or a bad value is an error
    row too), and the episode runs with single-threaded BLAS (see :func:`_one_blas_thread`).
    """
    start = time.perf_counter()
    cpu_start = time.process_time()
    before = _numba_counts()
    row: dict[str, Any] = {"parameters": dict(parameters)}
    try:
        with _one_blas_thread():
            application.check_episode(parameters, application.parameters())
            fields = application.run(dict(parameters))
    except Exception as exc:  # an episode that raises is a row, and the sweep goes on
        if caused_by_interrupt(exc):  # Ctrl-C inside numba code: stop, as Ctrl-C elsewhere
            raise
        row.update(error_row(parameters, exc))
    else:
        row.update(status="ok", error=None, traceback=None)
        row.update(fields)
        row["rxspike_version"] = __version__
    compiled, loaded = _numba_delta(before)
    row.update(_numba_fields(compiled, loaded))
    row.update(task_s=time.perf_counter() - start, cpu_s=time.process_time() - cpu_start)
    return row


def _numba_fields(compiled: int, loaded: int) -> dict[str, Any]:
    return {
        "numba_compiled": compiled > 0,
        "numba_signatures_compiled": compiled,
        "numba_signatures_loaded": loaded,
    }


def error_row(parameters: dict[str, Any], exc: BaseException) -> dict[str, Any]:
    """The row of an episode that raised ``exc`` (also used for a task lost with its workers)."""
    text = "".join(traceback.format_exception_only(type(exc), exc)).strip()
    return {
        "parameters": dict(parameters),
        "status": "error",
        "error": text,
        "traceback": "".join(traceback.format_exception(type(exc), exc, exc.__traceback__)),
        "rxspike_version": __version__,
    }
