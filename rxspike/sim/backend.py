"""Kernel selection: the numba path when numba is importable, else the numpy path."""

from __future__ import annotations

from types import ModuleType

from rxspike.errors import SimulationError
from rxspike.sim import _numpy_kernels

__all__ = ["BACKENDS", "available_backends", "kernels"]

BACKENDS = ("auto", "numpy", "numba")
"""The values of a simulator's ``backend`` (``auto``: numba where it imports, else numpy)."""

_numba_kernels: ModuleType | None
try:  # numba is a core dependency; the numpy kernels serve installs without it
    from rxspike.sim import _numba_kernels
except ImportError:  # pragma: no cover - depends on the install
    _numba_kernels = None


def available_backends() -> tuple[str, ...]:
    """Backends usable in this environment (``numpy`` always)."""
    return ("numpy", "numba") if _numba_kernels is not None else ("numpy",)


def kernels(backend: str) -> tuple[str, ModuleType]:
    """Resolve ``backend`` (``auto``, ``numpy`` or ``numba``) to ``(name, kernel module)``."""
    if backend not in BACKENDS:
        raise SimulationError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "auto":
        backend = "numba" if _numba_kernels is not None else "numpy"
    if backend == "numba":
        if _numba_kernels is None:
            raise SimulationError("backend='numba' requested but numba is not installed")
        return "numba", _numba_kernels
    return "numpy", _numpy_kernels
