"""Kalman filtering and RTS smoothing on factor graphs vs an independent numpy oracle."""

from __future__ import annotations

import numpy as np
import pytest
import reactivex
from reactivex import operators as ops

from rxspike.engine import Data, Equality, FactorGraph, LinearGaussian, Prior
from rxspike.errors import MessageError, RuleError
from rxspike.gaussian import Gaussian
from rxspike.models.operators import kalman_filter, kalman_smoother, rts_smoother
from rxspike.models.state_space import FilterSlice, build_chain, smooth

RTOL = 1e-8


# ----------------------------------------------------------------------------- numpy oracle
def numpy_kalman(A, Q, C, R, m0, V0, ys):
    """Textbook predict/update Kalman filter; None observations skip the update."""
    m, V = np.asarray(m0, float), np.asarray(V0, float)
    means, covs, pred = [], [], []
    for y in ys:
        m, V = A @ m, A @ V @ A.T + Q
        pred.append((m, V))
        if y is not None:
            S = C @ V @ C.T + R
            K = np.linalg.solve(S, C @ V).T
            m = m + K @ (np.atleast_1d(y) - C @ m)
            V = V - K @ S @ K.T
        means.append(m)
        covs.append(V)
    return means, covs, pred


def numpy_rts(A, Q, C, R, m0, V0, ys):
    """Rauch-Tung-Striebel smoother on top of :func:`numpy_kalman`."""
    fm, fV, pred = numpy_kalman(A, Q, C, R, m0, V0, ys)
    sm, sV = [fm[-1]], [fV[-1]]
    for t in range(len(ys) - 2, -1, -1):
        pm, pV = pred[t + 1]
        G = np.linalg.solve(pV, A @ fV[t]).T
        sm.insert(0, fm[t] + G @ (sm[0] - pm))
        sV.insert(0, fV[t] + G @ (sV[0] - pV) @ G.T)
    return sm, sV


def random_system(rng, d, k):
    """Random stable system: spectral radius of A < 1, PD noise covariances."""
    A = rng.normal(size=(d, d))
    A *= rng.uniform(0.5, 0.95) / max(abs(np.linalg.eigvals(A)))
    L = rng.normal(size=(d, d))
    Q = L @ L.T / d + 0.1 * np.eye(d)
    C = rng.normal(size=(k, d))
    M = rng.normal(size=(k, k))
    R = M @ M.T / k + 0.2 * np.eye(k)
    m0 = rng.normal(size=d)
    P = rng.normal(size=(d, d))
    V0 = P @ P.T + np.eye(d)
    return A, Q, C, R, m0, V0


def simulate(rng, A, Q, C, R, m0, V0, n, p_missing=0.0):
    x = rng.multivariate_normal(m0, V0)
    ys = []
    for _ in range(n):
        x = A @ x + rng.multivariate_normal(np.zeros(len(x)), Q)
        y = C @ x + rng.multivariate_normal(np.zeros(C.shape[0]), R)
        ys.append(None if rng.uniform() < p_missing else y)
    return ys


def assert_gaussians(got, means, covs):
    assert len(got) == len(means)
    for g, m, V in zip(got, means, covs, strict=True):
        np.testing.assert_allclose(g.mean, m, rtol=RTOL, atol=RTOL * np.abs(m).max())
        np.testing.assert_allclose(g.cov, V, rtol=RTOL, atol=RTOL * np.abs(V).max())


SYSTEMS = [(1, 1, 0), (2, 1, 1), (2, 3, 2), (3, 2, 3), (4, 2, 4), (4, 4, 5)]


# ----------------------------------------------------------------------------- filter
@pytest.mark.parametrize(("d", "k", "seed"), SYSTEMS)
def test_pipe_filter_matches_numpy(d, k, seed):
    rng = np.random.default_rng(seed)
    A, Q, C, R, m0, V0 = random_system(rng, d, k)
    ys = simulate(rng, A, Q, C, R, m0, V0, 40)
    got = []
    reactivex.from_iterable(ys).pipe(kalman_filter(A, Q, C, R, Gaussian(m0, V0))).subscribe(
        got.append
    )
    means, covs, _ = numpy_kalman(A, Q, C, R, m0, V0, ys)
    assert_gaussians(got, means, covs)


@pytest.mark.parametrize(("d", "k", "seed"), [(2, 1, 11), (3, 2, 12)])
def test_missing_observations_skip_the_update(d, k, seed):
    rng = np.random.default_rng(seed)
    A, Q, C, R, m0, V0 = random_system(rng, d, k)
    ys = simulate(rng, A, Q, C, R, m0, V0, 30, p_missing=0.4)
    ys[0] = None
    ys[1] = None  # two missing in a row, at the start
    assert sum(y is None for y in ys) >= 4
    got = []
    reactivex.from_iterable(ys).pipe(kalman_filter(A, Q, C, R, Gaussian(m0, V0))).subscribe(
        got.append
    )
    means, covs, pred = numpy_kalman(A, Q, C, R, m0, V0, ys)
    assert_gaussians(got, means, covs)
    # a missing observation emits exactly the prediction
    np.testing.assert_allclose(got[0].mean, pred[0][0], rtol=RTOL)
    np.testing.assert_allclose(got[1].cov, pred[1][1], rtol=RTOL)


def test_explicit_slice_and_pipe_agree():
    rng = np.random.default_rng(7)
    A, Q, C, R, m0, V0 = random_system(rng, 3, 2)
    ys = simulate(rng, A, Q, C, R, m0, V0, 25, p_missing=0.2)
    piped = []
    reactivex.from_iterable(ys).pipe(kalman_filter(A, Q, C, R, Gaussian(m0, V0))).subscribe(
        piped.append
    )
    filt = FilterSlice(A, Q, C, R, Gaussian(m0, V0))
    explicit = [filt.step(y) for y in ys]
    for a, b in zip(piped, explicit, strict=True):
        np.testing.assert_array_equal(a.mean, b.mean)
        np.testing.assert_array_equal(a.cov, b.cov)


def test_filter_errors_reach_on_error():
    A, Q, C, R = np.eye(2), np.eye(2), np.eye(2), np.eye(2)
    prior = Gaussian(np.zeros(2), np.eye(2))
    got, errors = [], []
    source = reactivex.from_iterable([np.ones(2), np.array([1.0, np.nan]), np.ones(2)])
    source.pipe(kalman_filter(A, Q, C, R, prior)).subscribe(got.append, errors.append)
    assert len(got) == 1
    assert len(errors) == 1 and isinstance(errors[0], MessageError)
    assert "not finite" in str(errors[0]) and "'y.data'" in str(errors[0])
    # wrong shape
    errors.clear()
    reactivex.from_iterable([np.ones(3)]).pipe(kalman_filter(A, Q, C, R, prior)).subscribe(
        got.append, errors.append
    )
    assert isinstance(errors[0], MessageError) and "shape" in str(errors[0])
    # an error of the source stream itself
    errors.clear()
    reactivex.throw(RuntimeError("sensor died")).pipe(kalman_filter(A, Q, C, R, prior)).subscribe(
        got.append, errors.append
    )
    assert str(errors[0]) == "sensor died"


def test_filter_rule_error_reaches_on_error():
    # a singular observation noise with a point-mass prior: the product of two point masses
    # (prior predicted with zero noise and an exact observation that disagrees) is zero
    A, Q, C, R = np.eye(1), np.zeros((1, 1)), np.eye(1), np.zeros((1, 1))
    prior = Gaussian.point([0.0])
    errors = []
    reactivex.from_iterable([1.0]).pipe(kalman_filter(A, Q, C, R, prior)).subscribe(
        on_error=errors.append
    )
    assert len(errors) == 1 and isinstance(errors[0], RuleError)
    assert "'x'" in str(errors[0])


def test_filter_per_subscription_state_and_disposal():
    A, Q, C, R = np.eye(1) * 0.9, np.eye(1), np.eye(1), np.eye(1)
    prior = Gaussian([0.0], [[1.0]])
    subject = reactivex.subject.Subject()
    posteriors = subject.pipe(kalman_filter(A, Q, C, R, prior), ops.map(lambda g: g.mean[0]))
    first, second = [], []
    sub1 = posteriors.subscribe(first.append)
    subject.on_next(1.0)
    posteriors.subscribe(second.append)
    subject.on_next(1.0)
    sub1.dispose()
    subject.on_next(1.0)
    means, _, _ = numpy_kalman(A, Q, C, R, [0.0], [[1.0]], [1.0, 1.0, 1.0])
    np.testing.assert_allclose(first, [means[0][0], means[1][0]], rtol=RTOL)
    np.testing.assert_allclose(second, [means[0][0], means[1][0]], rtol=RTOL)


# ----------------------------------------------------------------------------- smoother
@pytest.mark.parametrize(("d", "k", "seed"), SYSTEMS)
def test_smoother_matches_numpy_rts(d, k, seed):
    rng = np.random.default_rng(100 + seed)
    A, Q, C, R, m0, V0 = random_system(rng, d, k)
    ys = simulate(rng, A, Q, C, R, m0, V0, 30, p_missing=0.15)
    got = []
    reactivex.from_iterable(ys).pipe(rts_smoother(A, Q, C, R, Gaussian(m0, V0))).subscribe(
        got.append
    )
    assert len(got) == 1
    means, covs = numpy_rts(A, Q, C, R, m0, V0, ys)
    assert_gaussians(got[0], means, covs)


def test_smoother_explicit_chain_and_pipe_agree():
    rng = np.random.default_rng(3)
    A, Q, C, R, m0, V0 = random_system(rng, 2, 2)
    ys = simulate(rng, A, Q, C, R, m0, V0, 20)
    prior = Gaussian(m0, V0)
    piped = []
    reactivex.from_iterable(ys).pipe(kalman_smoother(A, Q, C, R, prior)).subscribe(piped.append)
    chain = build_chain(A, Q, C, R, prior, len(ys))
    with chain.graph.batch():
        for node, y in zip(chain.data, ys, strict=True):
            node.push(y)
    explicit = []
    for edge in chain.states:
        edge.marginal.subscribe(explicit.append)
    for a, b in zip(piped[0], explicit, strict=True):
        np.testing.assert_allclose(a.mean, b.mean, rtol=1e-12)
        np.testing.assert_allclose(a.cov, b.cov, rtol=1e-12)
    # the last smoothed marginal is the last filtered one
    fm, fV, _ = numpy_kalman(A, Q, C, R, m0, V0, ys)
    np.testing.assert_allclose(explicit[-1].mean, fm[-1], rtol=RTOL)
    np.testing.assert_allclose(explicit[-1].cov, fV[-1], rtol=RTOL)


def _hand_built_chain(A, Q, C, R, prior, n):
    """The graph of build_chain, built node by node with graph.add (no slice template)."""
    d, k = A.shape[0], C.shape[0]
    g = FactorGraph()
    x = g.edge("x0", d)
    g.add(Prior("prior", x, prior))
    data, states = [], []
    for t in range(1, n + 1):
        s, x_next, o, y = (
            g.edge(f"s{t}", d),
            g.edge(f"x{t}", d),
            g.edge(f"o{t}", d),
            g.edge(f"y{t}", k),
        )
        g.add(LinearGaussian(f"transition{t}", x, s, A, Q))
        g.add(Equality(f"equality{t}", [s], [x_next, o]))
        g.add(LinearGaussian(f"observation{t}", o, y, C, R))
        data.append(g.add(Data(f"data{t}", y)))
        states.append(s)
        x = x_next
    return g, data, states


def test_template_built_chain_equals_hand_built_chain_and_rts():
    rng = np.random.default_rng(11)
    A, Q, C, R, m0, V0 = random_system(rng, 3, 2)
    ys = simulate(rng, A, Q, C, R, m0, V0, 25, p_missing=0.2)
    prior = Gaussian(m0, V0)
    chain = build_chain(A, Q, C, R, prior, len(ys))
    hand, hand_data, hand_states = _hand_built_chain(A, Q, C, R, prior, len(ys))

    def wiring(graph):
        nodes = [
            (
                node.name,
                type(node),
                [(i.name, i.edge.name, i.end) for i in node.interfaces.values()],
            )
            for node in graph.nodes.values()
        ]
        return nodes, [(edge.name, edge.dim) for edge in graph.edges.values()]

    assert wiring(chain.graph) == wiring(hand)
    assert chain.graph.nodes["transition7"].A is chain.graph.nodes["transition1"].A  # shared
    results = []
    for graph, data, states in (
        (chain.graph, chain.data, chain.states),
        (hand, hand_data, hand_states),
    ):
        with graph.batch():
            for node, y in zip(data, ys, strict=True):
                node.push(y)
        marginals = []
        for edge in states:
            edge.marginal.subscribe(marginals.append)
        results.append(marginals)
        # the observation's forward message is read by nobody: neither it nor the equality's
        # message into the observation node is computed
        assert graph.edges["o3"].forward.value is None and graph.edges["y3"].forward.value is None
    assert_gaussians(results[0], *numpy_rts(A, Q, C, R, m0, V0, ys))
    for a, b in zip(*results, strict=True):
        np.testing.assert_array_equal(a.mean, b.mean)
        np.testing.assert_array_equal(a.cov, b.cov)


def test_skipped_chain_message_is_computed_on_demand():
    rng = np.random.default_rng(12)
    A, Q, C, R, m0, V0 = random_system(rng, 2, 2)
    ys = simulate(rng, A, Q, C, R, m0, V0, 10)
    chain = build_chain(A, Q, C, R, Gaussian(m0, V0), len(ys))
    with chain.graph.batch():
        for node, y in zip(chain.data, ys, strict=True):
            node.push(y)
    got = []
    chain.graph.edges["y4"].forward.subscribe(got.append)
    # the prediction of y_4 from every other observation: the smoothed x_4 without y_4
    others = list(ys)
    others[3] = None
    sm, sV = numpy_rts(A, Q, C, R, m0, V0, others)
    np.testing.assert_allclose(got[-1].mean, C @ sm[3], rtol=RTOL)
    np.testing.assert_allclose(got[-1].cov, C @ sV[3] @ C.T + R, rtol=RTOL)


def test_smoother_empty_and_errors():
    A = Q = C = R = np.eye(1)
    prior = Gaussian([0.0], [[1.0]])
    got, errors = [], []
    reactivex.empty().pipe(rts_smoother(A, Q, C, R, prior)).subscribe(got.append, errors.append)
    assert got == [[]]
    reactivex.from_iterable([1.0, float("inf")]).pipe(rts_smoother(A, Q, C, R, prior)).subscribe(
        got.append, errors.append
    )
    assert len(errors) == 1 and isinstance(errors[0], MessageError)
    with pytest.raises(MessageError, match="shape"):
        smooth(A, Q, C, R, prior, [np.ones(2)])


def test_operators_validate_the_model_when_created():
    A, C, prior = np.eye(2), np.eye(2), Gaussian(np.zeros(2), np.eye(2))
    with pytest.raises(MessageError, match=r"'Q'.*positive semi-definite"):
        kalman_filter(A, -np.eye(2), C, np.eye(2), prior)
    with pytest.raises(MessageError, match=r"'R'.*symmetric"):
        rts_smoother(A, np.eye(2), C, np.array([[1.0, 0.5], [0.0, 1.0]]), prior)
    with pytest.raises(MessageError, match="A contains NaN"):
        kalman_filter(np.full((2, 2), np.nan), np.eye(2), C, np.eye(2), prior)
