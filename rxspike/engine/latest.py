""":class:`Latest`: subscribe to a stream, keep its latest value and its first error."""

from __future__ import annotations

from typing import Any, Generic, TypeVar

from rxspike.errors import GraphError

__all__ = ["Latest"]

_T = TypeVar("_T")


class Latest(Generic[_T]):
    """Observer of one stream (a marginal, the free energy) that keeps what it last received.

    Args:
        stream: Anything with reactivex's ``subscribe(on_next, on_error)``; subscribed at once
            (a replay-latest stream replays its value into :attr:`value`).
        what: Names the stream in :meth:`get`'s errors.

    Attributes:
        value: The latest value (None before the first, or after :meth:`clear`).
        error: The first error the stream sent (it terminated), or None.
    """

    __slots__ = ("error", "subscription", "value", "what")

    def __init__(self, stream: Any, what: str) -> None:
        self.what = what
        self.value: _T | None = None
        self.error: Exception | None = None
        self.subscription = stream.subscribe(self._next, self._error)

    def _next(self, value: _T) -> None:
        self.value = value

    def _error(self, error: Exception) -> None:
        if self.error is None:
            self.error = error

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
