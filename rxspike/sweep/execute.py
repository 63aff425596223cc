"""Running a sweep: every episode one Dask task (or, with ``serial=True``, a plain loop).

The client side writes each row as its task finishes (:class:`~rxspike.sweep.results.RowStore`)
and skips the rows already in the folder, so running the same grid again resumes it. A worker
that dies takes its running tasks with it; the scheduler runs them again on another worker (up
to ``distributed.scheduler.allowed-failures`` times, default 3), and only the finished copy
is written. An episode that raises is a row with the error text (see
:func:`rxspike.sweep.episode.episode_row`). What an episode is comes from the
:class:`~rxspike.sweep.application.Application` given to :func:`run_sweep`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rxspike._progress import Lines, ProgressOption, wants_bar, wants_lines
from rxspike.sweep.application import Application
from rxspike.sweep.episode import episode_row, error_row
from rxspike.sweep.grid import Grid, row_key
from rxspike.sweep.results import SUMMARY_FILE, RowStore, write_summary

__all__ = [
    "INSTALL_HINT",
    "QUIET_CONFIG",
    "SweepOutcome",
    "default_workers",
    "local_cluster",
    "require_distributed",
    "restore_environ",
    "run_sweep",
]

INSTALL_HINT = "rxspike sweep needs Dask distributed: pip install 'rxspike[sweep]'"
"""The error message when the ``sweep`` extra is not installed."""


def require_distributed() -> Any:
    """Import and return :mod:`distributed`, or raise ImportError with the install hint."""
    try:
        import distributed
    except ImportError as exc:
        raise ImportError(INSTALL_HINT) from exc
    return distributed


QUIET_CONFIG: dict[str, Any] = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
}
"""The Dask settings of :func:`local_cluster` (Dask's defaults: profiler on, 20 ms, 500 ms,
100 ms). An episode holds the GIL almost all the time, and every wake-up of a worker's event
loop takes the GIL from it: the statistical profiler samples the task's stack every 10 ms,
the tick (which only measures how late the event loop runs) fires every 20 ms, the memory
monitor reads the process's memory every 100 ms and the system monitor (CPU, memory, network
and disk counters for the dashboard) every 500 ms, and each of them hands the GIL back and
forth several times (once per system call); these settings wake the workers far less often
(the measured hand-overs and CPU use are on docs/performance.md). The scheduler and the
nannies (in the process that starts the cluster) run the same callbacks and compete with the
workers for the cores.
Costs: the memory limits (pause, spill, restart) are checked once a second instead of ten
times, and the dashboard's system graphs update every 5 s. See docs/sweeps.md."""


@contextlib.contextmanager
def _children_ignore_interrupts() -> Iterator[Callable[[], bool]]:
    """Ignore SIGINT in this process meanwhile, so that the worker processes started
    meanwhile inherit that: a Ctrl-C in the terminal goes to every process of its foreground
    group, and each worker would print its own traceback; this process alone stops the
    sweep (and its workers with it). Yields a function that says whether a Ctrl-C came
    meanwhile: a sentinel process, started before, keeps SIGINT's default action and dies of
    the Ctrl-C that this process ignores (the answer waits up to 50 ms for a death on its
    way). Without a sentinel (it could not start) none is noticed. A no-op outside the main
    thread."""
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return
    try:
        sentinel: subprocess.Popen[bytes] | None = subprocess.Popen(
            [sys.executable, "-I", "-S", "-c",
             "import signal; signal.signal(signal.SIGINT, signal.SIG_DFL); signal.pause()"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
    except OSError:
        sentinel = None

    def interrupted() -> bool:
        if sentinel is None:
            return False
        try:
            return sentinel.wait(timeout=0.05) == -signal.SIGINT
        except subprocess.TimeoutExpired:
            return False

    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield interrupted
    finally:
        signal.signal(signal.SIGINT, previous)
        if sentinel is not None:
            sentinel.kill()
            sentinel.wait()


def local_cluster(workers: int) -> Any:
    """A ``distributed.LocalCluster`` of ``workers`` worker processes with one thread each, no
    dashboard, and :data:`QUIET_CONFIG` for the workers, their nannies and the scheduler.
    The worker processes ignore SIGINT (also when a nanny restarts one: the preload
    :mod:`rxspike.sweep._quiet_worker`), and Dask logs only errors: the process that started
    the cluster handles Ctrl-C and closes the workers, and a worker cancelled that way or a
    busy event loop is no news to the user (lost episodes are error rows). A Ctrl-C in the
    terminal while the cluster starts closes it once started and raises
    :class:`KeyboardInterrupt`."""
    import dask
    import distributed

    with dask.config.set(QUIET_CONFIG), _children_ignore_interrupts() as interrupted:
        cluster = distributed.LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
            preload=["rxspike.sweep._quiet_worker"],
        )
        if interrupted():
            cluster.close()
            raise KeyboardInterrupt
    return cluster


def restore_environ(environ: dict[str, str]) -> None:
    """Make ``os.environ`` equal to ``environ`` again (a LocalCluster's nannies leave
    ``OMP_NUM_THREADS=1``, ``OPENBLAS_NUM_THREADS=1``, ... in the starting process, which its
    later child processes would inherit)."""
    for name in set(os.environ) - set(environ):
        del os.environ[name]
    os.environ.update(environ)


def default_workers() -> int:
    """One worker per core available to this process."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


@dataclass
class SweepOutcome:
    """What a sweep did: ``total`` episodes in the grid, ``skipped`` (already in the folder),
    ``done`` and ``failed`` in this run; ``rows`` of the whole grid in grid order; ``summary``
    the CSV path (all rows of the folder); ``startup_s`` the time to start the cluster or to
    connect to the scheduler, and to import the episode modules on the workers (0 for
    serial), and ``run_s`` the time from the first submission to the last row written
    (cluster shutdown excluded), seconds."""

    total: int
    skipped: int
    done: int
    failed: int
    rows: list[dict[str, Any]] = field(repr=False)
    summary: Path
    startup_s: float = 0.0
    run_s: float = 0.0


def _task(application: Application, parameters: dict[str, Any], key: str) -> dict[str, Any]:
    """The Dask task: one episode's row, stamped with its key and the worker's address."""
    from distributed import get_worker

    row = episode_row(application, parameters)
    row["key"] = key
    row["worker"] = get_worker().address
    return row


class _Progress:
    """A rich progress bar on stderr: done / failed / running (silent when disabled), or
    a plain line every few seconds (``"auto"`` without a terminal, :mod:`rxspike._progress`)."""

    def __init__(self, total: int, enabled: ProgressOption) -> None:
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        console = Console(stderr=True)
        self.bar = Progress(
            TextColumn("sweep"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("failed {task.fields[failed]}, running {task.fields[running]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=console,
            disable=not wants_bar(enabled, console.file),
        )
        self.lines = Lines("sweep") if wants_lines(enabled, console.file) else None
        self.total = total
        self.enabled = not self.bar.disable or self.lines is not None
        self.task = self.bar.add_task("sweep", total=total, failed=0, running=0)
        self.bar.start()

    def update(self, done: int, failed: int, running: int) -> None:
        self.bar.update(self.task, completed=done, failed=failed, running=running)
        if self.lines is not None:
            self.lines.update(
                f"{done}/{self.total} episodes done, {failed} failed, {running} running"
            )

    def close(self) -> None:
        self.bar.stop()


def _run_serial(
    application: Application,
    todo: list[tuple[str, dict[str, Any]]],
    write: Callable[[dict[str, Any]], None],
) -> None:
    worker = f"local:{socket.gethostname()}:{os.getpid()}"
    for key, params in todo:
        row = episode_row(application, params)
        row["key"] = key
        row["worker"] = worker
        write(row)


def _run_dask(
    client: Any,
    application: Application,
    todo: list[tuple[str, dict[str, Any]]],
    write: Callable[[dict[str, Any]], None],
    running: Callable[[int], None] | None,
) -> None:
    """Submit every episode at once and write each row as it comes back. The calling thread
    sleeps until a task finishes; with ``running`` (the progress bar) it also asks the
    scheduler, at most every 0.5 s, how many of the sweep's tasks are running."""
    from distributed import as_completed

    keys = [f"rxspike-sweep-{key}" for key, _ in todo]
    n = len(todo)
    futures = client.map(
        _task, [application] * n, [p for _, p in todo], [k for k, _ in todo], key=keys, pure=False
    )
    owner = {f.key: item for f, item in zip(futures, todo, strict=True)}
    mine = set(owner)
    pending = as_completed(futures)
    del futures
    last_poll = 0.0
    while not pending.is_empty():
        if running is None:
            batch = pending.next_batch(block=True)
        else:
            with pending.thread_condition:  # notified when a future joins the queue
                if not pending.has_ready():
                    pending.thread_condition.wait(timeout=0.5)
            batch = pending.next_batch(block=False)
            if time.monotonic() - last_poll >= 0.5:
                last_poll = time.monotonic()
                processing = client.processing()
                running(sum(1 for ks in processing.values() for k in ks if k in mine))
        for future in batch:
            key, params = owner[future.key]
            if future.status == "finished":
                row = future.result()
            else:  # lost with its workers too often, or cancelled
                try:
                    exc = future.exception()
                except (Exception, asyncio.CancelledError) as err:  # a cancelled future
                    exc = err
                row = error_row(params, exc)
                row.update(key=key, worker=None)
            future.release()
            write(row)
    if running is not None:
        running(0)


def run_sweep(
    grid: Grid,
    out: str | Path,
    *,
    application: Application,
    client: Any = None,
    scheduler: str | None = None,
    workers: int | None = None,
    serial: bool = False,
    retry_failed: bool = False,
    progress: ProgressOption = None,
) -> SweepOutcome:
    """Run every episode of ``grid`` not yet in the folder ``out``; write rows and the summary.

    Args:
        grid: The episodes.
        application: What an episode is (the application's
            :class:`~rxspike.sweep.application.Application`). Every episode's parameters are
            checked against it before anything runs.
        out: Results folder (created): ``rows.jsonl`` and, at the end, ``summary.csv``.
        client: An existing ``distributed.Client`` to use (not closed here).
        scheduler: Address of an existing scheduler (``tcp://host:8786``); with ``workers``,
            wait until that many workers have joined.
        workers: Without ``client``/``scheduler``: size of the ``LocalCluster`` started here
            (default :func:`default_workers`), one thread per worker process.
        serial: Run the episodes one after the other in this process (no Dask needed).
        retry_failed: Run the error rows of an earlier run again (default: keep them).
        progress: Draw the progress bar on stderr; None means only when stderr is a terminal,
            ``"auto"`` the bar on a terminal and else a plain line every few seconds.

    Raises:
        ImportError: Dask distributed is needed and missing (with the install hint).
        ValueError: ``workers`` < 1, both ``client`` and ``scheduler``, or a parameter the
            application rejects (naming it).
    """
    if workers is not None and workers < 1:
        raise ValueError(f"run_sweep: workers must be >= 1, got {workers}")
    if client is not None and scheduler is not None:
        raise ValueError("run_sweep: give client or scheduler, not both")
    grid.check(application)
    keyed = [(row_key(p), p) for p in grid.episodes()]
    out = Path(out)
    store = RowStore(out, drop_failed=retry_failed)
    todo = [(k, p) for k, p in keyed if k not in store]
    counts = {"done": 0, "failed": 0, "running": 0}
    times = {"startup": 0.0, "run": 0.0}
    bar = _Progress(len(todo), progress if todo else False)

    def write(row: dict[str, Any]) -> None:
        store.append(row)
        counts["done"] += 1
        counts["failed"] += row.get("status") != "ok"
        bar.update(counts["done"], counts["failed"], counts["running"])

    def running(n: int) -> None:
        counts["running"] = n
        bar.update(counts["done"], counts["failed"], n)

    def timed(own: Any) -> None:
        t0 = time.perf_counter()
        if own is not None:
            from rxspike.sweep.plugin import EpisodeImports

            own.register_plugin(EpisodeImports(application))  # also on workers that join later
            times["startup"] += time.perf_counter() - t0
            t0 = time.perf_counter()
        if own is None:
            _run_serial(application, todo, write)
        else:
            _run_dask(own, application, todo, write, running if bar.enabled else None)
        times["run"] = time.perf_counter() - t0

    try:
        if not todo:
            pass
        elif serial or client is not None:
            timed(None if serial else client)
        else:
            distributed = require_distributed()
            t0 = time.perf_counter()
            if scheduler is not None:
                with distributed.Client(scheduler) as own:
                    if workers is not None:
                        own.wait_for_workers(workers)
                    times["startup"] = time.perf_counter() - t0
                    timed(own)
            else:
                environ = dict(os.environ)  # the nanny sets OPENBLAS_NUM_THREADS=1 etc. here
                try:
                    with (
                        local_cluster(workers or default_workers()) as cluster,
                        distributed.Client(cluster) as own,
                    ):
                        times["startup"] = time.perf_counter() - t0
                        timed(own)
                finally:
                    restore_environ(environ)
    finally:
        bar.close()
        store.close()
    summary = write_summary(store.rows.values(), out / SUMMARY_FILE)
    return SweepOutcome(
        total=len(keyed),
        skipped=len(keyed) - len(todo),
        done=counts["done"],
        failed=counts["failed"],
        rows=[store.rows[k] for k, _ in keyed],
        summary=summary,
        startup_s=times["startup"],
        run_s=times["run"],
    )
