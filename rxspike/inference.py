"""Linear-Gaussian state-space inference on factor graphs: a streaming filter slice and a chain.

Model (shapes: state ``d``, observation ``k``)::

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
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rxspike.engine import Data, Edge, Equality, FactorGraph, LinearGaussian, Prior
from rxspike.errors import GraphError, MessageError
from rxspike.gaussian import Gaussian

__all__ = ["Chain", "FilterSlice", "build_chain", "smooth"]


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
    return A, Q, C, R


class FilterSlice:
    """One time slice of the state-space model, reused for every observation (Kalman filter).

    Args:
        A, Q, C, R: Model matrices (see the module docstring).
        prior: Belief about the state before the first observation (``x_0``).
        graph: Optional graph to build in (default: a new ``FactorGraph(suppress=False)``).

    Attributes:
        graph, prior_node, data_node: The slice's graph and its two sources.
        state: Edge ``x`` whose marginal is the filtered posterior.
        posterior: The latest filtered posterior (``prior`` before the first step).
    """

    def __init__(
        self, A: Any, Q: Any, C: Any, R: Any, prior: Gaussian, *, graph: FactorGraph | None = None
    ) -> None:
        A, Q, C, R = _model(A, Q, C, R, prior)
        # every wave brings a new observation and a new prior: suppression would only cost
        g = FactorGraph(suppress=False) if graph is None else graph
        d, k = A.shape[0], C.shape[0]
        x_prev, x, y = g.edge("x_prev", d), g.edge("x", d), g.edge("y", k)
        self.graph = g
        self.prior_node = g.add(Prior("prior", x_prev))
        g.add(LinearGaussian("transition", x_prev, x, A, Q))
        g.add(LinearGaussian("observation", x, y, C, R))
        self.data_node = g.add(Data("data", y))
        self.state: Edge = x
        self.posterior = prior
        self._error: Exception | None = None
        self._latest: Gaussian | None = None
        self._subscription = x.marginal.subscribe(self._on_marginal, self._on_error)

    def _on_marginal(self, marginal: Gaussian) -> None:
        self._latest = marginal

    def _on_error(self, error: Exception) -> None:
        self._error = error

    def step(self, observation: Any) -> Gaussian:
        """Condition on ``observation`` (``(k,)``, or None = missing) and return the posterior.

        Raises MessageError for bad data, or the RuleError that reached the marginal.
        """
        with self.graph.batch():
            self.prior_node.push(self.posterior)
            self.data_node.push(observation)
        if self._error is not None:
            raise self._error
        if self._latest is None:
            raise GraphError("filter slice: the marginal of 'x' was not computed")
        self.posterior = self._latest
        return self._latest

    def dispose(self) -> None:
        """Release the slice's graph."""
        self._subscription.dispose()
        self.graph.dispose()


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
    is ``s_t`` (its marginal is the posterior of ``x_t``).
    """
    A, Q, C, R = _model(A, Q, C, R, prior)
    if int(n) < 1:
        raise GraphError(f"chain length must be >= 1, got {n!r}")
    d, k = A.shape[0], C.shape[0]
    g = FactorGraph()
    x = g.edge("x0", d)
    prior_node = g.add(Prior("prior", x, prior))
    data: list[Data] = []
    states: list[Edge] = []
    for t in range(1, int(n) + 1):
        s, x_next, o, y = (
            g.edge(f"s{t}", d),
            g.edge(f"x{t}", d),
            g.edge(f"o{t}", d),
            g.edge(f"y{t}", k),
        )
        transition = g.add(LinearGaussian(f"transition{t}", x, s, A, Q))
        g.add(Equality(f"equality{t}", [s], [x_next, o]))
        observation = g.add(LinearGaussian(f"observation{t}", o, y, C, R))
        # reuse the validated (frozen) parameters: later nodes skip re-validation
        A, Q, C, R = transition.A, transition.Q, observation.A, observation.Q
        data.append(g.add(Data(f"data{t}", y)))
        states.append(s)
        x = x_next
    return Chain(g, prior_node, data, states)


def smooth(
    A: Any, Q: Any, C: Any, R: Any, prior: Gaussian, observations: Sequence[Any]
) -> list[Gaussian]:
    """RTS-smoothed posteriors ``p(x_t | y_1..N)``, t = 1..N, by one wave on a chain graph.

    ``observations[t]`` is ``(k,)`` or None (missing). Raises MessageError for bad data and the
    RuleError of a failing rule.
    """
    chain = build_chain(A, Q, C, R, prior, len(observations))
    results: list[Gaussian | None] = [None] * len(chain.states)
    errors: list[Exception] = []
    try:
        with chain.graph.batch():
            for node, value in zip(chain.data, observations, strict=True):
                node.push(value)
            for t, edge in enumerate(chain.states):
                edge.marginal.subscribe(_store(results, t), errors.append)
        if errors:
            raise errors[0]
        if any(r is None for r in results):
            raise GraphError("smoother: some marginals were not computed")
        return results  # type: ignore[return-value]
    finally:
        chain.graph.dispose()


def _store(results: list[Gaussian | None], t: int) -> Any:
    def on_next(marginal: Gaussian) -> None:
        results[t] = marginal

    return on_next
