"""The unscented transform (UT) for delta nodes.

For the stacked input ``x ~ N(m, V)`` of dimension ``d`` and parameters ``(alpha, beta, kappa)``::

    c = d + lambda = alpha^2 (d + kappa)        (computed directly: no cancellation)
    L L^T = V                                    (scaled Cholesky, see scaled_sqrt)
    chi_0 = m,   chi_j = m + sqrt(c) L[:, j],   chi_{d+j} = m - sqrt(c) L[:, j]   (j = 1..d)
    Wm_0 = 1 - d / c,  Wc_0 = Wm_0 + 1 - alpha^2 + beta,  Wm_j = Wc_j = 1 / (2c)

With ``y_i = f(chi_i)``, ``delta_j = y_j - y_{d+j}`` and the second differences
``s_j = y_j + y_{d+j} - 2 y_0``, the moments are evaluated in an algebraically equal but
cancellation-free form (the weights sum to one)::

    m_y = y_0 + (1/2c) sum_j s_j
    V_y = Wc_0 e e^T + (1/4c) sum_j [(s_j + 2e)(s_j + 2e)^T + delta_j delta_j^T],  e = y_0 - m_y
    C   = L D,   D = delta / (2 sqrt(c))      (rows of delta are delta_j^T)
    A^T = V^+ C = L^-T D

``V_y`` is kept as a sum of outer products of the factor rows ``D_j`` (owned by the input of
coordinate j: they sum to ``E_k = D_k^T D_k = A_k V_k A_k^T``), ``s_j / (2 sqrt(c))`` and
``sqrt(|Wc_0|) e`` (the residual ``R``, PSD when ``Wc_0 >= 0``, e.g. ``alpha = 1``). For a linear
``f`` all of this is exact.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from rxspike.approx import small as _small
from rxspike.approx import sqrt as _sqrt
from rxspike.approx.base import (
    Approximation,
    JointStatistics,
    call_function,
    stack_inputs,
)
from rxspike.approx.layout import block_layout
from rxspike.approx.sqrt import scaled_sqrt
from rxspike.errors import MessageError

__all__ = ["SigmaEvaluation", "Unscented"]


@dataclass(frozen=True, eq=False)
class SigmaEvaluation(JointStatistics):
    """:class:`JointStatistics` of the unscented transform plus its sigma points.

    Extra attributes:
        points: ``(2d+1, d)`` sigma points (read-only); ``values``: ``(2d+1, p)`` ``f`` there.
        spread: ``c = d + lambda = alpha^2 (d + kappa)``; ``weight0_cov``: ``Wc_0``.
    """

    points: np.ndarray
    values: np.ndarray
    spread: float
    weight0_cov: float

    @property
    def weights_mean(self) -> np.ndarray:
        """``(2d+1,)`` mean weights ``Wm``."""
        n = self.points.shape[0]
        w = np.full(n, 0.5 / self.spread)
        w[0] = 1.0 - (n // 2) / self.spread
        return w

    @property
    def weights_cov(self) -> np.ndarray:
        """``(2d+1,)`` covariance weights ``Wc``."""
        w = np.full(self.points.shape[0], 0.5 / self.spread)
        w[0] = self.weight0_cov
        return w


class Unscented(Approximation):
    """Unscented transform with sigma-point spread ``alpha``, prior-knowledge ``beta``, ``kappa``.

    **Default ``alpha = 1``** (not RxInfer/ForneyLab's ``1e-3``): with ``alpha = 1`` and
    ``kappa = 0`` the points sit at ``m +- sqrt(d) sigma`` and all weights are non-negative
    (``Wm_0 = 0``, ``Wc_0 = 2``), so every covariance the transform produces is PSD and the backward
    messages are proper. With ``alpha = 1e-3`` the points sit at ``+-0.0017 sigma`` with weights of
    order ``-1e6``; in the paper's agent, a 1e12-variance control prior then puts the points
    where ``tanh`` is flat and the UT reports an engine-force variance of about 533 (true bound:
    ``0.04^2``), the state covariances blow up and the agent fails; ``alpha = 1`` gives a bounded
    force variance (about 5e-4) and the agent reaches its goal (see docs/nonlinear-nodes.md).

    Args:
        alpha: spread, ``> 0``. beta: ``Wc_0`` correction (2 is optimal for Gaussians).
        kappa: secondary spread, ``> -1`` so that ``d + kappa > 0`` for every ``d >= 1``.
        project_improper: project improper backward messages (see :class:`Approximation`).
    """

    def __init__(
        self,
        alpha: float = 1.0,
        beta: float = 2.0,
        kappa: float = 0.0,
        *,
        project_improper: bool = False,
    ) -> None:
        super().__init__(project_improper=project_improper)
        if not (math.isfinite(alpha) and alpha > 0.0):
            raise MessageError(f"Unscented: parameter 'alpha' must be finite and > 0, got {alpha}")
        if not math.isfinite(beta):
            raise MessageError(f"Unscented: parameter 'beta' must be finite, got {beta}")
        if not (math.isfinite(kappa) and kappa > -1.0):
            raise MessageError(f"Unscented: parameter 'kappa' must be finite and > -1, got {kappa}")
        self.alpha = float(alpha)
        self.beta = float(beta)
        self.kappa = float(kappa)

    def __repr__(self) -> str:
        return f"Unscented(alpha={self.alpha!r}, beta={self.beta!r}, kappa={self.kappa!r})"

    def statistics(
        self,
        f: Callable[..., np.ndarray],
        means: Sequence[np.ndarray],
        covs: Sequence[np.ndarray],
    ) -> SigmaEvaluation:
        """Sigma points, one evaluation of ``f`` (one call if batched) and the joint statistics.

        Args:
            f: the node function (calling protocol in :mod:`rxspike.approx.base`).
            means: input means ``(d_k,)``; covs: input covariances ``(d_k, d_k)``, symmetric PSD.

        Raises:
            MessageError: bad/non-finite inputs, a non-PSD covariance, or a bad ``f`` (named).
        """
        small = _small.small_inputs(means, covs, _sqrt.SMALL) if _small.ENABLED else None
        if small is not None:  # small: compiled kernels (same algorithm as below)
            sizes = small[0]
            c, wc0 = self._weights(sum(sizes))
            finite, ok, m, v, s, low, inv, points = _small.stack_sigma_points(
                small[1], small[2], math.sqrt(c)
            )
            if ok and finite:
                values = call_function(f, points, sizes)
                if values.shape[1] <= _sqrt.SMALL:
                    moments = _small.ut_moments(_small.plain(values), s, low, inv, c, wc0)
                    return self._evaluation(sizes, m, v, points, values, c, wc0, *moments)
                return self._evaluation(
                    sizes,
                    m,
                    v,
                    points,
                    values,
                    c,
                    wc0,
                    *_moments(values, s, low, inv.T, 1.0 / s, c, wc0),
                )
        if small is None or not finite:
            sizes, m, v = stack_inputs(means, covs)
            c, wc0 = self._weights(m.shape[0])
        s, root, root_inv_t, s_inv, _ = scaled_sqrt(v)
        offsets = (root * s[:, None]).T * math.sqrt(c)
        points = np.concatenate([m[None, :], m + offsets, m - offsets])
        values = call_function(f, points, sizes)
        return self._evaluation(
            sizes,
            m,
            v,
            points,
            values,
            c,
            wc0,
            *_moments(values, s, root, root_inv_t, s_inv, c, wc0),
        )

    def _weights(self, d: int) -> tuple[float, float]:
        """``(c, Wc_0)`` for a stacked input of dimension ``d``."""
        c = self.alpha * self.alpha * (d + self.kappa)
        return c, 1.0 - d / c + 1.0 - self.alpha * self.alpha + self.beta

    @staticmethod
    def _evaluation(
        sizes: tuple[int, ...],
        m: np.ndarray,
        v: np.ndarray,
        points: np.ndarray,
        values: np.ndarray,
        c: float,
        wc0: float,
        mean_out: np.ndarray,
        cov_out: np.ndarray,
        cross: np.ndarray,
        slope: np.ndarray,
        factors: np.ndarray,
    ) -> SigmaEvaluation:
        layout = block_layout(sizes)
        if wc0 >= 0.0:
            signs = layout[4]
        else:
            signs = np.ones(factors.shape[0])
            signs[-1] = -1.0
        return SigmaEvaluation(
            sizes=sizes,
            mean_in=m,
            cov_in=v,
            mean_out=mean_out,
            cov_out=cov_out,
            cross=cross,
            slope=slope,
            factors=factors,
            owner=layout[3],
            signs=signs,
            points=points,
            values=values,
            spread=c,
            weight0_cov=wc0,
        )


def _moments(
    values: np.ndarray,
    s: np.ndarray,
    root: np.ndarray,
    root_inv_t: np.ndarray,
    s_inv: np.ndarray,
    c: float,
    wc0: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """numpy UT moments ``(mean_out, cov_out, cross, slope, factors)`` from the ``(2d+1, p)``
    values at the sigma points, for ``V = diag(s) root root^T diag(s)`` (module docstring)."""
    d = s.shape[0]
    p = values.shape[1]
    y0, plus, minus = values[0], values[1 : d + 1], values[d + 1 :]
    w = 0.5 / c
    curv = plus + minus - 2.0 * y0
    dy0 = -w * curv.sum(axis=0)
    dmat = (plus - minus) * (w * math.sqrt(c))
    factors = np.empty((2 * d + 1, p))
    factors[:d] = dmat
    factors[d : 2 * d] = (curv + 2.0 * dy0) * math.sqrt(0.5 * w)
    factors[2 * d] = dy0 * math.sqrt(abs(wc0))
    if wc0 >= 0.0:
        cov_out = factors.T @ factors
    else:
        signed = factors.copy()
        signed[-1] *= -1.0
        cov_out = signed.T @ factors
        cov_out = (cov_out + cov_out.T) * 0.5
    return (
        y0 - dy0,
        cov_out,
        s[:, None] * (root @ dmat),
        (s_inv[:, None] * (root_inv_t @ dmat)).T,
        factors,
    )
