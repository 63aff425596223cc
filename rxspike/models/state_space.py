"""State-space inference on factor graphs: streaming filter slices and a linear chain.

Linear-Gaussian model (shapes: state ``d``, observation ``k``)::

    x_0 ~ prior
    x_t ~ N(A x_{t-1}, Q)      t = 1..N     A (d, d), Q (d, d)
    y_t ~ N(C x_t, R)                       C (k, d), R (k, k)

:class:`FilterSlice` is ONE reactive time slice ``Prior -> x_prev -> LinearGaussian(A, Q) -> x ->
LinearGaussian(C, R) -> y -> Data``; each :meth:`FilterSlice.step` pushes the previous posterior
into the prior and the observation into the data node in one batch wave and reads the marginal
of ``x``: the Kalman filter. :func:`build_chain` builds the whole ``N``-slice chain (with an
equality node per slice) and :func:`smooth` runs one wave on it: the sum-product messages of a
chain are the forward (filter) and backward (information filter) passes, so the marginals are
the RTS-smoothed posteriors, in O(N).

:class:`NonlinearFilterSlice` is the same streaming slice for a nonlinear model
``x_t ~ N(f(x_{t-1}[, u_t]), Q)``, ``y_t ~ N(h(x_t), R)`` (or ``N(C x_t, R)``), with
:class:`~rxspike.engine.nonlinear_node.Nonlinear` nodes: with the unscented transform it is the
(additive-noise) unscented Kalman filter, with linearisation the extended Kalman filter.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from rxspike.approx.base import Approximation
from rxspike.engine import Data, Edge, Equality, FactorGraph, LinearGaussian, Prior
from rxspike.engine.latest import latest_value, watch
from rxspike.engine.propagation import paused_gc
from rxspike.engine.template import SliceTemplate
from rxspike.errors import GraphError, MessageError
from rxspike.gaussian import Gaussian
from rxspike.linalg import as_covariance, as_matrix
from rxspike.models.slices import OneSlice

__all__ = ["Chain", "FilterSlice", "NonlinearFilterSlice", "build_chain", "smooth"]


def _model(A: Any, Q: Any, C: Any, R: Any, prior: Gaussian) -> tuple[np.ndarray, ...]:
    A, Q, C, R = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, Q, C, R))
    if not isinstance(prior, Gaussian):
        raise MessageError(f"prior must be a Gaussian, got {type(prior).__name__}")
    d, k = A.shape[0], C.shape[0]
    for what, M, shape in (("A", A, (d, d)), ("Q", Q, (d, d)), ("C", C, (k, d)), ("R", R, (k, k))):
        if M.shape != shape:
            raise GraphError(f"state-space model: {what} has shape {M.shape}, expected {shape}")
    if prior.dim != d:
        raise MessageError(f"prior has dimension {prior.dim}, the state has dimension {d}")
    for what, M in (("A", A), ("C", C)):
        if not np.isfinite(M).all():
            raise MessageError(f"state-space model: {what} contains NaN or inf")
    Q = as_covariance(Q, "Q")  # finite, symmetric, PSD: MessageError naming it, at creation
    R = as_covariance(R, "R")
    return A, Q, C, R


class FilterSlice(OneSlice):
    """One time slice of the state-space model, reused for every observation (Kalman filter).

    Args:
        A: Transition matrix ``(d, d)`` (the module docstring's model).
        Q: Transition noise covariance ``(d, d)``.
        C: Observation matrix ``(k, d)``.
        R: Observation noise covariance ``(k, k)``.
        prior: Belief about the state before the first observation (``x_0``).
        free_energy: Also record each step's free energy ``-log p(y_t | y_1:t-1)`` in
            :attr:`free_energy`.
        errors: The graph's error policy (``"terminate"`` or ``"rollback"``, see
            :class:`~rxspike.engine.FactorGraph`); under ``"rollback"`` a failed step raises its
            :class:`~rxspike.errors.WaveError` and keeps :attr:`posterior`.

    Attributes:
        graph: The slice's graph.
        prior_node: Its source of the previous posterior (``x_prev.prior``).
        data_node: Its source of the observation (``y.data``).
        state: Edge ``x`` whose marginal is the filtered posterior.
        posterior: The latest filtered posterior (``prior`` before the first step).

    Graph: ``x_prev.prior -> x_prev -> x.transition -> x -> y.obs -> y -> y.data`` (see
    :class:`~rxspike.models.slices.OneSlice`).
    """

    def __init__(
        self,
        A: Any,
        Q: Any,
        C: Any,
        R: Any,
        prior: Gaussian,
        *,
        free_energy: bool = False,
        errors: str = "terminate",
    ) -> None:
        A, Q, C, R = _model(A, Q, C, R, prior)
        super().__init__(A, Q, C, R, A.shape[0], free_energy=free_energy, errors=errors)
        self.posterior = prior

    def step(self, observation: Any) -> Gaussian:  # type: ignore[override]  # keeps its belief
        """Condition on ``observation`` (``(k,)``, or None = missing) and return the posterior.

        Raises MessageError for bad data, or the RuleError that reached the marginal.
        """
        self.posterior = super().step(self.posterior, observation)
        return self.posterior


class NonlinearFilterSlice(OneSlice):
    """One time slice of a nonlinear state-space model, reused for every observation.

    Model (state ``d``, control ``c``, observation ``k``)::

        x_t ~ N(f(x_{t-1}, u_t), Q)     (``f(x_{t-1})`` without controls)
        y_t ~ N(h(x_t), R)   or   y_t ~ N(C x_t, R)

    Graph (:class:`~rxspike.models.slices.OneSlice`): ``x_prev.prior -> x_prev -> x.g(f) [<- u <-
    u.control] -> x.f -> x.noise(Q) -> x``, then ``x -> y.h(h) -> y.h -> y.noise(R) -> y ->
    y.data`` for a callable ``h``, or ``x -> y.obs(C, R) -> y -> y.data`` for a matrix ``C``.
    Each :meth:`step` is one batch wave: the transition node evaluates ``f`` once (forward message
    only), the observation node evaluates ``h`` once (forward statistics reused for the backward
    message to ``x``), and the marginal of ``x`` is the filtered posterior. With
    :class:`~rxspike.approx.Unscented` this is the unscented Kalman filter with additive noise
    (sigma points of the joint ``(x_{t-1}, u_t)`` for the prediction, of the predicted ``x_t`` for
    the update).

    Args:
        f: Transition ``f(x)`` or ``f(x, u)`` (calling protocol of :mod:`rxspike.approx.base`;
            batched if ``f.batched``), returning ``(d,)``.
        Q: Transition noise covariance ``(d, d)`` (PSD; may be singular).
        observation: A callable ``h(x) -> (k,)`` or a matrix ``C`` ``(k, d)``.
        R: Observation noise covariance ``(k, k)``.
        prior: Belief about ``x_0`` (a Gaussian with a moment form, dimension ``d``).
        method: The approximation (default ``Unscented()``: ``alpha=1, beta=2, kappa=0``),
            shared by the transition and observation nodes.
        control_dim: ``c`` if ``f`` takes a control, else None.
        free_energy: Also record each step's free energy in :attr:`free_energy`.
        errors: The graph's error policy, as in :class:`FilterSlice`.

    Attributes:
        graph, prior_node, control_node, data_node: The graph and its sources (``control_node``
            is None without controls).
        transition, observation: The nonlinear nodes (``observation`` is None for a matrix
            ``C``); their ``evaluations`` count the calls of ``f`` and ``h``.
        state: Edge ``x`` whose marginal is the filtered posterior.
        posterior: The latest filtered posterior (``prior`` before the first step).

    An improper message in the slice (possible only with negative unscented weights) is passed on
    exactly, as the :class:`~rxspike.engine.nonlinear_node.Nonlinear` node does; a posterior
    without a moment form then makes the next step fail with a RuleError naming the node.
    """

    def __init__(
        self,
        f: Callable[..., np.ndarray],
        Q: Any,
        observation: Callable[..., np.ndarray] | Any,
        R: Any,
        prior: Gaussian,
        *,
        method: Approximation | None = None,
        control_dim: int | None = None,
        free_energy: bool = False,
        errors: str = "terminate",
    ) -> None:
        if not isinstance(prior, Gaussian):
            raise MessageError(f"prior must be a Gaussian, got {type(prior).__name__}")
        d = prior.dim
        Q = as_covariance(Q, "Q", dim=d)
        R = as_covariance(R, "R")
        if not callable(observation):
            observation = as_matrix(observation, "C", shape=(R.shape[0], d))
        super().__init__(
            f,
            Q,
            observation,
            R,
            d,
            control_dim=control_dim,
            method=method,
            free_energy=free_energy,
            errors=errors,
        )
        self.posterior = prior

    def step(  # type: ignore[override]  # keeps its belief: OneSlice.step less the belief
        self, observation: Any, control: Gaussian | Any = None
    ) -> Gaussian:
        """Condition on ``observation`` (``(k,)``, or None = missing) and return the posterior.

        ``control`` (required with ``control_dim``) is ``u_t``: an array ``(c,)`` (known, a point
        mass) or a Gaussian (uncertain). Raises MessageError for bad data or a missing control,
        or the RuleError that reached the marginal (e.g. a failing ``f``, naming the node).
        """
        if control is not None and not isinstance(control, Gaussian):
            control = Gaussian.point(control)
        if control is not None and self.control_node is not None:
            dim = self.control_node.interfaces["out"].edge.dim
            if control.dim != dim:
                raise MessageError(
                    f"nonlinear filter: control has dimension {control.dim}, edge 'u' has "
                    f"dimension {dim}"
                )
        self.posterior = super().step(self.posterior, observation, control)
        return self.posterior


@dataclass
class Chain:
    """A built ``N``-slice chain: push data into ``data`` then read ``states[t].marginal``.

    Attributes:
        graph: The factor graph.
        prior: Prior node of ``x_0``.
        data: Data nodes of ``y_1 .. y_N``.
        states: Edges whose marginals are ``p(x_t | y_1..N)``, t = 1..N.
    """

    graph: FactorGraph
    prior: Prior
    data: list[Data]
    states: list[Edge]


def build_chain(A: Any, Q: Any, C: Any, R: Any, prior: Gaussian, n: int) -> Chain:
    """Build the ``n``-slice chain ``x_0 -> x_1 -> ... -> x_n`` with observations ``y_t``.

    Slice ``t``: ``x_{t-1} -> LinearGaussian(A, Q) -> s_t -> Equality -> (x_t, o_t)``,
    ``o_t -> LinearGaussian(C, R) -> y_t -> Data``; ``x_n`` has an open (flat) end. ``states[t-1]``
    is ``s_t`` (its marginal is the posterior of ``x_t``). Node names: ``transition{t}``,
    ``equality{t}``, ``observation{t}``, ``data{t}``; the slices are stamped from one
    :class:`~rxspike.engine.SliceTemplate` (parameters validated once, shared by every slice).
    """
    A, Q, C, R = _model(A, Q, C, R, prior)
    if int(n) < 1:
        raise GraphError(f"chain length must be >= 1, got {n!r}")
    with paused_gc():  # ~10 objects per slice and no reference cycles worth collecting
        return _chain(A, Q, C, R, prior, int(n))


def _chain(
    A: np.ndarray, Q: np.ndarray, C: np.ndarray, R: np.ndarray, prior: Gaussian, n: int
) -> Chain:
    d, k = A.shape[0], C.shape[0]
    # one slice built (and its parameters validated) once, then stamped n times
    scratch = FactorGraph()
    x_prev, s, x, o = (scratch.edge(name, d) for name in ("x_prev", "s", "x", "o"))
    y = scratch.edge("y", k)
    scratch.add(LinearGaussian("transition", x_prev, s, A, Q))
    scratch.add(Equality("equality", [s], [x, o]))
    scratch.add(LinearGaussian("observation", o, y, C, R))
    scratch.add(Data("data", y))
    template = SliceTemplate(scratch, [x_prev])
    g = FactorGraph()
    x = g.edge("x0", d)
    prior_node = g.add(Prior("prior", x, prior))
    data: list[Data] = []
    states: list[Edge] = []
    for t in range(1, n + 1):
        (s, x, _, _), nodes = template.stamp(g, str(t), [x])
        data.append(cast(Data, nodes[3]))  # the template's fourth node
        states.append(s)
    return Chain(g, prior_node, data, states)


def smooth(
    A: Any, Q: Any, C: Any, R: Any, prior: Gaussian, observations: Sequence[Any]
) -> list[Gaussian]:
    """RTS-smoothed posteriors ``p(x_t | y_1..N)``, t = 1..N, by one wave on a chain graph.

    ``observations[t]`` is ``(k,)`` or None (missing). Raises MessageError for bad data and the
    RuleError of a failing rule.
    """
    # one large wave over ~100 objects per slice: the cyclic collector would rescan them all.
    # The graph is private to this call: disposed (which frees its objects by reference
    # counting) before the collector resumes, so it neither scans them nor collects them later.
    with paused_gc():
        chain = build_chain(A, Q, C, R, prior, len(observations))
        try:
            with chain.graph.batch():
                for node, value in zip(chain.data, observations, strict=True):
                    node.push(value)
                marginals = [edge.marginal for edge in chain.states]
                for marginal in marginals:
                    watch(marginal)
            values: list[Gaussian] = []
            for marginal, edge in zip(marginals, chain.states, strict=True):
                value = marginal.value
                if value is None or marginal.exception is not None:  # raised here
                    value = latest_value(marginal, f"the marginal of {edge.name!r}")
                values.append(value)
            return values
        finally:
            chain.graph.dispose()
            del chain
