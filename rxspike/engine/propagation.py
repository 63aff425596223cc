"""Glitch-free propagation: a height-ordered trampoline, batch waves and the loop budget.

A *task* recomputes one stream: a node's outbound message, or an edge's marginal. Message tasks
wait in a bucket queue keyed by the *height* of their stream in the message-dependency graph (a
source stream has height 0; any other stream has height 1 + the largest height of the streams it
is computed from): one FIFO per height, and the lowest non-empty height runs first (the order of a
heap keyed by ``(height, arrival)``, at O(1) per task). So on a tree every stream is computed once
per wave, after all its inputs have settled, however many of its inputs changed: scheduling a task
that is already pending is a no-op (coalescing). Marginal tasks run in a second
phase, after the message queue is empty, so a marginal is emitted once per wave even on a loopy
graph; the free energy runs in a third phase, after the marginals. The loop below is the only
place computations run: there is no Python recursion along the graph.

Heights are computed with Kahn's algorithm whenever the structure changed. Streams on directed
cycles of the message-dependency graph (loopy factor graphs) get heights in discovery order and
the graph is flagged loopy; the streams that close the cycles start from the flat message (see
:func:`compute_heights` and ``FactorGraph._prepare``). Streams on cycles can be rescheduled within
a wave, which is loopy belief propagation with a flooding schedule ordered by height; it ends
when every emission is suppressed as unchanged (converged). Each stream may be computed at most
``max_iterations`` times per wave; the next attempt emits a :class:`PropagationWarning` naming the
stream and that stream stops for the rest of the wave, so a non-converging loop always ends.
"""

from __future__ import annotations

import gc
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, Literal, Protocol

from rxspike.engine.node import TAIL
from rxspike.engine.stream import Stream, TransactionStream
from rxspike.errors import RuleError, WaveError

__all__ = [
    "ERROR_POLICIES",
    "GC_PAUSE_TASKS",
    "Journal",
    "PropagationWarning",
    "Propagator",
    "Task",
    "compute_heights",
    "paused_gc",
]

GC_PAUSE_TASKS = 512
"""A wave with at least this many pending tasks when it starts runs with the cyclic garbage
collector paused (:func:`paused_gc`): a long chain's wave would otherwise trigger many
collections of the objects it creates."""
ERROR_POLICIES = ("terminate", "rollback")
"""The values of ``FactorGraph(errors=...)``: ``"terminate"`` (a failed rule ends its stream
with the error) and ``"rollback"`` (a failed wave is undone: none of its messages is
emitted, and a ``WaveError`` arrives on ``graph.errors``)."""


class PropagationWarning(RuntimeWarning):
    """A stream reached its per-wave iteration budget (a loopy graph did not converge)."""


class Task(Protocol):
    """What the propagator needs from a unit of computation."""

    label: str
    height: int
    scheduled: bool
    wave: int
    count: int

    def run(self) -> None:
        """Recompute the stream and emit the result (or an error) on it."""


class Journal:
    """What one wave of a graph with the ``"rollback"`` error policy has changed, so that a
    failed wave can be undone (:meth:`Propagator.abort`) and a successful one committed.

    Attributes:
        active: Whether a wave is running (streams journal only then).
        streams: ``(stream, previous value, previous stale flag)`` of every stream the wave
            emitted on, once each (:class:`~rxspike.engine.stream.TransactionStream`).
        messages: ``(interface, previous inbound message)`` per delivery to a node interface.
        attributes: ``(object, attribute, previous value)`` recorded by :meth:`remember` (a
            source's pushed message).
        notify: The streams whose user observers wait for the wave's settled value.
        epoch: Counts the journal's commits and undos; a stream journals its previous value
            once per epoch.
    """

    __slots__ = ("active", "attributes", "epoch", "messages", "notify", "streams")

    def __init__(self) -> None:
        self.active = False
        self.epoch = 0
        self.streams: list[tuple[Any, Any, bool]] = []
        self.messages: list[tuple[Any, Any]] = []
        self.attributes: list[tuple[Any, str, Any]] = []
        self.notify: list[Any] = []

    def remember(self, owner: Any, attribute: str) -> None:
        """Record ``owner.attribute`` before a change that a failed wave must undo."""
        self.attributes.append((owner, attribute, getattr(owner, attribute)))

    def undo(self) -> None:
        """Restore everything recorded, newest first, and forget it."""
        for iface, message in reversed(self.messages):
            iface.message = message
            if message is None:  # it had no message before the wave: its readers wait again
                for task in iface.dependents:
                    task.ready = False
        for stream, value, stale in reversed(self.streams):
            stream.value = value
            stream.stale = stale
        for owner, attribute, value in reversed(self.attributes):
            setattr(owner, attribute, value)
        self.forget()

    def forget(self) -> None:
        """Drop the records (a committed or undone wave) and start a new epoch."""
        self.epoch += 1
        self.streams.clear()
        self.messages.clear()
        self.attributes.clear()
        self.notify.clear()


class Propagator:
    """The trampoline that owns all pending computations of one graph.

    Args:
        max_iterations: Per-wave budget of computations of one stream (>= 1).
        prepare: Called before a drain when :attr:`structure_changed` is set (the graph
            recomputes the heights and emits the flat messages of open edge ends there).
        rollback: The ``"rollback"`` error policy: a rule error aborts the wave, which is
            undone (:class:`Journal`), and ``report`` receives the error once the wave has
            ended; without it (``"terminate"``) the failing stream terminates with the error.
        report: Called after a drain with each error :meth:`abort` or :meth:`report` got.
    """

    def __init__(
        self,
        max_iterations: int,
        prepare: Callable[[], None],
        *,
        rollback: bool = False,
        report: Callable[[Exception], None] | None = None,
    ) -> None:
        self.journal: Journal | None = Journal() if rollback else None
        self._report = report
        self._aborted: Exception | None = None
        self._reports: list[Exception] = []
        self.max_iterations = max_iterations
        self.structure_changed = True
        # whether a message stream of the graph was ever skipped (left stale for lack of
        # listeners); until then a new reader of a stream without a value needs no activation
        # (Stream._attach_engine)
        self.skipped = False
        self.wave = 0
        self.exhausted: list[str] = []
        self._prepare = prepare
        # the bucket queue: _buckets[h] lists the pending tasks of height h in arrival order;
        # _low is at most the lowest non-empty height, _pending counts the tasks in it
        self._buckets: list[list[Any]] = [[]]
        self._low = 0
        self._pending = 0
        self._final: list[Any] = []
        self._last: list[Any] = []
        self._batch_depth = 0
        self._draining = False
        self._batch = _Batch(self, True)
        self._hold = _Batch(self, False)
        # compiled waves (rxspike.engine._plan): the counts of structure changes and of changes
        # of the streams' observers, which keep a compiled wave valid
        self.shape = 0
        self.observed = 0
        self.planner: Any = None  # set by the graph (FactorGraph), None: every wave interpreted

    def stream(self, name: str) -> Stream[Any]:
        """A new message stream of this graph (journaled under the rollback policy)."""
        stream: Stream[Any] = (
            Stream(name) if self.journal is None else TransactionStream(name, self.journal)
        )
        stream.owner = self
        return stream

    def remember(self, owner: Any, attribute: str) -> None:
        """Under the rollback policy, record ``owner.attribute`` before it changes for the next
        wave (a source's message), so that a failed wave restores it; no-op otherwise."""
        journal = self.journal
        if journal is not None:
            journal.remember(owner, attribute)

    def abort(self, error: Exception) -> None:
        """Abort the running wave (rollback policy): drop its pending work, undo what it
        changed, and report ``error`` once the drain has ended. Only the first error of a wave
        is kept; the wave stops at it."""
        if self._aborted is not None:
            return
        self._aborted = error
        self._reports.append(error)
        for bucket in self._buckets:
            for task in bucket:
                task.scheduled = False
            bucket.clear()
        self._pending = 0
        for task in self._final + self._last:
            task.scheduled = False
        self._final.clear()
        self._last.clear()
        assert self.journal is not None
        self.journal.undo()

    def fail(
        self, stream: Any, text: str, cause: Exception, *, node: str | None, edge: str
    ) -> None:
        """A rule (or a marginal's product) computing ``stream`` raised ``cause``; ``text``
        says which. Under the rollback policy the wave is aborted with a
        :class:`~rxspike.errors.WaveError` naming ``node``, ``edge`` and the wave; otherwise the
        stream terminates with a :class:`~rxspike.errors.RuleError`."""
        error: RuleError
        if self.journal is not None:
            error = WaveError(f"wave {self.wave}: {text}", node=node, edge=edge, wave=self.wave)
            error.__cause__ = cause
            self.abort(error)
            return
        error = RuleError(text)
        error.__cause__ = cause
        stream.on_error(error)

    def report(self, error: Exception) -> None:
        """Report ``error`` after the drain without aborting the wave (rollback policy: a free
        energy that is undefined for one wave)."""
        self._reports.append(error)

    @property
    def idle(self) -> bool:
        """No drain is running and no batch is open."""
        return not self._draining and self._batch_depth == 0

    def schedule(self, task: Task) -> None:
        """Queue a message task by height (no-op when it is already pending)."""
        if not task.scheduled:
            task.scheduled = True
            height = task.height
            try:
                self._buckets[height].append(task)
            except IndexError:  # a height beyond the queue (heights are recomputed at a drain)
                grow = max(height + 1, 2 * len(self._buckets)) - len(self._buckets)
                self._buckets.extend([[] for _ in range(grow)])
                self._buckets[height].append(task)
            self._pending += 1
            if height < self._low:
                self._low = height

    def schedule_final(self, task: Task) -> None:
        """Queue a task for the end of the wave (marginals); no-op when already pending."""
        if not task.scheduled:
            task.scheduled = True
            self._final.append(task)

    def schedule_last(self, task: Task) -> None:
        """Queue a task for after the marginals (the free energy); no-op when already pending."""
        if not task.scheduled:
            task.scheduled = True
            self._last.append(task)

    def batch(self) -> _Batch:
        """Defer draining until the outermost ``batch`` block exits: one wave for all pushes.

        (A context manager. The wave also runs when the block exits with an exception, so the
        pushes that succeeded before it are propagated; the exception then propagates.)"""
        return self._batch

    def hold(self) -> _Batch:
        """Like :meth:`batch` but without draining at exit (pending work waits for the next
        push, batch or subscription); used while a node is being attached."""
        return self._hold

    def drain(self) -> None:
        """Run pending tasks until none is left (no-op inside a batch or a running drain).

        A large wave (at least :data:`GC_PAUSE_TASKS` pending tasks when it starts, e.g. the
        first wave of a long chain) runs with Python's cyclic garbage collector paused (see
        :func:`paused_gc`): a wave allocates messages, which hold no reference cycles, and each
        collection would rescan the whole graph. Collection resumes when the wave ends.
        """
        if self._draining or self._batch_depth:
            return
        if self._pending >= GC_PAUSE_TASKS and gc.isenabled():
            with paused_gc():
                self._drain()
        else:
            self._drain()

    def _drain(self) -> None:
        self._draining = True
        journal = self.journal
        try:
            if self.structure_changed:  # (outside the journal: never undone)
                self.structure_changed = False
                self.shape += 1
                self._prepare()
                self._requeue()
            self.wave += 1
            if self.exhausted:
                self.exhausted = []
            if journal is None:
                planner = self.planner
                if planner is None or not planner.wave(self):
                    self._run_wave()
            else:
                self._run_journaled(journal)
        finally:
            self._draining = False
            if journal is not None:
                journal.active = False
        self._aborted = None
        if self._reports:
            reports, self._reports = self._reports, []
            if self._report is not None:
                for error in reports:
                    self._report(error)

    def _run_journaled(self, journal: Journal) -> None:
        """Run the wave under the rollback policy: journaled, then committed (user observers
        get the settled values) unless a rule error aborted it. A user callback that pushes
        during the commit starts another journaled round of the same wave."""
        failure: BaseException | None = None
        while True:
            journal.active = True
            try:
                self._run_wave()
            except Exception as exc:  # a subscriber's callback raised; the wave completed
                failure = failure or exc
            if self._aborted is not None:
                break
            failure = self._commit(journal) or failure
            if not (self._pending or self._final or self._last):
                break
        if failure is not None:
            raise failure

    def _requeue(self) -> None:
        """Re-queue the pending tasks by their (recomputed) heights: within a height, in the
        order of their old heights, then of arrival (the same as arrival order unless the
        structure changed while they were pending)."""
        pending = [task for bucket in self._buckets for task in bucket]
        top = max([task.height for task in pending], default=0)
        self._buckets = [[] for _ in range(max(top + 1, len(self._buckets)))]
        for task in pending:
            self._buckets[task.height].append(task)
        self._low = 0

    def clear(self) -> None:
        """Drop every pending task (used on disposal)."""
        for bucket in self._buckets:
            for task in bucket:
                task.scheduled = False
            bucket.clear()
        self._buckets = [[]]
        self._low = 0
        for task in self._final + self._last:
            task.scheduled = False
        self._pending = 0
        self._final = []
        self._last = []

    def _run_wave(self) -> None:
        """Run every pending task. Rule errors never escape a task (they travel as
        ``on_error``); an exception raised by a subscriber's own callback does not abort the
        wave either: the wave completes, so every stream stays consistent, and then the first
        such exception is re-raised to the caller that pushed."""
        buckets = self._buckets
        wave, budget = self.wave, self.max_iterations
        failure: BaseException | None = None
        while self._pending or self._final or self._last:
            while self._pending:
                low = self._low
                bucket = buckets[low]
                if not bucket:
                    self._low = low + 1
                    continue
                # the bucket in arrival order (tasks of its height scheduled meanwhile, on a
                # loop, are appended and run too), until a lower height is scheduled (a loop)
                index = 0
                try:
                    while index < len(bucket):
                        task = bucket[index]
                        index += 1
                        self._pending -= 1
                        task.scheduled = False
                        if task.wave != wave:  # its first computation in this wave
                            task.wave = wave
                            task.count = 1
                        else:
                            task.count += 1
                            if task.count > budget:
                                if task.count == budget + 1:
                                    self._warn_exhausted(task)
                                continue
                        try:
                            task.run()
                        except Exception as exc:  # a subscriber's callback raised
                            failure = failure or exc
                        if self._low < low or self._aborted is not None:
                            break
                finally:  # also when a warning raised as an error (or an interrupt) escapes
                    del bucket[:index]
            # the marginals, then (once nothing new is pending) the last phase, in this pass
            phase, self._final = self._final, []
            while True:
                for task in phase:
                    task.scheduled = False
                    task.wave = wave
                    try:
                        task.run()
                    except Exception as exc:
                        failure = failure or exc
                    if self._aborted is not None:
                        break
                if self._pending or self._final or not self._last:
                    break
                phase, self._last = self._last, []
        if failure is not None:
            raise failure

    def _run_last(self) -> None:
        """Run the last phase (the free energy) of a wave whose other tasks all ran (a compiled
        wave's), as :meth:`_run_wave` does, without its loop over the empty phases; what it
        schedules then runs in that loop. A subscriber's exception is re-raised after it."""
        phase, self._last = self._last, []
        wave = self.wave
        failure: BaseException | None = None
        for task in phase:
            task.scheduled = False
            task.wave = wave
            try:
                task.run()
            except Exception as exc:  # a subscriber's callback raised
                failure = failure or exc
            if self._aborted is not None:
                break
        if self._pending or self._final or self._last:
            try:
                self._run_wave()
            except Exception as exc:
                failure = failure or exc
        if failure is not None:
            raise failure

    @staticmethod
    def _commit(journal: Journal) -> Exception | None:
        """Send the settled values of a successful wave to the user observers that waited for
        them; return the first exception a callback raised (after all were called)."""
        failure: Exception | None = None
        journal.active = False
        notify = journal.notify[:]
        journal.forget()  # (a callback's push journals afresh, for the next round)
        for stream in notify:
            value = stream.value
            if value is None or stream.is_stopped:
                continue
            for observer in tuple(stream.observers):
                if not getattr(observer, "_role", 0):
                    try:
                        observer.on_next(value)
                    except Exception as exc:
                        failure = failure or exc
        return failure

    def _warn_exhausted(self, task: Task) -> None:
        self.exhausted.append(task.label)
        warnings.warn(
            f"stream {task.label!r} reached its budget of {self.max_iterations} computations in "
            "one wave; it stops for this wave (loopy belief propagation did not converge "
            "within the suppression tolerance)",
            PropagationWarning,
            stacklevel=2,
        )


@contextmanager
def paused_gc() -> Iterator[None]:
    """Pause Python's cyclic garbage collector for the block (re-enabled at exit, even on an
    exception, if it was enabled before).

    Safe for single-threaded code that creates few reference cycles, such as building a large
    graph or running one wave: reference counting still frees acyclic objects at once, cyclic
    garbage is only collected later. It saves the repeated full rescans of all live objects
    that the collector's generation thresholds trigger while a graph of ~10^5 objects is built.
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


class _Batch:
    """Reusable (re-entrant) context manager of :meth:`Propagator.batch` / ``hold``: a class
    instead of a generator-based ``contextmanager``, which costs several microseconds per use."""

    __slots__ = ("_drain", "_propagator")

    def __init__(self, propagator: Propagator, drain: bool) -> None:
        self._propagator = propagator
        self._drain = drain

    def __enter__(self) -> None:
        self._propagator._batch_depth += 1

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> Literal[False]:
        propagator = self._propagator
        propagator._batch_depth -= 1
        if self._drain:
            # also after an exception (e.g. a bad push): the pushes that succeeded have changed
            # their sources, so they are propagated now rather than leaking into a later wave
            propagator.drain()
        return False


def compute_heights(tasks: Sequence[Any]) -> list[Any]:
    """Assign ``task.height`` for every task with Kahn's algorithm; return the back streams.

    Args:
        tasks: Message tasks (node interfaces with an outbound rule, see
            :class:`~rxspike.engine.node.Interface`) in registration (discovery) order; each has
            ``deps`` (the interfaces whose inbound ``source`` streams it is computed from; a
            stream's ``producer`` is the task computing it, or None for an open end), its
            output ``stream`` on its ``edge`` (read by the interface at the edge's other end,
            whose ``dependents`` are the tasks computed from it: the wiring is the adjacency)
            and a scratch attribute ``pending``.

    A task without inputs has height 0; a stream without a producing task, or one that has
    terminated (it sends nothing more), counts as height 0.
    When Kahn's algorithm stalls (a directed cycle), the first unprocessed task in discovery order
    is processed using the heights of its already-processed inputs only; its inputs that were not
    processed yet are *back streams* (returned, in discovery order; empty: no directed cycle).
    """
    # Each task starts at the height its open inputs give it (a stream without a producer
    # counts as height 0) and is raised by each input's producer as that one is processed
    # (pending: its unprocessed producers; -1 once processed).
    ready: list[Any] = []
    push = ready.append
    for task in tasks:
        pending = height = 0
        for dep in task.deps:
            stream = dep.source
            if stream.producer is None or stream.is_stopped:  # an open end, or terminated
                height = 1
            else:
                pending += 1
        task.pending = pending
        task.height = height
        if not pending:
            push(task)
    back: list[Any] = []
    pop = ready.pop
    cursor = 0
    remaining = len(tasks)
    while remaining:
        if not ready:
            while tasks[cursor].pending < 0:
                cursor += 1
            forced = tasks[cursor]
            push(forced)
            for dep in forced.deps:
                stream = dep.source
                source = stream.producer
                if source is not None and source.pending >= 0 and not stream.is_stopped:
                    back.append(stream)
        while ready:
            task = pop()
            if task.pending < 0:
                continue
            task.pending = -1
            remaining -= 1
            edge = task.edge
            reader = edge.head if task.end == TAIL else edge.tail  # the other end
            if reader is None or task.stream.is_stopped:  # nobody reads it, or it never will
                continue
            height = task.height + 1
            for consumer in reader.dependents:
                waiting = consumer.pending
                if waiting > 0:
                    if consumer.height < height:
                        consumer.height = height
                    consumer.pending = waiting - 1
                    if waiting == 1:
                        push(consumer)
    return back
