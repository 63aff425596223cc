"""Seeded random draws for the NEF build: hypersphere and ball samples, uniform parameters."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rxspike.errors import BuildError

__all__ = ["as_generator", "default_n_eval_points", "sample_ball", "sample_sphere", "uniform"]


def as_generator(seed: int | np.random.Generator | None) -> np.random.Generator:
    """A numpy Generator from a seed (int), an existing Generator (returned as is) or None
    (fresh OS entropy; pass a seed for reproducible results)."""
    if isinstance(seed, np.random.Generator):
        return seed
    return np.random.default_rng(seed)


def _check(n: int, d: int) -> None:
    if n < 0 or d < 1:
        raise BuildError(f"need n >= 0 samples of dimension d >= 1, got n={n}, d={d}")


def sample_sphere(n: int, d: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """``n`` points uniform on the unit sphere surface in R^d, shape ``(n, d)``.

    Normalised Gaussian vectors (isotropic, hence uniform on the sphere); for ``d = 1`` this is a
    fair choice of -1 / +1.
    """
    _check(n, d)
    x = rng.standard_normal((n, d))
    norm: NDArray[np.float64] = np.linalg.norm(x, axis=1, keepdims=True)
    norm[norm == 0] = 1.0  # probability zero; keeps the result finite
    return x / norm


def sample_ball(n: int, d: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """``n`` points uniform in the unit ball of R^d, shape ``(n, d)``: a direction uniform on the
    sphere times a radius ``U(0, 1)^(1/d)``."""
    directions = sample_sphere(n, d, rng)
    radius = rng.uniform(0.0, 1.0, size=(n, 1)) ** (1.0 / d)
    return directions * radius


def uniform(low: float, high: float, n: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """``n`` draws of ``U(low, high)``, shape ``(n,)``."""
    if not high >= low:
        raise BuildError(f"uniform range needs high >= low, got ({low}, {high})")
    return rng.uniform(low, high, size=n)


def default_n_eval_points(n_neurons: int, dimensions: int) -> int:
    """Number of evaluation points used when none is given: ``max(clip(500 d, 750, 2500), 2 n)``
    (nengo's rule)."""
    return int(max(np.clip(500 * dimensions, 750, 2500), 2 * n_neurons))
