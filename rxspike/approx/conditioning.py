"""Conditioning a delta node's joint (inputs, output) Gaussian on the output's backward message.

Given :class:`~rxspike.approx.base.JointStatistics` (joint Gaussian of the stacked inputs ``x``
and the output ``y``) and the message ``mu_b(y)`` arriving at the output, two things are needed:

1. **The conditioned joint** (RTS / Kalman update, :func:`condition_joint`): the posterior
   ``q(x, y) ~ N((x, y); joint) mu_b(y)`` restricted to ``x`` and to ``y``.
2. **The backward message to each input k** (:func:`backward_messages`): ``q(x_k)`` (marginalise
   first) divided by the forward message ``N(m_k, V_k)`` (then divide). Written out, this is
   exactly the Gaussian belief-propagation message through the per-input statistical
   linearisation ``y ~= A_k x_k + b_k + e_k``, ``e_k ~ N(0, Q_k)``::

       Q_k = R + sum_{i != k} E_i          b_k = m_y - A_k m_k
       M_k = (Q_k + V_b)^-1                (formed as below, never inverting V_b)
       W_k = A_k^T M_k A_k                 xi_k = A_k^T M_k (m_b - b_k)

   The identity ``q(x_k) / N(m_k, V_k) = that message`` is exact algebra (Woodbury), so nothing is
   lost; numerically it is far better than forming ``inv(V_k') - inv(V_k)``: no precision of a
   1e12-variance input is subtracted from another, a flat backward message gives exactly zero,
   and ``Q_k`` is summed from PSD parts (never ``V_y - E_k``).

How ``M_k`` is formed (backward covariances are never inverted). ``Q_k = F_k^T F_k`` is kept
as factor rows (:class:`JointStatistics`), and the backward message as a square root ``G`` of its
precision: ``G^T G = W_b``. Then ``M_k = G^T (I + H_k^T H_k)^-1 G`` with ``H_k = F_k G^T``, and
``(I + H_k^T H_k) = R_k^T R_k`` comes from a QR (modified Gram-Schmidt) of the stacked ``[I; H_k]``
without forming ``H_k^T H_k``; so ``M_k = K_k^T K_k`` with ``K_k = R_k^-T G``, and
``W_k = (K_k A_k)^T (K_k A_k)`` is PSD by construction. Working with square roots keeps errors
relative to ``|H_k|``, not ``|H_k|^2``: with a 1e12-variance control and a 1e-8 goal variance
``|W_b Q_k|`` reaches ~1e17, where forming ``I + W_b Q_k`` would lose the ``I`` entirely.

- canonical message, PD ``W_b``: ``G = T^T`` from the scaled Cholesky ``W_b = T T^T``;
  ``G m_b = T^-1 xi_b``;
- canonical, singular ``W_b`` (partly flat): ``G = diag(sqrt(lam)) U^T`` from ``eigh``, zero
  rows for zero eigenvalues; flat (``W_b = 0``) gives exactly zero messages;
- moment form, PD ``V_b`` (e.g. the tight 1e-8 goal): ``G = T^-1`` with ``V_b = T T^T``
  (scaled Cholesky of a PD matrix: safe);
- moment form, singular ``V_b`` (point mass): QR of ``[F_k; V_b^(1/2)]`` directly,
  ``M_k = R_k^-1 R_k^-T``; if ``R_k`` is singular the point mass pins a direction in which the
  output does not vary, the message would be a hard constraint, and :class:`MessageError` is
  raised.

Improper results: with PSD ``Q_k`` (all factor signs positive: the unscented transform with
``Wc_0 >= 0``, e.g. ``alpha = 1``, or linearisation) and a proper backward message every ``W_k``
is PSD (the square-root path above). A negative centre weight (``Wc_0 < 0``) or an improper
incoming message uses the exact direct form ``M_k = (I + W_b Q_k)^-1 W_b`` (or
``(Q_k + V_b)^-1``) by a linear solve and can make ``W_k`` indefinite. By default the exact
result is returned and flagged (``BackwardMessages.improper``); with ``project=True`` negative
precision eigenvalues are clipped to zero (see :func:`project_proper`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from rxspike.approx import small as _small
from rxspike.approx import sqrt as _sqrt
from rxspike.approx.layout import block_layout
from rxspike.approx.sqrt import scaled_sqrt
from rxspike.errors import MessageError

if TYPE_CHECKING:
    from rxspike.approx.base import JointStatistics

__all__ = [
    "IMPROPER_TOL",
    "BackwardMessages",
    "backward_messages",
    "condition_joint",
    "project_proper",
]

IMPROPER_TOL = 1e-10
"""A precision is improper if its smallest eigenvalue is below ``-IMPROPER_TOL`` times its
largest absolute eigenvalue (round-off of an exactly PSD result stays well inside this)."""


@dataclass(frozen=True, eq=False)
class BackwardMessages:
    """Backward messages to the inputs of one delta node, in canonical form.

    Attributes:
        xi: per input, weighted mean ``W_k m_k``, shape ``(d_k,)``.
        precision: per input, precision ``W_k``, shape ``(d_k, d_k)`` (singular = partly flat).
        improper: per input, whether the exact ``W_k`` had a negative eigenvalue.
        projected: whether improper results were projected (``project=True``); if not, they are
            returned exactly.
    """

    xi: tuple[np.ndarray, ...]
    precision: tuple[np.ndarray, ...]
    improper: tuple[bool, ...]
    projected: bool

    @property
    def n_improper(self) -> int:
        """How many of the exact messages were improper."""
        return sum(self.improper)


def _incoming(
    p: int,
    xi: np.ndarray | None,
    precision: np.ndarray | None,
    mean: np.ndarray | None,
    cov: np.ndarray | None,
) -> tuple[bool, np.ndarray, np.ndarray]:
    """Validate the output's backward message: ``(canonical, vector, matrix)``."""
    canonical = xi is not None and precision is not None
    moments = mean is not None and cov is not None
    given = sum(a is not None for a in (xi, precision, mean, cov))
    if canonical == moments or given != 2:
        raise MessageError(
            "give the output's backward message either as (xi, precision) or as (mean, cov)"
        )
    vec, mat = (xi, precision) if canonical else (mean, cov)
    vec = np.asarray(vec, dtype=np.float64).reshape(-1)
    mat = np.asarray(mat, dtype=np.float64)
    if vec.shape != (p,) or mat.size != p * p:
        raise MessageError(
            f"output backward message has shapes {vec.shape}, {mat.shape}; the node's output "
            f"has dimension {p}"
        )
    mat = mat.reshape(p, p)
    if not math.isfinite(float(vec.sum()) + float(mat.sum())) and not (
        np.isfinite(vec).all() and np.isfinite(mat).all()
    ):
        raise MessageError("output backward message contains NaN or inf")
    return canonical, vec, mat


def _solve(lhs: np.ndarray, rhs: np.ndarray, what: str) -> np.ndarray:
    """``lhs^-1 rhs`` (batched); MessageError if singular or the result is not finite."""
    try:
        sol = np.linalg.solve(lhs, rhs)
    except np.linalg.LinAlgError:
        sol = None
    if sol is None or not np.isfinite(sol).all():
        raise MessageError(
            f"{what} is singular: the output's backward message pins a direction in which the "
            f"output does not vary (the message to the input would be a hard constraint), or "
            f"the backward message is improper"
        )
    return sol


def _whiten(
    stats: JointStatistics,
    mask: np.ndarray,
    offsets: np.ndarray,
    canonical: bool,
    vec: np.ndarray,
    mat: np.ndarray,
) -> tuple[bool, np.ndarray, np.ndarray]:
    """For each row k of ``mask`` (``(n, r)``, selecting factor rows into ``Q_k``) return the
    pieces of ``M_k = (Q_k + V_b)^-1`` and ``g_k = M_k (m_b - offsets_k)``.

    Returns ``(True, K, t)`` with ``M_k = K_k^T K_k``, ``g_k = K_k^T t_k`` (square-root path,
    PSD by construction) or ``(False, M, g)`` (direct path: negative factor signs or an improper
    incoming message).
    """
    p = stats.dim_out
    n = mask.shape[0]
    fac = mask[:, :, None] * stats.factors[None, :, :]
    positive = bool((stats.signs > 0.0).all())
    if positive and canonical:
        roots = _root_of(mat, inverse=False)
        if roots is not None:  # PD precision: G = T^T, G m_b = T^-1 xi_b
            return _rooted(fac, roots[0], roots[1] @ vec, offsets)
        lam, u = np.linalg.eigh(mat)
        top = max(float(np.abs(lam).max()), 1e-300)
        if lam[0] >= -IMPROPER_TOL * top:  # partly flat (or flat)
            keep = lam > p * np.finfo(float).eps * top
            r = np.sqrt(np.where(keep, lam, 0.0))
            g_root = r[:, None] * u.T  # g_root^T g_root = W_b
            g_mean = np.where(keep, 1.0 / np.where(keep, r, 1.0), 0.0) * (u.T @ vec)
            return _rooted(fac, g_root, g_mean, offsets)
    if positive and not canonical:
        roots = _root_of(mat, inverse=True)
        if roots is not None:  # PD covariance: G = T^-1 (never a singular V_b)
            return _rooted(fac, roots[0], roots[1] @ vec, offsets)
        s, root, _, _, _ = scaled_sqrt(mat)
        cov_rows = (root * s[:, None]).T  # rows r_i with sum r_i r_i^T = V_b
        stack = np.concatenate([fac, np.broadcast_to(cov_rows, (n, p, p))], axis=1)
        r_mat = _triangular_r(stack)
        diag = np.abs(np.diagonal(r_mat, axis1=1, axis2=2))
        if (diag.min(axis=1) <= 1e-13 * diag.max(axis=1)).any():
            raise MessageError(
                "Q_k + V_b is singular: the output's backward message pins a direction in "
                "which the output does not vary (the message to the input would be a hard "
                "constraint)"
            )
        k_mat = _inv_t(r_mat)
        return True, k_mat, (k_mat @ (vec - offsets)[:, :, None])[:, :, 0]
    q = (fac * stats.signs[None, :, None]).transpose(0, 2, 1) @ fac
    if canonical:
        rhs = np.concatenate(
            [np.broadcast_to(mat, (n, p, p)), (vec - offsets @ mat.T)[:, :, None]], axis=2
        )
        sol = _solve(np.eye(p) + mat @ q, rhs, "I + W_b Q_k")
    else:
        eye = np.broadcast_to(np.eye(p), (n, p, p))
        sol = _solve(
            q + mat, np.concatenate([eye, (vec - offsets)[:, :, None]], axis=2), "Q_k + V_b"
        )
    return False, sol[:, :, :p], sol[:, :, p]


def _triangular_r(a: np.ndarray) -> np.ndarray:
    """The ``(n, p, p)`` upper-triangular ``R`` of ``a = Q R`` for a stack ``(n, m, p)``, by
    modified Gram-Schmidt over the ``p`` (few) columns, vectorised over the stack. ``R^T R =
    a^T a`` is obtained without forming ``a^T a``: errors are relative to ``|a|``, not ``|a|^2``."""
    n, _, p = a.shape
    r = np.zeros((n, p, p))
    q = a.copy()
    for j in range(p):
        col = q[:, :, j]
        norm = np.sqrt((col * col).sum(axis=1))
        r[:, j, j] = norm
        if j + 1 < p:
            unit = col / np.where(norm > 0.0, norm, 1.0)[:, None]
            proj = np.einsum("nm,nmk->nk", unit, q[:, :, j + 1 :])
            r[:, j, j + 1 :] = proj
            q[:, :, j + 1 :] -= unit[:, :, None] * proj[:, None, :]
    return r


def _inv_t(r: np.ndarray) -> np.ndarray:
    """``R^-T`` for a stack of invertible upper-triangular ``(n, p, p)`` matrices."""
    p = r.shape[1]
    if p == 1:
        inverse: np.ndarray = 1.0 / r
        return inverse
    if p == 2:
        a, b, c = r[:, 0, 0], r[:, 0, 1], r[:, 1, 1]
        out = np.zeros_like(r)
        out[:, 0, 0] = 1.0 / a
        out[:, 1, 0] = -b / (a * c)
        out[:, 1, 1] = 1.0 / c
        return out
    return np.linalg.inv(r.transpose(0, 2, 1))


def _root_of(mat: np.ndarray, inverse: bool) -> tuple[np.ndarray, np.ndarray] | None:
    """For a numerically PD ``(p, p)`` matrix ``A = T T^T`` (``T = diag(t) L``, scaled
    Cholesky): ``(T^T, T^-1)`` if ``inverse`` is False (``G = T^T``: ``G^T G = A``), else
    ``(T^-1, T^-1)`` (``G = T^-1``: ``G^T G = A^-1``); the second item maps ``A x`` or ``x`` to
    ``G x`` (see callers). ``None`` if ``A`` is singular."""
    s, root, root_inv_t, s_inv, regular = scaled_sqrt(mat)
    if not regular:
        return None
    t_inv = root_inv_t.T * s_inv[None, :]  # (diag(s) root)^-1
    if inverse:
        return t_inv, t_inv
    return (root * s[:, None]).T, t_inv


def _rooted(
    fac: np.ndarray, g_root: np.ndarray, g_target: np.ndarray, offsets: np.ndarray
) -> tuple[bool, np.ndarray, np.ndarray]:
    """Square-root path: ``M_k = G^T (I + H_k^T H_k)^-1 G`` with ``H_k = F_k G^T``, through the
    triangular factor of the stacked ``[I; H_k]``; ``g_target = G m_b``."""
    n, _, p = fac.shape
    stack = np.concatenate([np.broadcast_to(np.eye(p), (n, p, p)), fac @ g_root.T], axis=1)
    r_it = _inv_t(_triangular_r(stack))
    k_mat = r_it @ g_root
    t = (r_it @ (g_target - offsets @ g_root.T)[:, :, None])[:, :, 0]
    return True, k_mat, t


def condition_joint(
    stats: JointStatistics,
    *,
    xi: np.ndarray | None = None,
    precision: np.ndarray | None = None,
    mean: np.ndarray | None = None,
    cov: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Condition the joint (inputs, output) Gaussian on the output's backward message.

    The backward message is given either in canonical form (``xi``, ``precision``; flat and
    partly flat allowed) or in moment form (``mean``, ``cov``; point mass allowed). RTS /
    Kalman form, with ``M = (V_y + V_b)^-1`` and ``g = M (m_b - m_y)`` (formed as in the module
    docstring, never inverting ``V_b``)::

        m_x' = m_x + C g      V_x' = V_x - C M C^T
        m_y' = m_y + V_y g    V_y' = V_y - V_y M V_y

    Returns:
        ``(m_x', V_x', m_y', V_y')``: posterior of the stacked inputs ``(d,), (d, d)`` and of
        the output ``(p,), (p, p)``; symmetrised.

    Raises:
        MessageError: bad shapes/NaN, or a singular system (see module docstring).
    """
    canonical, vec, mat = _incoming(stats.dim_out, xi, precision, mean, cov)
    mask = np.ones((1, stats.factors.shape[0]))
    rooted, a, b = _whiten(stats, mask, stats.mean_out[None, :], canonical, vec, mat)
    if rooted:
        m_mat, g = a[0].T @ a[0], a[0].T @ b[0]
    else:
        m_mat, g = a[0], b[0]
    c, vy = stats.cross, stats.cov_out
    cov_in = stats.cov_in - c @ m_mat @ c.T
    cov_out = vy - vy @ m_mat @ vy
    return (
        stats.mean_in + c @ g,
        (cov_in + cov_in.T) * 0.5,
        stats.mean_out + vy @ g,
        (cov_out + cov_out.T) * 0.5,
    )


def project_proper(xi: np.ndarray, precision: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest proper canonical message: clip negative precision eigenvalues to zero.

    With ``W = U diag(lam) U^T``: ``W' = U diag(max(lam, 0)) U^T``, and ``xi`` is projected onto
    the kept eigen-directions (``xi' = U_+ U_+^T xi``), so the mean along kept directions is
    unchanged and the clipped directions become flat (as ``Gaussian.project_proper``).
    """
    lam, vecs = np.linalg.eigh(precision)
    keep = lam > 0.0
    kept = vecs[:, keep]
    w = (kept * lam[keep]) @ kept.T
    return kept @ (kept.T @ xi), (w + w.T) * 0.5


@functools.lru_cache(maxsize=64)
def _block_ends(sizes: tuple[int, ...]) -> np.ndarray:
    """``(N,)`` int64 end index of every input block in the stacked vector (cached, left writable
    so the compiled kernel sees one array type; nothing modifies it)."""
    return np.cumsum(np.array(sizes, dtype=np.int64))


def _small_backward(
    stats: JointStatistics, canonical: bool, vec: np.ndarray, mat: np.ndarray, project: bool
) -> BackwardMessages | None:
    """The square-root path of :func:`backward_messages` by the compiled kernel
    :func:`rxspike.approx.small.backward_rooted`, for input and output dimensions up to
    :data:`rxspike.approx.sqrt.SMALL`, all-positive factor signs and a PD backward precision or
    covariance; ``None`` otherwise (numpy path)."""
    d = stats.mean_in.shape[0]
    if not _small.ENABLED or stats.dim_out > _sqrt.SMALL or d > _sqrt.SMALL:
        return None
    layout = block_layout(stats.sizes)
    if stats.owner is not layout[3] and stats.owner is not layout[1]:
        return None  # not the owners of Unscented / Linearization
    if stats.signs is not layout[4] and not stats.signs.min() > 0.0:
        return None
    ok, xi_full, w_full = _small.backward_rooted(
        _small.plain(stats.factors),
        _small.plain(stats.slope),
        _small.plain(stats.mean_in),
        _small.frozen(stats.mean_out),
        _block_ends(stats.sizes),
        canonical,
        _small.frozen(vec),
        _small.frozen(mat),
    )
    if not ok:
        return None
    slices = stats.slices
    return BackwardMessages(
        tuple(xi_full[sl] for sl in slices),
        tuple(w_full[sl, sl] for sl in slices),
        (False,) * len(slices),
        project,
    )


def backward_messages(
    stats: JointStatistics,
    *,
    xi: np.ndarray | None = None,
    precision: np.ndarray | None = None,
    mean: np.ndarray | None = None,
    cov: np.ndarray | None = None,
    project: bool = False,
) -> BackwardMessages:
    """Backward messages to every input: marginal of the conditioned joint / forward message.

    Computed in the exact, subtraction-free per-input form of the module docstring, for all
    inputs at once (batched). The output's backward message is given as in
    :func:`condition_joint`.

    Args:
        stats: the node's joint statistics (from the same evaluation as the forward message).
        xi: canonical backward message on the output: its ``(p,)`` information vector.
        precision: canonical backward message on the output: its ``(p, p)`` precision.
        mean: moment-form backward message on the output (e.g. a point mass): ``(p,)``.
        cov: moment-form backward message on the output: ``(p, p)``.
        project: clip negative precision eigenvalues of improper results (default: return the
            exact, possibly improper, result; ``improper`` flags it either way).

    Returns:
        :class:`BackwardMessages` in canonical form; an input whose forward message has zero
        variance in some direction gets zero precision there from the unscented transform.

    Raises:
        MessageError: bad shapes/NaN, or a singular system (see module docstring).
    """
    canonical, vec, mat = _incoming(stats.dim_out, xi, precision, mean, cov)
    fast = _small_backward(stats, canonical, vec, mat, project)
    if fast is not None:
        return fast
    n = stats.n_inputs
    index = stats.block_index
    mask = (stats.owner[None, :] != np.arange(n)[:, None]).astype(float)
    # b_k = m_y - A_k m_k for every k.
    offsets = stats.mean_out - ((stats.slope * stats.mean_in) @ stats.membership.T).T
    rooted, a, b = _whiten(stats, mask, offsets, canonical, vec, mat)
    d = index.shape[0]
    if rooted:
        # W_k = (K_k A_k)^T (K_k A_k), xi_k = (K_k A_k)^T t_k: Gram form, PSD by construction.
        ka = (a @ stats.slope)[index, :, np.arange(d)]  # row j: (K_{k(j)} A)[:, j]
        w_full = ka @ ka.T
        xi_full = (ka * b[index]).sum(axis=1)
    else:
        at = stats.slope.T
        w_full = np.einsum("ja,jab->jb", at, a[index]) @ at.T
        xi_full = (at * b[index]).sum(axis=1)
    w_full = (w_full + w_full.T) * 0.5
    xis = [xi_full[sl] for sl in stats.slices]
    ws = [w_full[sl, sl] for sl in stats.slices]
    improper = [False] * n
    if not rooted:
        for k in range(n):
            lam_k = np.linalg.eigvalsh(ws[k])
            if lam_k[0] < -IMPROPER_TOL * max(float(np.abs(lam_k).max()), 1e-300):
                improper[k] = True
                if project:
                    xis[k], ws[k] = project_proper(xis[k], ws[k])
    return BackwardMessages(tuple(xis), tuple(ws), tuple(improper), project)
