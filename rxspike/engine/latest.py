""":class:`Latest`: subscribe to a stream, keep its latest value and its first error."""

from __future__ import annotations

from typing import Any, Generic, TypeVar

from reactivex.disposable import Disposable

from rxspike.engine.stream import DirectObserver, Stream
from rxspike.errors import GraphError

__all__ = ["Latest", "latest_value", "watch"]

_ENDED = Disposable()  # the subscription of an observer whose stream has ended

_T = TypeVar("_T")


class Latest(DirectObserver, Generic[_T]):
    """Observer of one stream (a marginal, the free energy) that keeps what it last received.

    Args:
        stream: Anything with reactivex's ``subscribe(on_next, on_error)``; subscribed at once
            (a replay-latest stream replays its value into :attr:`value`).
        what: Names the stream in :meth:`get`'s errors.

    Attributes:
        value: The latest value (None before the first, or after :meth:`clear`).
        error: The first error the stream sent (it terminated), or None.
    """

    __slots__ = ("error", "is_stopped", "subscription", "value", "what")
    _reads = False  # (it keeps the message)

    def __init__(self, stream: Any, what: str) -> None:
        self.what = what
        self.value: _T | None = None
        self.error: Exception | None = None
        self.is_stopped = False
        # an observer itself: a Stream attaches it without a callback wrapper
        self.subscription = stream.subscribe(self)

    def on_next(self, value: _T) -> None:
        if not self.is_stopped:
            self.value = value

    def on_error(self, error: Exception) -> None:
        if self.is_stopped:
            return
        self.is_stopped = True
        if self.error is None:
            self.error = error
        self.subscription = _ENDED

    def on_completed(self) -> None:
        self.is_stopped = True
        # the stream ended and dropped its observers: nothing is left to unsubscribe, and the
        # subscription (which refers back to this observer) would hold a reference cycle
        self.subscription = _ENDED

    def clear(self) -> None:
        """Forget the value (before a wave that must produce a new one)."""
        self.value = None

    def get(self) -> _T:
        """The value; raises the stream's error, or GraphError if no value arrived."""
        if self.error is not None:
            raise self.error
        if self.value is None:
            raise GraphError(f"{self.what} was not computed")
        return self.value

    def dispose(self) -> None:
        """Unsubscribe."""
        self.subscription.dispose()


class _Watch(DirectObserver):
    """An observer that keeps streams observed (so that they are computed) and ignores what
    they send; one instance watches any number of streams (it never stops)."""

    __slots__ = ()
    is_stopped = False
    _role = 1
    _reads = False

    def on_next(self, value: Any) -> None:
        pass

    def on_error(self, error: Exception) -> None:
        pass

    def on_completed(self) -> None:
        pass


_WATCH = _Watch()


def watch(stream: Stream[Any]) -> None:
    """Keep ``stream`` observed for as long as it lives, so that it is computed each wave (a
    marginal is computed only while observed); read it with :func:`latest_value`. No object is
    made per stream (unlike :class:`Latest`); the watch ends with the stream's graph."""
    stream._attach(_WATCH, False)


def latest_value(stream: Stream[_T], what: str) -> _T:
    """The latest value of a watched replay-latest stream: raises the error that terminated
    it, or GraphError naming ``what`` if no value arrived."""
    if stream.exception is not None:
        raise stream.exception
    value = stream.value
    if value is None:
        raise GraphError(f"{what} was not computed")
    return value
