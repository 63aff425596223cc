"""Decoder solvers: L2-regularised least squares on tuning-curve activities."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypedDict

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from rxspike.errors import BuildError

__all__ = ["LstsqL2", "SolverInfo"]


class SolverInfo(TypedDict):
    """What a solver reports besides the decoders."""

    rmses: NDArray[np.float64]
    """Fit error on the evaluation points, shape ``(k,)`` (output units)."""
    sigma: float
    """The regularisation's standard deviation (Hz)."""


@dataclass(frozen=True)
class LstsqL2:
    """Ridge-regularised least squares, ``D = argmin ||A D - Y||^2 + m sigma^2 ||D||^2``.

    ``sigma = reg * max(A)``: the regularisation is ``reg`` times the largest activity (Hz), and
    ``m`` is the number of evaluation points, as in nengo's ``LstsqL2`` (default ``reg = 0.1``).
    Solved by Cholesky of the ``n x n`` Gram matrix ``A^T A + m sigma^2 I``, or of the ``m x m``
    matrix ``A A^T + m sigma^2 I`` when there are fewer points than neurons.
    """

    reg: float = 0.1

    def __post_init__(self) -> None:
        if not (np.isfinite(self.reg) and self.reg >= 0):
            raise BuildError(f"LstsqL2.reg must be >= 0 and finite, got {self.reg}")

    def __call__(
        self, activities: NDArray[np.float64], targets: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], SolverInfo]:
        """Solve for decoders.

        Args:
            activities: ``A``, shape ``(m, n)``: rates (Hz) of ``n`` neurons at ``m`` points.
            targets: ``Y``, shape ``(m, k)`` (or ``(m,)``): the values to decode.

        Returns:
            ``(D, info)``: decoders of shape ``(n, k)`` and ``info`` with ``rmses`` (shape
            ``(k,)``, the fit error on the evaluation points) and ``sigma``.
        """
        a = np.asarray(activities, dtype=np.float64)
        y = np.asarray(targets, dtype=np.float64)
        if y.ndim == 1:
            y = y[:, None]
        if a.ndim != 2 or y.ndim != 2 or a.shape[0] != y.shape[0]:
            raise BuildError(
                f"LstsqL2 needs activities (m, n) and targets (m, k); got {a.shape} and {y.shape}"
            )
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(y))):
            raise BuildError("LstsqL2: activities and targets must be finite")
        m, n = a.shape
        if not np.any(a):
            raise BuildError("LstsqL2: every neuron is silent on every evaluation point")
        sigma = self.reg * float(a.max())
        lam = m * sigma**2
        try:
            if m >= n:
                gram = a.T @ a
                gram[np.diag_indices(n)] += lam
                d = scipy.linalg.cho_solve(scipy.linalg.cho_factor(gram), a.T @ y)
            else:
                gram = a @ a.T
                gram[np.diag_indices(m)] += lam
                d = a.T @ scipy.linalg.cho_solve(scipy.linalg.cho_factor(gram), y)
        except np.linalg.LinAlgError as exc:
            raise BuildError(
                "LstsqL2: Gram matrix is singular (reg = 0 with silent or duplicate neurons?)"
            ) from exc
        rmses = np.sqrt(np.mean((a @ d - y) ** 2, axis=0))
        return d, {"rmses": rmses, "sigma": sigma}
