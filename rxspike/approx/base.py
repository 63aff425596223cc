"""Shared pieces of the delta-node approximations (unscented transform, linearisation).

A delta node ``out = f(in_1, ..., in_N)`` is approximated, for one set of incoming forward
messages ``N(m_k, V_k)`` on its inputs, by a *statistical linearisation*: the inputs are stacked
into one joint Gaussian ``x = (in_1, ..., in_N)`` with block-diagonal covariance
``V = blkdiag(V_1, ..., V_N)`` (the inputs' messages are independent), and the method produces
the joint Gaussian of ``(x, out)``::

    mean (m, m_out),   covariance [[V, C], [C^T, V_out]]

together with the slope ``A = C^T V^+`` (``out ~= A x + b``) and the split of ``V_out`` into a
part explained linearly by each input, ``E_k = A_k V_k A_k^T``, and a residual ``R`` (the part no
linear function of the inputs explains; zero for linearisation, PSD for the unscented transform
with non-negative weights)::

    V_out = R + sum_k E_k

This split lets the backward messages be formed without subtracting large covariances
(see :mod:`rxspike.approx.conditioning`). :class:`JointStatistics` holds it; one evaluation of
``f`` serves the forward message and every backward message of one node in one pass.

Function-calling protocol (both methods):

- ``f`` takes the inputs as separate positional arrays, in interface order.
- If ``f`` is *batched* (``f.batched`` is true, e.g. made with :func:`batched`), it is called
  **once** with arrays of shape ``(n_points, d_k)`` per input and must return shape
  ``(n_points, d_out)`` (``(n_points,)`` is accepted for ``d_out = 1``).
- Otherwise it is called once per point with 1-D arrays of shape ``(d_k,)`` and must return an
  array of ``d_out`` numbers (a scalar is accepted for ``d_out = 1``).
- The arrays passed in are read-only views. Any exception raised by ``f``, a wrong shape, or a
  NaN/inf result raises :class:`rxspike.errors.MessageError` (a ``ValueError``) naming ``f``;
  the reactive node turns it into a ``RuleError`` naming node and edge.
"""

from __future__ import annotations

import functools
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from rxspike.approx.conditioning import BackwardMessages, backward_messages
from rxspike.approx.layout import block_layout
from rxspike.errors import MessageError

__all__ = [
    "Approximation",
    "JointStatistics",
    "batched",
    "call_function",
    "function_name",
    "is_batched",
    "stack_inputs",
]


def batched(f: Callable[..., np.ndarray]) -> Callable[..., np.ndarray]:
    """Mark ``f`` as batched: it accepts ``(n_points, d_k)`` arrays and returns ``(n_points, d)``.

    Returns a thin wrapper (``f`` itself is not modified, so ufuncs such as ``np.tanh`` work)."""

    @functools.wraps(f)
    def wrapper(*args: np.ndarray) -> np.ndarray:
        return f(*args)

    wrapper.batched = True  # type: ignore[attr-defined]  # a function attribute, is_batched reads it
    return wrapper


def is_batched(f: Callable[..., np.ndarray]) -> bool:
    """True if ``f`` declares (attribute ``batched``) that it evaluates many points per call."""
    return bool(getattr(f, "batched", False))


def function_name(f: object) -> str:
    """A readable name for ``f`` for error messages (qualified name, else ``repr``)."""
    name = getattr(f, "__qualname__", None) or getattr(f, "__name__", None)
    return str(name) if name else repr(f)


def stack_inputs(
    means: Sequence[np.ndarray], covs: Sequence[np.ndarray]
) -> tuple[tuple[int, ...], np.ndarray, np.ndarray]:
    """Stack input messages into one joint Gaussian with block-diagonal covariance.

    Args:
        means: one mean per input, shape ``(d_k,)`` (a scalar is read as ``(1,)``).
        covs: one covariance per input, shape ``(d_k, d_k)`` (a scalar is read as ``(1, 1)``);
            symmetric positive semi-definite (the lower triangle is what the Cholesky reads).

    Returns:
        ``(sizes, m, V)``: the input sizes, joint mean ``(d,)``, joint covariance ``(d, d)``.

    Raises:
        MessageError: on a count/shape mismatch or a NaN/inf entry (a flat input message has no
            covariance and cannot be pushed through a nonlinear function).
    """
    if len(means) != len(covs) or not means:
        raise MessageError(
            f"need one mean and one covariance per input, got {len(means)} means and "
            f"{len(covs)} covariances"
        )
    ms = [np.asarray(mu, dtype=np.float64).reshape(-1) for mu in means]
    sizes = tuple(mu.shape[0] for mu in ms)
    d = sum(sizes)
    m = np.concatenate(ms) if len(ms) > 1 else ms[0]
    joint = np.zeros((d, d))
    start = 0
    for k, (size, cov) in enumerate(zip(sizes, covs, strict=True)):
        block = np.asarray(cov, dtype=np.float64)
        if block.size != size * size:
            raise MessageError(
                f"input {k}: covariance shape {block.shape} does not match mean shape ({size},)"
            )
        joint[start : start + size, start : start + size] = block.reshape(size, size)
        start += size
    if not (math.isfinite(float(m.sum())) and math.isfinite(float(joint.sum()))):
        bad = [
            k
            for k, sl in enumerate(block_layout(sizes)[2])
            if not (np.isfinite(m[sl]).all() and np.isfinite(joint[sl, sl]).all())
        ]
        if bad:
            raise MessageError(
                f"input(s) {bad}: mean or covariance contains NaN or inf (a flat or partly flat "
                f"message cannot be pushed through a nonlinear function)"
            )
    return sizes, m, joint


def call_function(
    f: Callable[..., np.ndarray], points: np.ndarray, sizes: tuple[int, ...]
) -> np.ndarray:
    """Evaluate ``f`` at the rows of ``points`` ``(n, d)`` following the calling protocol.

    Returns the values, shape ``(n, d_out)``. Raises :class:`MessageError` naming ``f`` if it
    raises, returns a wrong or inconsistent shape, or returns NaN/inf.
    """
    slices = block_layout(sizes)[2]
    n = points.shape[0]
    points.flags.writeable = False
    args = [points[:, sl] for sl in slices]
    try:
        if is_batched(f):
            raw = f(*args)
            values = np.asarray(raw, dtype=np.float64)
            if values.ndim == 1 and values.shape[0] == n:
                values = values[:, None]
            if values.ndim != 2 or values.shape[0] != n:
                raise MessageError(
                    f"batched function {function_name(f)!r} returned shape {values.shape} for "
                    f"{n} points with input shapes {[a.shape for a in args]}; expected "
                    f"({n}, d_out)"
                )
        else:
            rows = [
                np.asarray(f(*(a[i] for a in args)), dtype=np.float64).reshape(-1)
                for i in range(n)
            ]
            if len({r.shape for r in rows}) != 1 or rows[0].size == 0:
                raise MessageError(
                    f"function {function_name(f)!r} returned outputs of inconsistent or empty "
                    f"shapes {sorted({r.shape for r in rows})} at the {n} evaluation points"
                )
            values = np.stack(rows)
    except MessageError:
        raise
    except Exception as exc:
        raise MessageError(
            f"function {function_name(f)!r} raised {type(exc).__name__}: {exc} (called with "
            f"input shapes {[a.shape for a in args] if is_batched(f) else list(sizes)})"
        ) from exc
    if not math.isfinite(float(values.sum())) and not np.isfinite(values).all():
        row = int(np.flatnonzero(~np.isfinite(values).all(axis=1))[0])
        raise MessageError(
            f"function {function_name(f)!r} returned NaN or inf {values[row].tolist()} at input "
            f"point {points[row].tolist()}"
        )
    return values


@dataclass(frozen=True, eq=False)
class JointStatistics:
    """Joint Gaussian of a delta node's stacked inputs and output (see module docstring).

    Attributes (``d = sum(sizes)``, ``p = d_out``, ``N = len(sizes)``):
        sizes: input dimensions ``(d_1, ..., d_N)``.
        mean_in: ``(d,)`` stacked input mean; ``cov_in``: ``(d, d)`` block-diagonal covariance.
        mean_out: ``(p,)`` output mean; ``cov_out``: ``(p, p)`` output covariance (may be
            singular, e.g. for a point-mass input or a rank-deficient ``f``).
        cross: ``(d, p)`` input-output cross-covariance ``C``.
        slope: ``(p, d)`` statistical-linearisation matrix ``A = C^T V^+`` (the Jacobian for
            linearisation); zero in input directions of zero variance for the unscented transform.
        factors, owner, signs: ``(r, p)``, ``(r,)``, ``(r,)``: the output covariance as a
            signed sum of outer products, ``V_out = sum_i signs_i f_i f_i^T`` (rows ``f_i``).
            Rows with ``owner_i = k`` are explained linearly by input k (they sum to
            ``E_k = A_k V_k A_k^T``); rows with ``owner_i = -1`` form the residual ``R``. Signs
            are +1 except for a negative unscented centre weight (``alpha < 1``).
    """

    sizes: tuple[int, ...]
    mean_in: np.ndarray
    cov_in: np.ndarray
    mean_out: np.ndarray
    cov_out: np.ndarray
    cross: np.ndarray
    slope: np.ndarray
    factors: np.ndarray
    owner: np.ndarray
    signs: np.ndarray

    @property
    def explained(self) -> np.ndarray:
        """``(N, p, p)`` output covariance explained linearly by each input, ``E_k``."""
        member = self.owner[None, :] == np.arange(self.n_inputs)[:, None]
        weighted = self.factors * self.signs[:, None]
        explained: np.ndarray = np.einsum(
            "kr,ra,rb->kab", member.astype(float), weighted, self.factors
        )
        return explained

    @property
    def residual(self) -> np.ndarray:
        """``(p, p)`` output covariance not explained linearly by any input, ``R``."""
        rows = self.owner < 0
        residual: np.ndarray = (self.factors[rows] * self.signs[rows, None]).T @ self.factors[rows]
        return residual

    @property
    def n_inputs(self) -> int:
        """Number of inputs N."""
        return len(self.sizes)

    @property
    def dim_out(self) -> int:
        """Output dimension p."""
        return int(self.mean_out.shape[0])

    @property
    def slices(self) -> tuple[slice, ...]:
        """Slices of each input's block in the stacked input vector."""
        return block_layout(self.sizes)[2]

    @property
    def block_index(self) -> np.ndarray:
        """``(d,)`` index of the input each stacked coordinate belongs to (read-only)."""
        return block_layout(self.sizes)[1]

    @property
    def membership(self) -> np.ndarray:
        """``(N, d)`` 0/1 matrix: row k marks the coordinates of input k (read-only)."""
        return block_layout(self.sizes)[0]


class Approximation(ABC):
    """Base of the delta-node approximation methods (:class:`~rxspike.approx.Unscented`,
    :class:`~rxspike.approx.Linearization`).

    Subclasses implement :meth:`statistics`; the backward (conditioning) and inverse rules are
    shared. Improper backward messages (negative precision eigenvalues) are returned exactly by
    default and flagged in :class:`~rxspike.approx.conditioning.BackwardMessages`; with
    ``project_improper=True`` they are projected to the nearest proper message (negative
    eigenvalues clipped to zero) and still flagged. An approximation holds settings only (no
    counters, no cache), so one instance can serve any number of nodes; the rules on Gaussian
    messages are in :mod:`rxspike.rules.nonlinear`.
    """

    def __init__(self, *, project_improper: bool = False) -> None:
        self.project_improper = bool(project_improper)

    @abstractmethod
    def statistics(
        self,
        f: Callable[..., np.ndarray],
        means: Sequence[np.ndarray],
        covs: Sequence[np.ndarray],
    ) -> JointStatistics:
        """Joint statistics of ``(inputs, f(inputs))`` for input messages ``N(means[k], covs[k])``.

        ``f`` follows the calling protocol of :mod:`rxspike.approx.base`. The forward message is
        ``N(stats.mean_out, stats.cov_out)``; pass the result to :meth:`backward` for the
        backward messages (no further evaluation of ``f``).
        """

    def backward(
        self,
        stats: JointStatistics,
        *,
        xi: np.ndarray | None = None,
        precision: np.ndarray | None = None,
        mean: np.ndarray | None = None,
        cov: np.ndarray | None = None,
    ) -> BackwardMessages:
        """Backward messages to all inputs given the output's backward message.

        Give the output's message as ``(xi, precision)`` (canonical; flat or partly flat
        allowed) or ``(mean, cov)`` (moments; point mass allowed). See
        :func:`rxspike.approx.conditioning.backward_messages`; improper results are flagged
        (``result.improper``, ``result.n_improper``) and projected only if ``project_improper``
        is set.
        """
        return backward_messages(
            stats, xi=xi, precision=precision, mean=mean, cov=cov, project=self.project_improper
        )

    def inverse(
        self,
        inverse: Callable[..., np.ndarray],
        out_mean: np.ndarray,
        out_cov: np.ndarray,
        other_means: Sequence[np.ndarray] = (),
        other_covs: Sequence[np.ndarray] = (),
    ) -> tuple[np.ndarray, np.ndarray]:
        """Backward message to input k through a known inverse ``in_k = inverse(out, *others)``.

        The output's backward message ``N(out_mean, out_cov)`` and the forward messages of the
        other inputs (in interface order, input k left out) are pushed through ``inverse`` with
        this method, as RxInfer's ``DeltaMeta(inverse=...)`` does. ``inverse`` follows the
        calling protocol. Returns the message's ``(mean (d_k,), cov (d_k, d_k))``.
        """
        stats = self.statistics(inverse, [out_mean, *other_means], [out_cov, *other_covs])
        return stats.mean_out, stats.cov_out
