"""Dask preload of the workers of :func:`rxspike.sweep.execute.local_cluster`: the worker
process ignores SIGINT (Ctrl-C reaches every process of the terminal's foreground group; the
process that started the cluster stops the sweep and closes its workers). Workers started with
SIGINT ignored already inherit it; this covers one a nanny restarts later."""

from __future__ import annotations

import signal
import threading


def dask_setup(worker: object) -> None:
    """Called by Dask in the worker process as it starts."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
