"""Linearisation (extended Kalman / first-order Taylor) for delta nodes.

At the stacked mean ``m`` of the inputs' forward messages (not of the posterior, as in RxInfer),
``f(x) ~= f(m) + J (x - m)``, so for ``x ~ N(m, V)``::

    m_y = f(m),   V_y = J V J^T = sum_k J_k V_k J_k^T,   C = V J^T,   A = J,   R = 0

``V_y`` is kept as the factor ``F = (J L)^T`` (``L L^T = V``, scaled Cholesky), ``V_y = F^T F``,
whose rows are owned by the input of their coordinate.

The Jacobian ``J`` ``(p, d)`` is user supplied or taken by central finite differences with the
scale-aware step ``h_j = step * max(|m_j|, 1)``: the default ``step = eps^(1/3) ~= 6e-6`` balances
truncation (``O(h^2)``) against round-off (``O(eps / h)``), and the step is rounded so that
``m_j + h_j`` is exactly representable. All ``2d + 1`` points go to ``f`` in one call if it is
batched. Backward messages use the shared conditioning (:mod:`rxspike.approx.conditioning`); for
linearisation they are exactly the linear-Gaussian messages of ``y = J x + b``, and unlike the
unscented transform they carry information to a point-mass input.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from rxspike.approx.base import (
    Approximation,
    JointStatistics,
    call_function,
    function_name,
    stack_inputs,
)
from rxspike.approx.layout import block_layout
from rxspike.approx.sqrt import scaled_sqrt
from rxspike.errors import MessageError

__all__ = ["DEFAULT_STEP", "Linearization"]

DEFAULT_STEP = float(np.finfo(float).eps ** (1.0 / 3.0))
"""Relative finite-difference step (about 6.06e-6)."""


class Linearization(Approximation):
    """First-order Taylor approximation of the node function at the inputs' forward means.

    Args:
        jacobian: optional ``jacobian(*means) -> J``, called with the input means ``(d_k,)``;
            returns the joint Jacobian ``(p, d)`` or a sequence of per-input blocks ``(p, d_k)``.
            Without it, central finite differences are used (``2d + 1`` evaluations of ``f``).
        step: relative finite-difference step (``h_j = step * max(|m_j|, 1)``), ``> 0``.
        project_improper: project improper backward messages (see :class:`Approximation`).
    """

    def __init__(
        self,
        jacobian: Callable[..., np.ndarray | Sequence[np.ndarray]] | None = None,
        step: float = DEFAULT_STEP,
        *,
        project_improper: bool = False,
    ) -> None:
        super().__init__(project_improper=project_improper)
        if not (math.isfinite(step) and step > 0.0):
            raise MessageError(
                f"Linearization: parameter 'step' must be finite and > 0, got {step}"
            )
        self.jacobian = jacobian
        self.step = float(step)

    def __repr__(self) -> str:
        jac = "None" if self.jacobian is None else function_name(self.jacobian)
        return f"Linearization(jacobian={jac}, step={self.step!r})"

    def _given_jacobian(self, m: np.ndarray, sizes: tuple[int, ...], p: int) -> np.ndarray:
        """The user's Jacobian at the stacked mean, validated to shape ``(p, d)``."""
        jac_f = self.jacobian
        assert jac_f is not None
        slices = block_layout(sizes)[2]
        name = function_name(jac_f)
        try:
            raw = jac_f(*(m[sl] for sl in slices))
            if isinstance(raw, (list, tuple)) and len(raw) == len(sizes) and len(sizes) > 1:
                jac = np.hstack(
                    [
                        np.asarray(b, dtype=np.float64).reshape(p, size)
                        for b, size in zip(raw, sizes, strict=True)
                    ]
                )
            else:
                jac = np.asarray(raw, dtype=np.float64).reshape(p, m.shape[0])
        except Exception as exc:
            raise MessageError(
                f"jacobian {name!r} failed or returned a wrong shape ({type(exc).__name__}: "
                f"{exc}); expected ({p}, {m.shape[0]}) or per-input blocks (p, d_k) for input "
                f"sizes {list(sizes)}"
            ) from exc
        if not np.isfinite(jac).all():
            raise MessageError(f"jacobian {name!r} returned NaN or inf at {m.tolist()}")
        return jac

    def statistics(
        self,
        f: Callable[..., np.ndarray],
        means: Sequence[np.ndarray],
        covs: Sequence[np.ndarray],
    ) -> JointStatistics:
        """Linearise ``f`` at the stacked input mean and form the joint statistics.

        Args:
            f: the node function (calling protocol in :mod:`rxspike.approx.base`).
            means: input means ``(d_k,)``; covs: input covariances ``(d_k, d_k)``, symmetric PSD.

        Raises:
            MessageError: bad/non-finite inputs or a bad ``f`` / ``jacobian`` (named).
        """
        sizes, m, v = stack_inputs(means, covs)
        d = m.shape[0]
        if self.jacobian is None:
            h = self.step * np.maximum(np.abs(m), 1.0)
            h = (m + h) - m
            points = np.empty((2 * d + 1, d))
            points[0] = m
            points[1 : d + 1] = m + np.diag(h)
            points[d + 1 :] = m - np.diag(h)
            values = call_function(f, points, sizes)
            width = np.diagonal(points[1 : d + 1]) - np.diagonal(points[d + 1 :])
            jac = ((values[1 : d + 1] - values[d + 1 :]) / width[:, None]).T
        else:
            values = call_function(f, m[None, :], sizes)
            jac = self._given_jacobian(m, sizes, values.shape[1])
        s, root, _, _, _ = scaled_sqrt(v)
        factors = (jac @ (root * s[:, None])).T
        layout = block_layout(sizes)
        return JointStatistics(
            sizes=sizes,
            mean_in=m,
            cov_in=v,
            mean_out=values[0],
            cov_out=factors.T @ factors,
            cross=v @ jac.T,
            slope=jac,
            factors=factors,
            owner=layout[1],
            signs=layout[4][:d],
        )
