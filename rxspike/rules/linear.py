"""Deterministic linear node ``out = A in + b`` with ``A`` ``(k, d)`` and ``b`` ``(k,)``.

Forward (toward ``out``), for an inbound ``in`` message with moments ``(m, V)``:
``N(A m + b, A V A^T)`` (degenerate if ``k > rank A``). Without moments (flat, partly flat,
improper) the message is transformed exactly in canonical form when ``A`` is square and
invertible (``W' = A^-T W A^-1``, ``xi' = A^-T xi + W' b``); a flat message through a surjective
``A`` stays flat; other cases raise MessageError.

Backward (toward ``in``), in precision form ``W_in = A^T W_out A``,
``xi_in = A^T (xi_out - W_out b)``: no inverse of ``A`` or of ``W_out`` is needed, so it works for
non-square or rank-deficient ``A`` and for partly flat or improper ``out`` messages (the result is
then partly flat / improper). An ``out`` message without a canonical form (point mass or singular
covariance) is mapped back exactly through ``A^-1`` when ``A`` is square and invertible
(``N(A^-1 (m - b), A^-1 V A^-T)``); otherwise the backward message is a degenerate constraint that
no Gaussian form represents and MessageError is raised (add observation noise, e.g. with
:mod:`rxspike.rules.linear_gaussian`).
"""

from __future__ import annotations

import numpy as np

from rxspike import _kernels as K
from rxspike.errors import MessageError
from rxspike.gaussian import Gaussian
from rxspike.gaussian.slots import _apply

__all__ = ["backward", "check_shape", "forward", "invertible_inverse"]

_COND_TOL = 1e-12


def invertible_inverse(A: np.ndarray) -> np.ndarray | None:
    """Inverse of a square ``A``, or None (non-square, singular or numerically singular).

    The test is made on the equilibrated matrix ``B = D_r A D_c`` (rows, then columns scaled to
    unit max-norm), whose singular values must satisfy ``s_min > 1e-12 s_max``: so it does not
    depend on the units of the variables (``diag(1e6, 1e-7)`` is invertible). The inverse is
    ``D_c B^-1 D_r``.
    """
    if A.shape[0] != A.shape[1]:
        return None
    rows = np.abs(A).max(axis=1)
    if not (rows > 0.0).all():
        return None
    B = A / rows[:, None]
    cols = np.abs(B).max(axis=0)
    if not (cols > 0.0).all():
        return None
    B = B / cols[None, :]
    s = np.linalg.svd(B, compute_uv=False)
    if not s[-1] > _COND_TOL * s[0]:
        return None
    inv: np.ndarray = (np.linalg.inv(B) / cols[:, None]) / rows[None, :]
    return inv


def check_shape(A: np.ndarray, dim: int, side: int, what: str) -> None:
    """MessageError unless ``A`` is 2-D with ``A.shape[side] == dim`` (side 1: in, 0: out)."""
    if A.ndim != 2 or A.shape[side] != dim:
        raise MessageError(
            f"linear.{what}: matrix A has shape {A.shape}, incompatible with a {dim}-dimensional "
            f"{'in' if side == 1 else 'out'} message"
        )


def _kernel(A: np.ndarray, b: np.ndarray | None) -> tuple[np.ndarray, int]:
    """``(params, flags)`` of a node's validated ``A`` and ``b`` for the kernels of
    :mod:`rxspike._kernels` (``OP_LINEAR_FWD``, ``OP_LINEAR_BWD``; made once, by the node)."""
    return K.pack(A, b), K.HAS_B if b is not None else 0


def forward(
    m_in: Gaussian,
    A: np.ndarray,
    b: np.ndarray | None = None,
    packed: tuple[np.ndarray, int] | None = None,
) -> Gaussian:
    """Message toward ``out`` for ``out = A in + b`` (see module docstring). ``packed``: the
    node's :func:`_kernel`, whose compiled rule makes the regular cases."""
    check_shape(A, m_in.dim, 1, "forward")
    if packed is not None and K.ENABLED[0]:
        message = _apply(K.OP_LINEAR_FWD, m_in, None, A.shape[0], packed[0], 0, packed[1])
        if message is not None:
            return message
    if m_in.has_moments:
        m = A @ m_in.mean
        if b is not None:
            m = m + b
        return Gaussian.from_moments(m, A @ m_in.cov @ A.T, validate=False)
    A_inv = invertible_inverse(A)
    if A_inv is not None:
        W = A_inv.T @ m_in.precision @ A_inv
        xi = A_inv.T @ m_in.xi
        if b is not None:
            xi = xi + W @ b
        return Gaussian.from_canonical(xi, W, validate=False)
    if m_in.is_flat and np.linalg.matrix_rank(A) == A.shape[0]:
        return Gaussian.flat(A.shape[0])
    raise MessageError(
        f"linear.forward: the in message has no moment form (flat, partly flat or improper) and "
        f"A {A.shape} is not invertible; the out message is not representable"
    )


def backward(
    m_out: Gaussian,
    A: np.ndarray,
    b: np.ndarray | None = None,
    packed: tuple[np.ndarray, int] | None = None,
) -> Gaussian:
    """Message toward ``in`` for ``out = A in + b`` (see module docstring). ``packed``: as in
    :func:`forward`."""
    check_shape(A, m_out.dim, 0, "backward")
    if packed is not None and K.ENABLED[0]:
        message = _apply(K.OP_LINEAR_BWD, m_out, None, A.shape[1], packed[0], 0, packed[1])
        if message is not None:
            return message
    if m_out.has_canonical:
        W = m_out.precision
        xi = m_out.xi if b is None else m_out.xi - W @ b
        return Gaussian.from_canonical(A.T @ xi, A.T @ (W @ A), validate=False)
    A_inv = invertible_inverse(A)
    if A_inv is None:
        kind = "a point mass" if m_out.is_point else "degenerate (singular covariance)"
        raise MessageError(
            f"linear.backward: the out message is {kind}, so it has no precision form, and A "
            f"{A.shape} is not invertible; the backward message is a degenerate constraint "
            f"that cannot be represented (add observation noise, e.g. a linear_gaussian node)"
        )
    m = m_out.mean if b is None else m_out.mean - b
    return Gaussian.from_moments(A_inv @ m, A_inv @ m_out.cov @ A_inv.T, validate=False)
