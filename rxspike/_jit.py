"""numba compilation shared by the simulator and the UT kernels, loaded on first use.

``@jit`` does not import numba: it returns a :class:`_Kernel` that stands for the function until
its first call. That call imports numba, replaces every kernel of the same module (in the
module's namespace) by its numba dispatcher, so that kernels calling one another are compiled
together, and runs the dispatcher. So ``import rxspike`` and ``from rxspike import FactorGraph``
load no numba; the first run of a kernel pays the import and the compilation.

Kernels are compiled on first call and cached on disk (numba's ``cache=True``: next to the
module if that is writable, else in the user's cache directory), so only the first run after an
install pays the compile time (a few seconds); later processes load the machine code. Where no
cache location is writable the kernels are compiled in memory in every process instead.
Without numba the functions run as plain Python.
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import sys
import threading
from collections.abc import Callable
from typing import Any, TypeVar, overload

__all__ = ["AVAILABLE", "announce_compilation", "jit"]

AVAILABLE = importlib.util.find_spec("numba") is not None
"""Whether numba is importable (found without importing it)."""

_LOCK = threading.Lock()


_ANNOUNCE: list[Callable[[], None]] = []
"""The callback of :func:`announce_compilation` (at most one)."""


def announce_compilation(callback: Callable[[], None] | None) -> None:
    """Call ``callback()`` once, just before numba first compiles a kernel from source in this
    process (a cold disk cache: the first run after an install or an edit, which takes
    seconds); kernels loaded from the cache do not call it. The command line prints its
    one-line notice this way; numba is not imported here (it is hooked when the first kernel
    needs it). ``None`` removes the callback."""
    _ANNOUNCE[:] = [] if callback is None else [callback]
    if "numba" in sys.modules:
        _listen()


_LISTENING: list[object] = []


def _listen() -> None:
    """Register (once) a listener of numba's ``numba:compile`` event, which numba triggers
    only on a cache miss, before it compiles."""
    if _LISTENING or not _ANNOUNCE:
        return
    from numba.core import event

    class _Notice(event.Listener):
        def on_start(self, ev: Any) -> None:
            try:
                callback = _ANNOUNCE.pop()  # atomic: one thread gets it
            except IndexError:
                return
            callback()

        def on_end(self, ev: Any) -> None:
            pass

    listener = _Notice()
    event.register("numba:compile", listener)
    _LISTENING.append(listener)


def _compiled(fn: Callable[..., Any], nogil: bool) -> Any:
    """``numba.njit(cache=True, nogil=nogil)(fn)``; uncached without a writable cache
    location; ``fn`` itself without numba."""
    if not AVAILABLE:
        return fn
    numba = importlib.import_module("numba")
    _listen()
    try:
        return numba.njit(cache=True, nogil=nogil)(fn)
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return numba.njit(cache=False, nogil=nogil)(fn)


class _Kernel:
    """A function to be compiled by numba on its first call (see the module docstring)."""

    __wrapped__: Callable[..., Any]  # set by functools.update_wrapper

    def __init__(self, fn: Callable[..., Any], nogil: bool) -> None:
        functools.update_wrapper(self, fn)
        self.nogil = nogil
        self.dispatcher: Any = None

    def __call__(self, *args: Any) -> Any:
        dispatcher = self.dispatcher
        if dispatcher is None:
            dispatcher = self._materialise()
        return dispatcher(*args)

    def _materialise(self) -> Any:
        """Make the dispatchers of every kernel of this kernel's module (once, thread-safe)."""
        with _LOCK:
            if self.dispatcher is None:
                module = sys.modules[self.__wrapped__.__module__]
                for name, value in list(vars(module).items()):
                    if isinstance(value, _Kernel) and value.__module__ == module.__name__:
                        if value.dispatcher is None:
                            value.dispatcher = _compiled(value.__wrapped__, value.nogil)
                        setattr(module, name, value.dispatcher)
                if self.dispatcher is None:  # not bound to a module-level name
                    self.dispatcher = _compiled(self.__wrapped__, self.nogil)
        return self.dispatcher


_F = TypeVar("_F", bound=Callable[..., Any])


@overload
def jit(fn: _F, *, nogil: bool = True) -> _F: ...
@overload
def jit(fn: None = None, *, nogil: bool = True) -> Callable[[_F], _F]: ...
def jit(fn: Callable[..., Any] | None = None, *, nogil: bool = True) -> Any:
    """Mark ``fn`` as a numba kernel, compiled (``njit(cache=True, nogil=nogil)``) on its first
    call. ``@jit`` or ``@jit(nogil=False)``: a kernel of a few dozen operations called once per
    wave keeps the GIL (releasing and taking it back costs more than the arithmetic). For the
    type checker the kernel has ``fn``'s signature (a :class:`_Kernel` and numba's dispatcher
    are called as ``fn`` is)."""
    if fn is None:
        return lambda function: jit(function, nogil=nogil)
    return _Kernel(fn, nogil)
