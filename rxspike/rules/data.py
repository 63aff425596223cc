"""Data node ``f(out) = delta(out - y)``: a point mass at the observation ``y`` ``(d,)``.

A missing observation (``None``) gives the flat message, so the node drops out of inference.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rxspike.errors import MessageError
from rxspike.gaussian import Gaussian

__all__ = ["out", "validate_observation"]


def validate_observation(value: Any, dim: int, name: str = "data") -> np.ndarray:
    """Return the observation as a float ``(dim,)`` array (a scalar is accepted for ``dim = 1``).

    Raises MessageError naming the data node ``name`` for a wrong shape, a non-numeric value or
    NaN/inf entries.
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise MessageError(f"data node {name!r}: observation {value!r} is not numeric") from None
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.shape != (dim,):
        raise MessageError(
            f"data node {name!r}: observation has shape {arr.shape}, expected ({dim},)"
        )
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        i = int(bad[0])
        raise MessageError(f"data node {name!r}: observation entry [{i}] is {arr[i]} (not finite)")
    return arr


def out(value: Any, dim: int, *, name: str = "data") -> Gaussian:
    """Point mass at the validated observation, or ``Gaussian.flat(dim)`` if ``value is None``."""
    if value is None:
        return Gaussian.flat(dim)
    return Gaussian.point(validate_observation(value, dim, name), validate=False)
