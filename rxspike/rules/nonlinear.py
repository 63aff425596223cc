"""Nonlinear (delta) node ``out = f(in_0, ..., in_{k-1})``: pure rules on Gaussian messages.

The approximation (:class:`~rxspike.approx.Unscented` or :class:`~rxspike.approx.Linearization`)
turns the inputs' forward messages into :class:`~rxspike.approx.base.JointStatistics` of
(inputs, output); every rule here is a function of those statistics and messages, as
ReactiveMP's ``@rule DeltaFn`` rules are. The statistics are the node's cached state (one
evaluation of ``f`` serves the forward message, every backward message and the free energy of
one wave); an :class:`~rxspike.approx.base.Approximation` holds only settings, so one instance
may be shared by any number of nodes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from rxspike.approx.base import Approximation, JointStatistics, function_name
from rxspike.approx.conditioning import condition_joint
from rxspike.errors import MessageError
from rxspike.gaussian import PSD_TOL, Gaussian
from rxspike.linalg import scaled_min_eigenvalue
from rxspike.rules.energy import moment_entropy

__all__ = ["backward", "energy", "forward", "inverse", "statistics"]


def statistics(
    method: Approximation,
    f: Callable[..., np.ndarray],
    inputs: Sequence[Gaussian],
    dim_out: int | None = None,
) -> JointStatistics:
    """Joint statistics of ``(inputs, f(inputs))`` for the inputs' forward messages.

    Raises MessageError naming the input if one has no moment form (flat, partly flat or
    improper messages cannot be pushed through a nonlinear function), and, with ``dim_out``,
    if ``f`` returns another output dimension.
    """
    means, covs = [], []
    for k, g in enumerate(inputs):
        if not g.has_moments:
            raise MessageError(
                f"input {k} of {function_name(f)!r}: the forward message {g!r} has no "
                f"moment form (flat, partly flat or improper)"
            )
        means.append(g.mean)
        covs.append(g.cov)
    stats = method.statistics(f, means, covs)
    if dim_out is not None and stats.dim_out != dim_out:
        raise MessageError(
            f"function {function_name(f)!r} returned outputs of dimension {stats.dim_out}, but "
            f"the output edge has dimension {dim_out}"
        )
    return stats


def forward(stats: JointStatistics) -> Gaussian:
    """The forward (out) message ``N(mean_out, cov_out)`` (covariance may be singular).

    With a negative centre weight (an unscented transform with ``1 - alpha^2 + beta`` plus
    ``lambda / (d + lambda)`` below zero) the covariance is a signed sum and can come out
    indefinite; that is not a Gaussian, so it raises MessageError instead of sending a message
    with a negative variance.
    """
    cov = stats.cov_out
    if np.any(stats.signs < 0) and scaled_min_eigenvalue(cov) < -PSD_TOL:
        raise MessageError(
            "the unscented forward covariance is not positive semi-definite (a negative centre "
            f"weight; smallest scaled eigenvalue {scaled_min_eigenvalue(cov):.3g}): use alpha, "
            "beta, kappa with a non-negative centre weight, e.g. the defaults alpha=1, beta=2, "
            "kappa=0"
        )
    return Gaussian.from_moments(stats.mean_out, cov, validate=False)


def backward(
    method: Approximation, stats: JointStatistics, out_backward: Gaussian
) -> tuple[tuple[Gaussian, ...], int]:
    """Backward messages to all inputs (canonical form) and how many of them are improper.

    The output's message is used in moment form when it has one (point masses, singular
    covariances), else in canonical form (flat, partly flat). Improper messages are returned
    exactly unless the method was made with ``project_improper=True``.
    """
    if out_backward.has_moments:
        res = method.backward(stats, mean=out_backward.mean, cov=out_backward.cov)
    else:
        res = method.backward(stats, xi=out_backward.xi, precision=out_backward.precision)
    messages = tuple(
        Gaussian.from_canonical(x, w, allow_improper=True, validate=False)
        for x, w in zip(res.xi, res.precision, strict=True)
    )
    return messages, res.n_improper


def inverse(
    method: Approximation,
    inverse_fn: Callable[..., np.ndarray],
    out_backward: Gaussian,
    others: Sequence[Gaussian] = (),
) -> Gaussian:
    """Backward message to an input through its known inverse ``in_k = inverse_fn(out, *others)``:
    the output's backward message, jointly with the other inputs' forward messages (interface
    order, input k left out), is pushed through ``inverse_fn`` (RxInfer's ``inverse=``).

    ``out_backward`` must have a moment form (MessageError otherwise; a node sends a flat
    message when ``out_backward`` is flat)."""
    if not out_backward.has_moments:
        raise MessageError(
            f"inverse {function_name(inverse_fn)!r}: the output's backward message "
            f"{out_backward!r} has no moment form and cannot be pushed through the inverse"
        )
    return forward(statistics(method, inverse_fn, [out_backward, *others]))


def energy(
    stats: JointStatistics, inputs: Sequence[Gaussian], out_backward: Gaussian
) -> tuple[float, float]:
    """``(0, H)`` of the delta node: ``H`` is the entropy of the joint belief on the free (not
    point-mass) inputs, ``q(x) ~ prod_k m_k(x_k) m_out(f(x))`` (RxInfer's delta-node score).

    An approximation: ``q`` is the approximation's joint Gaussian of (inputs, output) from the
    same sigma points (or linearisation) as the messages, conditioned on ``out_backward``
    (exact for a linear ``f``). MessageError when the output is a point mass while an input is
    free (no finite value) or when ``q`` is singular.
    """
    free = [k for k, message in enumerate(inputs) if not message.is_point]
    if not free:
        return 0.0, 0.0
    if out_backward.is_flat:
        return 0.0, sum(moment_entropy(inputs[k].cov, "input message") for k in free)
    if out_backward.is_point:
        raise MessageError(
            "the output of the nonlinear node is clamped (a point mass) while an input is free: "
            "the free energy has no finite value"
        )
    if out_backward.has_moments:
        _, cov, _, _ = condition_joint(stats, mean=out_backward.mean, cov=out_backward.cov)
    else:
        _, cov, _, _ = condition_joint(stats, xi=out_backward.xi, precision=out_backward.precision)
    if len(free) < len(inputs):
        slices = stats.slices
        index = np.concatenate([np.arange(slices[k].start, slices[k].stop) for k in free])
        cov = cov[np.ix_(index, index)]
    return 0.0, moment_entropy(cov, "nonlinear node's input belief")
