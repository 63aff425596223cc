"""numba compilation shared by the simulator and the UT kernels.

Kernels are compiled on first call and cached on disk (numba's ``cache=True``: next to the
module if that is writable, else in the user's cache directory), so only the first run after an
install pays the compile time (a few seconds); later processes load the machine code. Where no
cache location is writable the kernels are compiled in memory in every process instead.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

try:
    import numba
except ImportError:  # the numpy paths are complete without numba
    numba = None

__all__ = ["AVAILABLE", "jit"]

AVAILABLE = numba is not None
"""Whether numba is importable."""


def jit(fn: Callable[..., Any] | None = None, *, nogil: bool = True) -> Any:
    """``numba.njit(cache=True, nogil=nogil)(fn)``; without a writable cache, uncached; without
    numba, ``fn`` itself. ``@jit`` or ``@jit(nogil=False)``: a kernel of a few dozen operations
    called once per wave keeps the GIL (releasing and taking it back costs more than the
    arithmetic)."""
    if fn is None:
        return lambda function: jit(function, nogil=nogil)
    if numba is None:
        return fn
    try:
        return numba.njit(cache=True, nogil=nogil)(fn)
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return numba.njit(cache=False, nogil=nogil)(fn)
