"""Function decoders of a built population and NEF connection weights between populations.

For a pre population with decoders ``D`` (``d_i`` = row ``i``) for ``f`` and a post population
with gains ``alpha_j`` and unit encoders ``e_j``, the weight from pre neuron ``i`` to post neuron
``j`` is ``w_ji = alpha_j e_j . d_i`` (paper eq. synaptic-weight). With a post input domain
``x = center + scale * z`` the encoder is divided by the scale elementwise and the centre (and any
decoder offset) becomes a constant shift of the post bias, so the post current is
``J_j = bias'_j + sum_i w_ji a_i(t)`` with ``a_i`` the filtered pre activity (Hz).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from rxspike.errors import BuildError
from rxspike.nef.solvers import LstsqL2

if TYPE_CHECKING:
    from rxspike.nef.ensemble import BuiltEnsemble

__all__ = ["BuiltConnection", "Decoders", "build_connection", "function_decoders"]


@dataclass(frozen=True, eq=False)
class Decoders:
    """Linear read-out ``f(x) ~ a(x) @ matrix + offset``.

    ``matrix``: shape ``(n_neurons, k)``, in output units per Hz; ``offset``: shape ``(k,)`` (the
    mean of ``f`` on the evaluation points when decoded mean-removed, else zeros); ``rmse``:
    shape ``(k,)``, the static fit error on the evaluation points.
    """

    matrix: NDArray[np.float64]
    offset: NDArray[np.float64]
    rmse: NDArray[np.float64]


def function_targets(
    built: BuiltEnsemble, function: Callable[[NDArray[np.float64]], NDArray[np.float64]] | None
) -> NDArray[np.float64]:
    """``f`` at the evaluation points (in the user's domain), shape ``(m, k)``; identity if None."""
    x = built.from_unit(built.eval_points)
    if function is None:
        return x
    y = np.asarray(function(x), dtype=np.float64)
    if y.ndim == 1:
        y = y[:, None]
    if y.ndim != 2 or y.shape[0] != x.shape[0]:
        raise BuildError(
            f"function must map points (m, d) to values (m,) or (m, k); got shape {y.shape} "
            f"for {x.shape[0]} points"
        )
    if not np.all(np.isfinite(y)):
        raise BuildError("function returned non-finite values on the evaluation points")
    return y


def function_decoders(
    built: BuiltEnsemble,
    function: Callable[[NDArray[np.float64]], NDArray[np.float64]] | None = None,
    *,
    solver: LstsqL2 | None = None,
    remove_mean: bool = False,
) -> Decoders:
    """Decoders of ``function`` (identity if None) from the population's steady-state rates.

    ``function`` takes points in the user's domain, shape ``(m, d)``, and returns ``(m,)`` or
    ``(m, k)``. With ``remove_mean`` the solver fits ``f - mean(f)`` and the mean is returned as
    the ``offset`` (a large constant part of ``f`` otherwise costs accuracy under the ridge).
    """
    solver = LstsqL2() if solver is None else solver
    targets = function_targets(built, function)
    offset = targets.mean(axis=0) if remove_mean else np.zeros(targets.shape[1])
    activities = built.rates_unit(built.eval_points)
    matrix, info = solver(activities, targets - offset)
    return Decoders(matrix=matrix, offset=offset, rmse=info["rmses"])


@dataclass(frozen=True, eq=False)
class BuiltConnection:
    """A pre -> post connection computing ``f``: pre decoders plus the post encoding.

    ``decoders`` belong to ``pre`` and have ``post.dimensions`` outputs.
    """

    pre: BuiltEnsemble
    post: BuiltEnsemble
    decoders: Decoders

    @property
    def drive_encoders(self) -> NDArray[np.float64]:
        """``K = gain e / scale``, shape ``(n_post, k)``: post current per decoded unit."""
        return self.post.scaled_encoders

    @property
    def post_bias(self) -> NDArray[np.float64]:
        """``bias'``, shape ``(n_post,)``: post bias including the domain centre and offset."""
        return self.post.effective_bias + self.post.scaled_encoders @ self.decoders.offset

    def weights(self) -> NDArray[np.float64]:
        """Dense weights ``W = K D^T``, shape ``(n_post, n_pre)``: ``w_ji = alpha_j e_j . d_i``
        (per unit of pre activity in Hz). Rank ``k``; the simulator never forms it."""
        w: NDArray[np.float64] = self.drive_encoders @ self.decoders.matrix.T
        return w


def build_connection(
    pre: BuiltEnsemble,
    post: BuiltEnsemble,
    function: Callable[[NDArray[np.float64]], NDArray[np.float64]] | None = None,
    *,
    solver: LstsqL2 | None = None,
    remove_mean: bool = False,
) -> BuiltConnection:
    """Solve the pre decoders of ``function`` and pair them with the post encoding."""
    decoders = function_decoders(pre, function, solver=solver, remove_mean=remove_mean)
    if decoders.matrix.shape[1] != post.dimensions:
        raise BuildError(
            f"connection function outputs {decoders.matrix.shape[1]} values but the post "
            f"population represents {post.dimensions} dimensions"
        )
    return BuiltConnection(pre=pre, post=post, decoders=decoders)
