"""Replay-latest message streams: the observables that carry messages along an edge.

:class:`Stream` is a small hot observable of rxspike's own, built on reactivex's public
abstract bases (:class:`reactivex.abc.SubjectBase`: it is an observable and an observer). It
remembers the latest value and replays it to a new subscriber (like ``ReplaySubject(1)``, at a
fraction of its cost), and it subscribes observers synchronously, without reactivex's
``CurrentThreadScheduler`` trampoline: the propagation engine (:mod:`rxspike.engine.propagation`)
owns its own trampoline, so emissions never recurse along the graph anyway. It composes with
reactivex operators (``stream.pipe(ops.map(...))``, ``reactivex.combine_latest(a, b)``), which
only call ``subscribe``.

A stream may be *stale*: its producer skipped a computation because nobody was listening.
When an observer attaches to a stale stream, or to one that has no value yet, the stream calls
its ``activate`` hook (set by the producer), which schedules the computation and propagates,
instead of replaying an outdated value. The engine's own observers (node interfaces, marginals)
skip that call for a stream without a value while their graph has never skipped a message
(:meth:`Stream._attach_engine`): the producer is then pending or waits for inputs that will
come.

Streams are not thread-safe: all pushes into one graph must come from one thread.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Generic, Literal, TypeVar, cast, overload

import reactivex
from reactivex import abc
from reactivex.disposable import Disposable

__all__ = ["DirectObserver", "Stream", "TaskObserver", "TransactionStream"]

_T = TypeVar("_T")


def _noop(*_: Any) -> None:
    pass


def _raise(error: Exception) -> None:
    raise error


class DirectObserver(abc.ObserverBase[Any]):
    """Base of observers that a :class:`Stream` attaches as they are, without a wrapper.

    A subclass implements ``on_next``, ``on_error`` and ``on_completed``, has an ``is_stopped``
    attribute and honours it (the stream's subscription sets it on disposal). The engine's node
    interfaces use it to save one call per message.

    ``_role`` tells a :class:`TransactionStream` how to treat the observer during a wave: 0
    (a user's observer, or a :class:`~rxspike.engine.latest.Latest`: notified once the wave
    has succeeded), 1 (engine state: notified at once) or 2 (a node interface: notified at once,
    and its previous inbound message journaled so that a failed wave can restore it).

    ``_reads``: whether ``on_next`` reads the message it gets (False: it only keeps it or
    ignores it), so that a compiled wave may send a message whose flags are decoded on first
    read (:func:`~rxspike.gaussian.slots._unread_view`).
    """

    __slots__ = ()
    _role = 0
    _reads = True


class TaskObserver(DirectObserver):
    """Observer of one stream on behalf of an engine task ``owner`` (a graph's free energy,
    which watches every message stream): every message schedules the task with ``schedule``;
    an error is kept as the task's ``failure`` (the first one wins) and schedules the task too,
    so that it reports the error. Attached without a wrapper or a subscription object;
    :meth:`dispose` detaches it."""

    __slots__ = ("is_stopped", "owner", "schedule", "stream")
    _role = 1
    _reads = False

    def __init__(self, owner: Any, stream: Stream[Any], schedule: Callable[[Any], None]) -> None:
        self.owner = owner
        self.stream = stream
        self.schedule = schedule  # bound once: one call per message
        self.is_stopped = False

    def on_next(self, _value: Any) -> None:
        if not self.is_stopped:
            self.schedule(self.owner)

    def on_error(self, error: Exception) -> None:
        if self.is_stopped:
            return
        self.is_stopped = True
        owner = self.owner
        if owner.failure is None:
            owner.failure = error
        self.schedule(owner)

    def on_completed(self) -> None:
        self.is_stopped = True

    def dispose(self) -> None:
        self.is_stopped = True
        observers = self.stream.observers
        if self in observers:
            observers.remove(self)
            self.stream._observers_changed()


class _CallbackObserver(abc.ObserverBase[Any]):
    """Observer built from callbacks; stops after ``on_error`` / ``on_completed``."""

    __slots__ = ("_on_completed", "_on_error", "_on_next", "is_stopped")

    def __init__(
        self,
        on_next: Callable[[Any], None] | None,
        on_error: Callable[[Exception], None] | None,
        on_completed: Callable[[], None] | None,
    ) -> None:
        self._on_next = on_next or _noop
        self._on_error = on_error or _raise
        self._on_completed = on_completed or _noop
        self.is_stopped = False

    def on_next(self, value: Any) -> None:
        if not self.is_stopped:
            self._on_next(value)

    def on_error(self, error: Exception) -> None:
        if not self.is_stopped:
            self.is_stopped = True
            self._on_error(error)

    def on_completed(self) -> None:
        if not self.is_stopped:
            self.is_stopped = True
            self._on_completed()


class _Subscription(abc.DisposableBase):
    """Removes one observer from one stream when disposed."""

    __slots__ = ("_observer", "_stream")

    def __init__(self, stream: Stream[Any], observer: Any) -> None:
        self._stream: Stream[Any] | None = stream
        self._observer = observer

    def dispose(self) -> None:
        stream = self._stream
        if stream is None:
            return
        self._stream = None
        self._observer.is_stopped = True
        observers = stream.observers
        if self._observer in observers:
            observers.remove(self._observer)
            stream._observers_changed()


class Stream(abc.SubjectBase[_T], Generic[_T]):
    """A hot, replay-latest subject carrying messages (or marginals) of one edge direction.

    Args:
        name: Label used in error and warning messages, e.g. ``"x.forward"``.

    Attributes:
        name: The label.
        value: The latest emitted value, or ``None`` before the first emission (and while stale).
        stale: ``True`` when the producer skipped computing this stream for lack of observers.
        activate: Hook called when an observer attaches to a stale or empty stream (for an
            engine observer of a graph that never skipped a message: a stale one only).
        producer: The engine task that computes the stream (None for an open edge end or a
            stream made outside a graph).
    """

    __slots__ = (
        "activate",
        "exception",
        "is_disposed",
        "is_stopped",
        "name",
        "observers",
        "owner",
        "producer",
        "stale",
        "value",
    )

    def __init__(self, name: str) -> None:
        self.is_stopped = False
        self.is_disposed = False
        self.observers: list[Any] = []
        self.exception: Exception | None = None
        self.name = name
        self.value: _T | None = None
        self.stale = False
        self.activate: Callable[[], None] | None = None
        self.producer: Any = None  # the engine task computing this stream, if any
        # the propagator of the stream's graph, which counts the changes of its observers (a
        # compiled wave is valid while they stay; rxspike.engine._plan)
        self.owner: Any = None

    def _observers_changed(self) -> None:
        owner = self.owner
        if owner is not None:
            owner.observed += 1

    def begin_update(self, failure: Exception | None) -> bool:
        """Called by the task that produces this stream: whether to compute a new value now.

        False (and nothing to compute) when the stream has terminated, when ``failure`` is set
        (it is sent as ``on_error`` here), or when nobody listens (the stream goes stale and
        is computed on demand when an observer attaches).
        """
        if self.is_stopped:
            return False
        if failure is not None:
            self.on_error(failure)
            return False
        if not self.observers:
            self.stale = True
            self.value = None
            return False
        return True

    def __repr__(self) -> str:
        return f"Stream({self.name!r})"

    @property
    def has_observers(self) -> bool:
        """Whether anything (a node, a marginal or a user) listens to this stream."""
        return bool(self.observers)

    def on_next(self, value: _T) -> None:
        """Store ``value`` as the latest and send it to every observer (no-op once stopped)."""
        if self.is_stopped or self.is_disposed:
            return
        self.value = value
        observers = self.observers
        if len(observers) == 1:
            observers[0].on_next(value)
        else:
            for observer in tuple(observers):
                observer.on_next(value)

    def on_error(self, error: Exception) -> None:
        """Terminate the stream with ``error``; current and later observers receive it."""
        if self.is_stopped or self.is_disposed:
            return
        self.is_stopped = True
        self.exception = error
        self._observers_changed()
        observers, self.observers = self.observers, []
        for observer in observers:
            observer.on_error(error)

    def on_completed(self) -> None:
        """Complete the stream; current and later observers receive ``on_completed``."""
        if self.is_stopped or self.is_disposed:
            return
        self.is_stopped = True
        self._observers_changed()
        observers, self.observers = self.observers, []
        for observer in observers:
            observer.on_completed()

    def _close(self) -> None:
        """Complete and dispose the stream, and forget its producer and activation hook (a
        graph's disposal: the stream <-> task reference cycle is cut). :meth:`on_completed`
        then :meth:`dispose`, inline (a graph's disposal closes every stream)."""
        if not (self.is_stopped or self.is_disposed):
            self.is_stopped = True
            owner = self.owner
            if owner is not None:
                owner.observed += 1
            observers, self.observers = self.observers, []
            for observer in observers:
                observer.on_completed()
        self.is_disposed = True
        if self.observers:  # (one subscribed again while completing: dropped)
            self.observers = []
        self.value = None
        self.producer = self.activate = None

    def dispose(self) -> None:
        """Drop every observer; later subscribers are completed immediately."""
        self.is_disposed = True
        self.is_stopped = True
        self.observers = []
        self.value = None

    def subscribe(
        self,
        on_next: abc.ObserverBase[_T] | Callable[[_T], None] | None = None,
        on_error: Callable[[Exception], None] | None = None,
        on_completed: Callable[[], None] | None = None,
        *,
        scheduler: abc.SchedulerBase | None = None,
    ) -> abc.DisposableBase:
        """Subscribe an observer or callbacks, synchronously (same contract as reactivex;
        ``scheduler`` is accepted and not used).

        The latest value, if any, is replayed to the new observer before this returns. Without
        ``on_error`` an error is raised to the emitter, as in reactivex.
        """
        if isinstance(on_next, DirectObserver):
            return self._attach(on_next)
        if on_next is not None and callable(getattr(on_next, "on_next", None)):
            obv: Any = on_next
            observer = _CallbackObserver(obv.on_next, obv.on_error, obv.on_completed)
        else:
            # not an observer (it has no on_next): a callback or None
            callback = cast("Callable[[_T], None] | None", on_next)
            observer = _CallbackObserver(callback, on_error, on_completed)
        return self._attach(observer)

    def pipe(self, *operators: Callable[[Any], Any]) -> Any:
        """Compose reactivex operators left to right: ``stream.pipe(op1, op2)`` is
        ``op2(op1(stream))``."""
        return reactivex.compose(*operators)(self)

    def _attach_engine(self, observer: DirectObserver, skipped: bool) -> None:
        """Attach an engine observer (a node's interface, a marginal's watch) without a
        subscription object. ``skipped``: whether the observer's graph ever skipped a message
        (``Propagator.skipped``, read by the caller right before each attach: attaching may
        replay a message whose consumer is then skipped). Until then a stream without a value
        that is not stale is not activated: its producer is pending, waits for inputs that will
        arrive (none of them was skipped), or returned nothing for its current inputs, and
        activating it would change nothing. Otherwise this is ``_attach(observer, False)``."""
        if skipped or self.is_stopped or self.is_disposed or self.stale:
            self._attach(observer, False)
            return
        self.observers.append(observer)
        owner = self.owner  # _observers_changed, inline (a graph's build attaches each end)
        if owner is not None:
            owner.observed += 1
        if self.value is not None:
            observer.on_next(self.value)

    @overload
    def _attach(self, observer: Any, disposable: Literal[True] = True) -> abc.DisposableBase: ...
    @overload
    def _attach(self, observer: Any, disposable: Literal[False]) -> Stream[_T] | None: ...
    def _attach(
        self, observer: Any, disposable: bool = True
    ) -> abc.DisposableBase | Stream[_T] | None:
        """Attach ``observer`` (replaying the latest value) and return its subscription.

        With ``disposable=False`` no subscription object is made: returns this stream if the
        observer was attached (the caller removes it from ``observers`` itself), ``None`` if the
        stream had terminated (the observer got ``on_error`` / ``on_completed``)."""
        if self.is_disposed:
            observer.on_completed()
            return Disposable() if disposable else None
        if self.is_stopped:
            if self.exception is not None:
                observer.on_error(self.exception)
            else:
                observer.on_completed()
            return Disposable() if disposable else None
        self.observers.append(observer)
        self._observers_changed()
        subscription = _Subscription(self, observer) if disposable else self
        if self.value is None or self.stale:
            if self.activate is not None:
                self.stale = False
                self.activate()
        else:
            observer.on_next(self.value)
        return subscription


class TransactionStream(Stream[_T]):
    """The stream of a graph whose error policy is ``"rollback"``: inside a wave it keeps what
    a failed wave must undo.

    During a wave (while ``journal.active``), the first emission of the wave records the
    stream's previous value in ``journal`` (a :class:`~rxspike.engine.propagation.Journal`),
    engine observers are notified at once (node interfaces after their previous message is
    recorded), and the other observers (users, :class:`~rxspike.engine.latest.Latest`) are
    notified of the settled value only when the wave has succeeded (``journal.commit``). Outside
    a wave it is a plain :class:`Stream`.
    """

    __slots__ = ("deferred", "journal", "logged")

    def __init__(self, name: str, journal: Any) -> None:
        super().__init__(name)
        self.journal = journal
        self.logged = -1  # the journal epoch that holds this stream's previous value
        self.deferred = -1  # the journal epoch whose commit notifies its user observers

    def on_next(self, value: _T) -> None:
        journal = self.journal
        if not journal.active or self.is_stopped or self.is_disposed:
            super().on_next(value)
            return
        epoch = journal.epoch
        if self.logged != epoch:
            self.logged = epoch
            journal.streams.append((self, self.value, self.stale))
        self.value = value
        defer = False
        for observer in tuple(self.observers):
            kind = getattr(observer, "_role", 0)
            if kind == 2:
                journal.messages.append((observer, observer.message))
            if kind:
                observer.on_next(value)
            else:
                defer = True
        if defer and self.deferred != epoch:
            self.deferred = epoch
            journal.notify.append(self)
