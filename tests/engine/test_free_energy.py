"""Bethe free energy as a stream: exact -log p(y) on linear Gaussian chains (oracle: an
independent numpy Kalman filter's innovations), quadrature for the nonlinear node, point-mass
and flat edges, the breakdown, and errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate

from rxspike import Data, Equality, FactorGraph, Gaussian, LinearGaussian, Prior
from rxspike.approx import Linearization, Unscented, batched
from rxspike.engine import Node
from rxspike.errors import MessageError, RuleError
from rxspike.models.state_space import FilterSlice, NonlinearFilterSlice, build_chain


def _system(rng: np.random.Generator, d: int, k: int):
    A = rng.normal(size=(d, d))
    A *= 0.95 / max(1.0, float(np.abs(np.linalg.eigvals(A)).max()))
    L = rng.normal(size=(d, d))
    Q = 0.1 * (L @ L.T) + 0.05 * np.eye(d)
    C = rng.normal(size=(k, d))
    M = rng.normal(size=(k, k))
    R = 0.2 * (M @ M.T) + 0.1 * np.eye(k)
    P0 = rng.normal(size=(d, d))
    prior = Gaussian(rng.normal(size=d), P0 @ P0.T + np.eye(d))
    return A, Q, C, R, prior


def _simulate(rng, A, Q, C, R, prior, n, missing):
    x = prior.sample(rng)
    ys = []
    for t in range(n):
        x = rng.multivariate_normal(A @ x, Q)
        y = rng.multivariate_normal(C @ x, R)
        ys.append(None if t in missing else y)
    return ys


def _kalman_neg_log_evidence(A, Q, C, R, prior, ys) -> list[float]:
    """Independent oracle: per-step -log p(y_t | y_1:t-1) from the innovations."""
    m, V = prior.mean.copy(), prior.cov.copy()
    out = []
    for y in ys:
        m = A @ m
        V = A @ V @ A.T + Q
        if y is None:
            out.append(0.0)
            continue
        S = C @ V @ C.T + R
        r = y - C @ m
        _, logdet = np.linalg.slogdet(2 * np.pi * S)
        out.append(0.5 * (r @ np.linalg.solve(S, r) + logdet))
        K = np.linalg.solve(S, C @ V).T
        m = m + K @ r
        V = V - K @ S @ K.T
    return out


@pytest.mark.parametrize("seed", range(8))
def test_chain_and_filter_free_energy_equal_minus_log_evidence(seed: int) -> None:
    rng = np.random.default_rng(seed)
    d, k = int(rng.integers(1, 5)), int(rng.integers(1, 5))
    A, Q, C, R, prior = _system(rng, d, k)
    n = 12
    missing = set(rng.choice(n, size=3, replace=False).tolist())
    ys = _simulate(rng, A, Q, C, R, prior, n, missing)
    per_step = _kalman_neg_log_evidence(A, Q, C, R, prior, ys)
    expected = sum(per_step)

    chain = build_chain(A, Q, C, R, prior, n)
    smoothed: list[float] = []
    chain.graph.free_energy.subscribe(smoothed.append)
    with chain.graph.batch():
        for node, y in zip(chain.data, ys, strict=True):
            node.push(y)
    assert len(smoothed) == 1
    assert abs(smoothed[0] - expected) <= 1e-8 * abs(expected)

    filt = FilterSlice(A, Q, C, R, prior)
    filtered: list[float] = []
    filt.graph.free_energy.subscribe(filtered.append)
    for y in ys:
        filt.step(y)
    assert len(filtered) == n  # one value per wave, none before the first observation
    for value, ref in zip(filtered, per_step, strict=True):
        assert abs(value - ref) <= 1e-8 * max(abs(ref), 1.0)
    assert abs(sum(filtered) - expected) <= 1e-8 * abs(expected)


def test_breakdown_sums_to_total_and_clamps_points() -> None:
    A, Q, C, R = np.eye(2), 0.1 * np.eye(2), np.eye(2), np.eye(2)
    filt = FilterSlice(A, Q, C, R, Gaussian(np.zeros(2), np.eye(2)))
    terms = []
    filt.graph.free_energy_terms.subscribe(terms.append)
    filt.step(np.array([0.3, -0.2]))
    (record,) = terms
    parts = sum(u - h for u, h in record.nodes.values())
    parts += sum(c * h for c, h in record.edges.values())
    assert math.isclose(parts, record.total, rel_tol=1e-12)
    assert set(record.nodes) == {"x_prev.prior", "x.transition", "y.obs", "y.data"}
    assert record.nodes["y.data"] == (0.0, 0.0)
    assert "y" not in record.edges  # a point-mass edge has no entropy term
    assert set(record.edges) == {"x_prev", "x"}
    filt.step(None)  # missing: the data node drops out, the flat y edge too
    assert "y.data" not in terms[-1].nodes and abs(terms[-1].total) < 1e-12


def test_readme_graph_free_energy() -> None:
    """The README's explicit graph (an open end on x1a): F = -log N(y; C m, C P C^T + R)."""
    A = np.array([[1.0, 0.5], [0.0, 1.0]])
    Q, C, R = 0.1 * np.eye(2), np.array([[1.0, 0.0]]), np.array([[0.5]])
    prior = Gaussian(np.array([0.0, 1.0]), np.eye(2))
    g = FactorGraph()
    x0, x1, x1a, x1b, y1 = (
        g.edge(n, d) for n, d in [("x0", 2), ("x1", 2), ("x1a", 2), ("x1b", 2), ("y1", 1)]
    )
    g.add(Prior("x0.prior", x0, prior))
    g.add(LinearGaussian("transition", x0, x1, A, Q))
    g.add(Equality("x1.eq", [x1], [x1a, x1b]))
    g.add(LinearGaussian("observation", x1b, y1, C, R))
    data = g.add(Data("y1.data", y1))
    values: list[float] = []
    g.free_energy.subscribe(values.append)
    data.push(0.7)
    ref = _kalman_neg_log_evidence(A, Q, C, R, prior, [np.array([0.7])])[0]
    assert values and math.isclose(values[-1], ref, rel_tol=1e-10)


def test_nonlinear_node_linear_f_is_exact() -> None:
    """With a linear f, both approximations are exact: F matches the Kalman filter."""
    A = np.array([[0.9, 0.1], [-0.2, 0.8]])
    Q, C, R = 0.2 * np.eye(2), np.array([[1.0, 0.5]]), np.array([[0.3]])
    prior = Gaussian(np.array([0.5, -0.5]), np.eye(2))
    ys = [np.array([0.4]), None, np.array([-0.1])]
    ref = _kalman_neg_log_evidence(A, Q, C, R, prior, ys)
    for method in (Unscented(), Linearization()):
        filt = NonlinearFilterSlice(lambda x: A @ x, Q, C, R, prior, method=method)
        values: list[float] = []
        filt.graph.free_energy.subscribe(values.append)
        for y in ys:
            filt.step(y)
        np.testing.assert_allclose(values, ref, rtol=1e-9, atol=1e-12)


def test_nonlinear_observation_close_to_quadrature() -> None:
    """y ~ N(sin x, r), x ~ N(m, v): the UT free energy approximates -log p(y) (quadrature)."""
    m, v, r, y = 0.3, 0.05, 0.1, 0.45
    f = batched(np.sin)
    g = FactorGraph()
    x, hx, obs = g.edge("x", 1), g.edge("hx", 1), g.edge("y", 1)
    from rxspike.engine import GaussianNode
    from rxspike.engine.nonlinear_node import Nonlinear

    g.add(Prior("prior", x, Gaussian(m, v)))
    g.add(Nonlinear("h", [x], hx, f, Unscented()))
    g.add(GaussianNode("noise", hx, obs, r))
    data = g.add(Data("data", obs))
    values: list[float] = []
    g.free_energy.subscribe(values.append)
    data.push(y)

    def integrand(t: float) -> float:
        return math.exp(-0.5 * (t - m) ** 2 / v - 0.5 * (y - math.sin(t)) ** 2 / r) / (
            2 * math.pi * math.sqrt(v * r)
        )

    evidence, _ = integrate.quad(integrand, m - 12 * math.sqrt(v), m + 12 * math.sqrt(v))
    assert abs(values[-1] - (-math.log(evidence))) < 0.01


def test_known_control_point_mass_is_clamped() -> None:
    """f(x, u) = A x + B u with a known (point) control: still exact."""
    A, B = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([0.0, 0.1])
    Q, C, R = 0.05 * np.eye(2), np.eye(2), 0.2 * np.eye(2)
    prior = Gaussian(np.zeros(2), np.eye(2))
    u = 0.7
    filt = NonlinearFilterSlice(
        lambda x, uu: A @ x + B * uu[0], Q, C, R, prior, control_dim=1, method=Linearization()
    )
    values: list[float] = []
    filt.graph.free_energy.subscribe(values.append)
    y = np.array([0.1, 0.2])
    filt.step(y, np.array([u]))
    m_pred = B * u
    S = C @ (A @ prior.cov @ A.T + Q) @ C.T + R
    res = y - C @ m_pred
    ref = 0.5 * (res @ np.linalg.solve(S, res) + np.linalg.slogdet(2 * np.pi * S)[1])
    assert math.isclose(values[-1], ref, rel_tol=1e-9)


def test_node_without_rule_and_improper_prior_reach_on_error() -> None:
    class Opaque(Node):
        def __init__(self, name, inp):
            super().__init__(name)
            self.declare_interface("in", inp, "head")
            self.declare_outbound("in", lambda: Gaussian.flat(1), depends=())

    g = FactorGraph()
    e = g.edge("e", 1)
    g.add(Prior("p", e, Gaussian(0.0, 1.0)))
    g.add(Opaque("opaque", e))
    errors: list[Exception] = []
    g.free_energy.subscribe(lambda _v: None, errors.append)
    assert errors and isinstance(errors[0], RuleError) and "'opaque'" in str(errors[0])

    g2 = FactorGraph()
    x, y = g2.edge("x", 2), g2.edge("y", 1)
    # a flat prior on x, of which y sees one coordinate only: the evidence is not defined
    g2.add(Prior("flat", x, Gaussian.flat(2)))
    g2.add(LinearGaussian("obs", x, y, [[1.0, 0.0]], 1.0))
    data = g2.add(Data("data", y))
    errors2: list[Exception] = []
    g2.free_energy.subscribe(lambda _v: None, errors2.append)
    data.push(0.5)
    assert errors2 and "'obs'" in str(errors2[0])


def test_protocol_defaults_lend_nothing_and_name_a_node_that_declares_more() -> None:
    """Node's free-energy protocol: the defaults lend nothing to the cancellations, and a node
    that declares what it does not implement (sends_factor without energy_given, lends_beliefs
    without energy_beliefs) ends the stream with a RuleError naming it."""

    class Source(Node):
        sends_factor = True

        def __init__(self, name, out):
            super().__init__(name)
            self.declare_interface("out", out, "tail")
            self.declare_outbound("out", lambda: Gaussian(0.0, 1.0), depends=())

        def energy_terms(self):
            return 0.0, 0.0

    class Lender(Node):
        def __init__(self, name, inp, out):
            super().__init__(name)
            self.declare_interface("in", inp, "head")
            self.declare_interface("out", out, "tail")
            self.declare_outbound("out", lambda m: m)
            self.declare_outbound("in", lambda m: m)

        @property
        def lends_beliefs(self):
            return True

        def energy_terms(self):
            return 0.0, 0.0

    g = FactorGraph()
    x = g.edge("x", 1)
    node = Lender("plain", x, g.edge("unused", 1))
    assert not (node.clamps or node.sends_factor or Node.lends_beliefs.fget(node))
    assert node.energy_conditional() is None
    for name, build in (
        ("src", lambda g, x, z: (Source("src", x), LinearGaussian("t", x, z, 1.0, 1.0))),
        ("lender", lambda g, x, z: (Prior("p", x, Gaussian(0.0, 1.0)), Lender("lender", x, z))),
    ):
        g = FactorGraph()
        x, z = g.edge("x", 1), g.edge("z", 1)
        for item in build(g, x, z):
            g.add(item)
        errors: list[Exception] = []
        g.free_energy.subscribe(lambda _v: None, errors.append)
        assert errors and isinstance(errors[0], RuleError), name
        assert f"'{name}'" in str(errors[0]) and "energy_" in str(errors[0])


def test_free_energy_follows_nodes_added_later_and_dispose() -> None:
    g = FactorGraph()
    x = g.edge("x", 1)
    g.add(Prior("p", x, Gaussian(0.0, 2.0)))
    values: list[float] = []
    g.free_energy.subscribe(values.append)
    y = g.edge("y", 1)
    g.add(LinearGaussian("obs", x, y, 1.0, 1.0))
    g.add(Data("d", y, 1.0))
    g.add(Prior("kick", g.edge("z", 1)))  # an unset prior on a fresh edge is a constant factor
    with g.batch():
        pass
    assert math.isclose(values[-1], -float(Gaussian(0.0, 3.0).logpdf(1.0)), rel_tol=1e-12)
    g.dispose()
    completed: list[bool] = []
    g.free_energy.subscribe(lambda _v: None, None, lambda: completed.append(True))
    assert completed == [True]


def test_episode_records_state_filter_free_energy(tmp_path) -> None:
    """The agent's per-step free energy is the surprise of y_t: against the closed form
    -log N(y_t; g(m, u_t), J V J^T + Q + R) from the recorded beliefs (UT error: tiny)."""
    import json

    import gymnasium as gym

    from rxspike.agent import run_episode
    from rxspike.mountain_car import ENV_ID, mountain_car_agent, register_envs
    from rxspike.mountain_car.experiment import MountainCarRecord, plot_episode
    from rxspike.mountain_car.physics import transition

    register_envs()
    agent = mountain_car_agent("reference", horizon=4)
    beliefs, observed = [], []
    original = agent.observe

    def observe(observation, **kwargs):
        beliefs.append(agent.belief)
        observed.append((np.atleast_1d(agent.control), observation))
        original(observation, **kwargs)

    agent.observe = observe  # type: ignore[method-assign]
    env = gym.make(ENV_ID, obs_noise=1e-4, max_episode_steps=3)
    result = run_episode(env, agent, 3, hooks=[MountainCarRecord(0.5)], progress=False, seed=1)
    assert len(result.free_energy) == 3
    noise = 2e-4 * np.eye(2)
    for value, belief, (u, y) in zip(result.free_energy, beliefs, observed, strict=True):
        m, V = belief.mean, belief.cov
        eps = 1e-6
        J = np.column_stack(
            [
                (transition(m + eps * e, u) - transition(m - eps * e, u)) / (2 * eps)
                for e in np.eye(2)
            ]
        )
        ref = -float(Gaussian(transition(m, u), J @ V @ J.T + noise).logpdf(y))
        assert value is not None and abs(value - ref) < 1e-6 * abs(ref)
    assert json.loads(result.to_json())["free_energy"] == result.free_energy
    pytest.importorskip("matplotlib")
    plot_episode(result, tmp_path / "episode.png")
    assert (tmp_path / "episode.png").stat().st_size > 0
    agent.dispose()


def test_one_approximation_shared_by_nodes_keeps_no_counters() -> None:
    """Issue 12: counters live on the nodes; the shared Approximation holds settings only."""
    from rxspike.engine import GaussianNode
    from rxspike.engine.nonlinear_node import Nonlinear

    method = Unscented(beta=-3.0)  # a negative centre weight: improper backward messages
    g = FactorGraph()
    nodes = []
    for name in ("p", "q"):
        a, b, o, y = (g.edge(f"{name}.{e}", 1) for e in ("a", "b", "o", "y"))
        g.add(Prior(f"{name}.pa", a, Gaussian([0.0], [[1.0]])))
        g.add(Prior(f"{name}.pb", b, Gaussian([0.0], [[1.0]])))
        nodes.append(g.add(Nonlinear(f"{name}.g", [a, b], o, lambda u, w: u + w**2, method)))
        g.add(GaussianNode(f"{name}.noise", o, y, [[1e-3]]))
        a.marginal.subscribe(lambda _q: None)
    g.add(Data("p.data", g.edges["p.y"], [1.0]))  # only node p sees data
    with g.batch():  # run the pending wave
        pass
    assert [n.improper_count for n in nodes] == [1, 0]
    assert not hasattr(method, "improper_count")


def test_deterministic_nodes_and_evidence_give_minus_log_evidence() -> None:
    """x1 ~ N(m1, V1), x2 ~ N(m2, V2), s = x1 + x2, z = A s + b, y ~ N(z, R) observed, and an
    Evidence factor N(x1; e, E): F = -log of the closed-form evidence (Gaussian marginalisation)."""
    from rxspike.engine import Addition, Evidence, GaussianNode, Linear

    rng = np.random.default_rng(3)
    d = 2
    m1, m2, e = rng.normal(size=d), rng.normal(size=d), rng.normal(size=d)
    V1, V2, E = (np.eye(d) * v for v in (0.7, 1.3, 2.0))
    A, b, R = np.array([[1.0, 0.4], [-0.2, 0.9]]), np.array([0.3, -0.1]), 0.5 * np.eye(d)
    y = rng.normal(size=d)
    g = FactorGraph()
    x1, x1a, x1b, x2, s, z, obs = (g.edge(n, d) for n in ("x1", "x1a", "x1b", "x2", "s", "z", "y"))
    g.add(Prior("p1", x1, Gaussian(m1, V1)))
    g.add(Equality("x1.eq", [x1], [x1a, x1b]))
    g.add(Evidence("ev", x1b, Gaussian(e, E)))
    g.add(Prior("p2", x2, Gaussian(m2, V2)))
    g.add(Addition("sum", x1a, x2, s))
    g.add(Linear("map", s, z, A, b))
    g.add(GaussianNode("noise", z, obs, R))
    data = g.add(Data("data", obs))
    values: list[float] = []
    g.free_energy.subscribe(values.append)
    data.push(y)
    # closed form: Z = N(e; m1, V1 + E) * N(y; A (m1' + m2) + b, A (V1' + V2) A^T + R), with
    # x1 | evidence ~ N(m1', V1')
    K = V1 @ np.linalg.inv(V1 + E)
    m1p, V1p = m1 + K @ (e - m1), V1 - K @ V1
    log_z = float(Gaussian(m1, V1 + E).logpdf(e))
    log_z += float(Gaussian(A @ (m1p + m2) + b, A @ (V1p + V2) @ A.T + R).logpdf(y))
    assert values and math.isclose(values[-1], -log_z, rel_tol=1e-9)


@pytest.mark.parametrize("d", [1, 2, 3, 4])
def test_gaussian_factor_kernel_equals_numpy_in_every_dimension(d: int) -> None:
    """The compiled factor kernel's (U, H) and belief marginals of a Gaussian factor with one or
    two free variables equal numpy's closed forms (inverse, slogdet) with precisions spanning
    orders of magnitude, and a non-PD matrix or belief raises MessageError."""
    from rxspike.rules import energy

    rng = np.random.default_rng(3 + d)
    log2pi = math.log(2 * math.pi)
    for _ in range(20):
        F = rng.normal(size=(d, d)) * 10.0 ** rng.uniform(-3, 3, size=d)[:, None]
        P = F @ F.T + 1e-3 * np.eye(d)
        assert energy.logdet_pd(P) == pytest.approx(np.linalg.slogdet(P)[1], rel=1e-10, abs=1e-9)
        messages = []
        for _ in range(2):
            F = rng.normal(size=(d, d)) * 10.0 ** rng.uniform(-2, 2)
            messages.append(Gaussian.from_canonical(rng.normal(size=d), F @ F.T + 1e-2 * np.eye(d)))
        F = rng.normal(size=(d, d))
        Q = F @ F.T + 0.1 * np.eye(d)
        Lam = np.linalg.inv(Q)
        Lam = 0.5 * (Lam + Lam.T)
        A, c = rng.normal(size=(d, d)), rng.normal(size=d)
        for free in (1, 2):
            coefficients = [-A, np.eye(d)]
            blocks = list(zip(messages[:free], coefficients[:free], strict=True))
            if free == 1:  # an observed output: y clamps the residual's second block
                y = rng.normal(size=d)
                blocks.append((Gaussian.point(y), np.eye(d)))
            U, H, marginals = energy.gaussian_factor_beliefs(
                blocks, c, Lam, np.linalg.slogdet(Q)[1]
            )
            G = np.hstack(coefficients[:free])
            offset = c + (y if free == 1 else 0.0)
            W = np.zeros((free * d, free * d))
            for j, message in enumerate(messages[:free]):
                W[j * d : (j + 1) * d, j * d : (j + 1) * d] = message.precision
            xi = np.concatenate([message.xi for message in messages[:free]])
            joint = W + G.T @ Lam @ G
            cov = np.linalg.inv(joint)
            mean = cov @ (xi - G.T @ Lam @ offset)
            r = G @ mean + offset
            expected = np.trace(G.T @ Lam @ G @ cov) + r @ Lam @ r
            U_ref = 0.5 * (d * log2pi + np.linalg.slogdet(Q)[1] + expected)
            H_ref = 0.5 * (free * d * (1 + log2pi) + np.linalg.slogdet(cov)[1])
            assert U == pytest.approx(U_ref, rel=1e-8, abs=1e-9)
            assert H == pytest.approx(H_ref, rel=1e-8, abs=1e-9)
            for j in range(free):
                block = slice(j * d, (j + 1) * d)
                q_mean, q_cov = marginals[j]
                np.testing.assert_allclose(q_mean, mean[block], rtol=1e-7, atol=1e-9)
                np.testing.assert_allclose(q_cov, cov[block, block], rtol=1e-7, atol=1e-12)
            assert (marginals[1] is None) == (free == 1)
    singular = np.ones((d, d)) if d > 1 else np.zeros((1, 1))
    for bad in (singular, -np.eye(d)):
        with pytest.raises(MessageError):
            energy.logdet_pd(bad)
    flat = Gaussian.flat(d)
    with pytest.raises(MessageError):
        energy.gaussian_factor_beliefs([(flat, np.eye(d)), (flat, np.eye(d))], c, Lam, 0.0)


def test_source_terms_cancel_and_borrow_the_neighbours_belief() -> None:
    """A source's entropy cancels against its edge's, and its edge marginal comes from the
    neighbouring LinearGaussian's joint belief: the breakdown's x_prev entropy and the prior's
    average energy equal those from forward * backward (computed once the marginal is watched),
    and an Evidence on a LinearGaussian's output gives -log N(e; A m + b, A V A^T + Q + E)."""
    from rxspike.engine import Evidence
    from rxspike.rules import energy

    rng = np.random.default_rng(11)
    for d in (1, 2, 3):
        A, Q, C, R, prior = _system(rng, d, d)
        filt = FilterSlice(A, Q, C, R, prior)
        terms = []
        filt.graph.free_energy_terms.subscribe(terms.append)
        filt.step(rng.normal(size=d))
        backward = filt.graph.edges["x_prev"].backward
        assert backward.value is None  # nothing computes the message to x_prev
        marginals = []
        filt.graph.edges["x_prev"].marginal.subscribe(marginals.append)
        filt.step(rng.normal(size=d))
        q = marginals[-1]  # forward * backward, now that something listens
        record = terms[-1]
        assert record.edges["x_prev"][1] == pytest.approx(energy.edge_entropy(q), rel=1e-10)
        U, H = filt.prior_node.energy_terms()  # the full term from the messages
        assert record.nodes["x_prev.prior"] == pytest.approx((U, H), rel=1e-10)

        m, V = rng.normal(size=d), np.eye(d) * 0.8
        e, E = rng.normal(size=d), np.eye(d) * 0.3
        g = FactorGraph()
        x, z = g.edge("x", d), g.edge("z", d)
        g.add(Prior("p", x, Gaussian(m, V)))
        g.add(LinearGaussian("t", x, z, A, Q))
        values: list[float] = []
        g.free_energy.subscribe(values.append)
        g.add(Evidence("ev", z, Gaussian(e, E)))
        with g.batch():
            pass
        ref = -float(Gaussian(A @ m, A @ V @ A.T + Q + E).logpdf(e))
        assert math.isclose(values[-1], ref, rel_tol=1e-10)


def _totals_fast_and_general(build, pushes):
    """Per wave: the free energy alone (the chains folded) and the total of the breakdown (the
    general sum, every term computed), on two copies of one graph fed the same pushes."""
    fast_graph, fast_sources = build()
    general_graph, general_sources = build()
    fast: list[float] = []
    general: list = []
    fast_graph.free_energy.subscribe(fast.append)
    general_graph.free_energy_terms.subscribe(general.append)
    for push in pushes:
        for graph, sources in ((fast_graph, fast_sources), (general_graph, general_sources)):
            with graph.batch():
                for name, value in push.items():
                    sources[name].push(value)
    assert fast_graph._free_energy.layout.chains  # a chain was folded
    return fast, [record.total for record in general]


def test_folded_chains_equal_the_general_sum_and_the_closed_form() -> None:
    """A prior, a LinearGaussian and a GaussianNode folded into one chain that ends in data,
    next to a tree whose prior, LinearGaussian and GaussianNode lead to an Equality (no chain:
    the general sum, the prior's marginal from the LinearGaussian's belief): the free energy
    equals the general Bethe sum (the breakdown's total) and -log p(y1, y2, y3) in closed form,
    in 1-4 dimensions, with a missing observation, and with point-mass priors (the chain's
    identity does not hold: its members' sum)."""
    from rxspike.engine import Equality, GaussianNode

    rng = np.random.default_rng(21)
    for d in (1, 2, 3, 4):
        A, Q, C, R, prior = _system(rng, d, d)
        B = rng.normal(size=(d, d))
        N = 0.3 * np.eye(d)

        def build(A=A, Q=Q, C=C, R=R, B=B, N=N, d=d):
            g = FactorGraph()
            x0, x1, z, u, za, zb, y1, w, y2 = (
                g.edge(n, d) for n in ("x0", "x1", "z", "u", "za", "zb", "y1", "w", "y2")
            )
            p = g.add(Prior("p", x0))
            g.add(LinearGaussian("t", x0, x1, A, Q, b=np.full(d, 0.2)))
            g.add(GaussianNode("n", x1, z, N))
            g.add(LinearGaussian("m", z, u, np.eye(d), N))  # the chain's end: its belief gives q
            g.add(Equality("eq", [u], [za, zb]))
            g.add(LinearGaussian("o1", za, y1, C, R))
            g.add(LinearGaussian("o2", zb, w, B, R))
            g.add(GaussianNode("n2", w, y2, N))
            d1, d2 = g.add(Data("d1", y1)), g.add(Data("d2", y2))
            x3, v, y3 = g.edge("x3", d), g.edge("v", d), g.edge("y3", d)
            p3 = g.add(Prior("p3", x3))
            g.add(LinearGaussian("t3", x3, v, A, Q, b=np.full(d, 0.2)))
            g.add(GaussianNode("n3", v, y3, N))
            d3 = g.add(Data("d3", y3))
            return g, {"p": p, "d1": d1, "d2": d2, "p3": p3, "d3": d3}

        ys = [(rng.normal(size=d), rng.normal(size=d)) for _ in range(3)]
        pushes = [{"p": prior, "d1": y1v, "d2": y2v, "p3": prior, "d3": y2v} for y1v, y2v in ys]
        pushes.append({"p": prior, "d1": None, "d2": ys[0][1], "d3": None})  # missing
        point = Gaussian.point(prior.mean)
        pushes.append({"p": point, "d1": ys[1][0], "d2": ys[1][1], "p3": point, "d3": ys[2][0]})
        fast, general = _totals_fast_and_general(build, pushes)
        assert len(fast) == len(general) == len(pushes)
        for a, b in zip(fast, general, strict=True):
            assert a == pytest.approx(b, rel=1e-9, abs=1e-9)
        # closed form: z ~ N(m, V) (prior through t and n), y1 = C z + r1, y2 = B z + n2' + r2;
        # y3 ~ N(A m3 + b, A V3 A^T + Q + N) from the latest p3
        p3 = prior
        for push, value in zip(pushes, fast, strict=True):
            p3 = push.get("p3", p3)
            log_z3 = 0.0
            if push["d3"] is not None:
                V3 = np.zeros((d, d)) if p3.is_point else p3.cov
                log_z3 = float(
                    Gaussian(A @ p3.mean + 0.2, A @ V3 @ A.T + Q + N).logpdf(push["d3"])
                )
            p = push["p"]
            m0, V0 = p.mean, (np.zeros((d, d)) if p.is_point else p.cov)
            m, V = A @ m0 + 0.2, A @ V0 @ A.T + Q + 2 * N
            rows, offsets, noises = [], [], []
            if push["d1"] is not None:
                rows.append(C), offsets.append(push["d1"]), noises.append(R)
            rows.append(B), offsets.append(push["d2"]), noises.append(R + N)
            H = np.vstack(rows)
            S = H @ V @ H.T
            k = 0
            for noise in noises:
                S[k : k + d, k : k + d] += noise
                k += d
            log_z = float(Gaussian(H @ m, S).logpdf(np.concatenate(offsets))) + log_z3
            assert value == pytest.approx(-log_z, rel=1e-8)


@pytest.mark.parametrize("d", [1, 2, 3, 5, 8])
def test_the_compiled_predictive_energy_equals_scipy_and_refuses_what_it_cannot_do(d) -> None:
    """The compiled -log N(y; A m + b, A V A^T + Q) equals scipy's density for every
    dimension, with moments spanning 6 orders of magnitude, from the messages' arrays and from
    their slots alike, and returns None for a non-point y or a source that is not a density."""
    from scipy import stats

    from rxspike import _kernels as K
    from rxspike.gaussian.slots import _load

    def _slot(g: Gaussian) -> None:  # g moved into a slot of its own (as the kernels make them)
        arena = np.empty(K.slot_size(g.dim))
        _load(arena, 0, g)
        arena.setflags(write=False)
        g._base, g._arena = 0, arena
    from rxspike.rules import energy

    rng = np.random.default_rng(9 + d)
    k = max(1, d - 1)
    for _ in range(20):
        A, b = rng.normal(size=(k, d)), rng.normal(size=k)
        F = rng.normal(size=(k, k)) * 10.0 ** rng.uniform(-3, 3)
        Q = F @ F.T + 1e-2 * np.eye(k)
        F = rng.normal(size=(d, d)) * 10.0 ** rng.uniform(-3, 3)
        message = Gaussian(rng.normal(size=d), F @ F.T + 1e-3 * np.eye(d))
        y = Gaussian.point(rng.normal(size=k))
        constants = energy.predictive_constants(A, b, Q)
        S = A @ message.cov @ A.T + Q
        oracle = -stats.multivariate_normal(A @ message.mean + b, S).logpdf(y.mean)
        # a source in canonical form (its precision tested) and in moment form (its covariance)
        moments = Gaussian(message.mean, message.cov)
        canonical = Gaussian.from_canonical(message.xi, message.precision)
        for source in (moments, canonical):
            fast = energy.predictive(message, y, constants, density=source)  # arrays
            assert fast == pytest.approx(oracle, rel=1e-8, abs=1e-8)
            _slot(source)  # the message and the source in slots (as the kernels make them)
            _slot(message)
            assert energy.predictive(message, y, constants, density=source) == fast
        # a message whose slot holds no moments (canonical form only): its arrays are read
        slotted = energy.predictive(canonical, y, constants, density=message)
        assert slotted == pytest.approx(oracle, rel=1e-8, abs=1e-8)
    assert energy.predictive(message, message, constants) is None  # not a point
    improper = Gaussian.from_canonical(
        np.zeros(d), np.diag([1.0] * (d - 1) + [-1.0]), allow_improper=True
    )
    for bad in (Gaussian.flat(d), Gaussian.point(np.zeros(d)), improper):
        assert energy.predictive(message, y, constants, density=bad) is None  # arrays
        _slot(bad)
        assert energy.predictive(message, y, constants, density=bad) is None  # slots
    for bad in (Gaussian.flat(d), Gaussian.point(np.zeros(d)), improper):
        assert not energy.is_density(bad)
    assert not energy.is_density(improper) and energy.is_density(message)
    assert not energy.is_density(Gaussian(np.zeros(3), np.diag([1.0, 1.0, 0.0])))
    assert energy.is_density(Gaussian(np.zeros(3), np.eye(3)))


def test_filter_slice_chain_equals_the_breakdown_total() -> None:
    """The filter slice's folded chain (prior -> transition -> observation -> data, computed in
    FreeEnergy.run's own frame in 2-D) equals the breakdown's general sum at every step,
    including a missing observation, in 1-3 dimensions."""
    rng = np.random.default_rng(4)
    for d in (1, 2, 3):
        A, Q, C, R, prior = _system(rng, d, d)
        ys = _simulate(rng, A, Q, C, R, prior, 6, {2})
        fast_slice, general_slice = FilterSlice(A, Q, C, R, prior), FilterSlice(A, Q, C, R, prior)
        fast: list[float] = []
        general: list = []
        fast_slice.graph.free_energy.subscribe(fast.append)
        general_slice.graph.free_energy_terms.subscribe(general.append)
        for y in ys:
            fast_slice.step(y)
            general_slice.step(y)
        layout = fast_slice.graph._free_energy.layout
        assert layout.chains and layout.rest is None  # the chain was folded: all of it
        assert fast == pytest.approx([record.total for record in general], rel=1e-10, abs=1e-10)
        assert fast[2] == 0.0  # missing: -log of a density's integral


def test_chain_from_a_three_dimensional_source_into_two_dimensional_data() -> None:
    """prior (3-D) -> LinearGaussian (2x3) -> x (2-D) -> observation -> data: one chain mixing
    the numpy density test with the 2-D predictive path; F = -log N(y; C (A m + b), ...)."""
    rng = np.random.default_rng(6)
    A, C = rng.normal(size=(2, 3)), rng.normal(size=(2, 2))
    Q, R = 0.4 * np.eye(2), np.array([[0.5, 0.1], [0.1, 0.3]])
    m, V = rng.normal(size=3), np.diag([1.0, 2.0, 0.5])
    g = FactorGraph(suppress=False)
    x0, x, y = g.edge("x0", 3), g.edge("x", 2), g.edge("y", 2)
    p = g.add(Prior("p", x0, Gaussian(m, V)))
    g.add(LinearGaussian("t", x0, x, A, Q, b=np.array([0.1, -0.2])))
    g.add(LinearGaussian("o", x, y, C, R))
    data = g.add(Data("d", y))
    values: list[float] = []
    g.free_energy.subscribe(values.append)
    for _ in range(3):
        observed = rng.normal(size=2)
        with g.batch():
            p.push(Gaussian(m, V))
            data.push(observed)
        mf, Vf = A @ m + np.array([0.1, -0.2]), A @ V @ A.T + Q
        ref = -float(Gaussian(C @ mf, C @ Vf @ C.T + R).logpdf(observed))
        assert math.isclose(values[-1], ref, rel_tol=1e-10)
    assert g._free_energy.layout.chains and g._free_energy.layout.rest is None


@pytest.mark.parametrize("suppress", [True, False])
def test_free_energy_follows_every_push_when_messages_repeat(suppress: bool) -> None:
    """An observation matrix of zeros makes the message into x the same flat message whatever
    y is: the free energy must still follow y (-log N(y; 0, R)) and the prior, whether the graph
    suppresses unchanged emissions (every source watched) or not (the sources' messages are
    relayed by their LinearGaussian neighbours, which always emit)."""
    A, Q, R = np.array([[0.9, 0.2], [0.0, 0.8]]), 0.3 * np.eye(2), np.diag([0.5, 2.0])
    g = FactorGraph(suppress=suppress)
    x0, x, y = g.edge("x0", 2), g.edge("x", 2), g.edge("y", 2)
    p = g.add(Prior("p", x0, Gaussian(np.zeros(2), np.eye(2))))
    g.add(LinearGaussian("t", x0, x, A, Q))
    g.add(LinearGaussian("o", x, y, np.zeros((2, 2)), R))
    data = g.add(Data("d", y))
    values: list[float] = []
    g.free_energy.subscribe(values.append)
    for value in ([0.5, -1.0], [2.0, 1.0], [0.5, -1.0]):
        data.push(np.array(value))
        assert values[-1] == pytest.approx(-float(Gaussian(np.zeros(2), R).logpdf(value)))
    p.push(Gaussian(np.ones(2), 0.5 * np.eye(2)))  # the value does not depend on the prior here
    assert len(values) == 4 and values[-1] == pytest.approx(values[-2])


@pytest.mark.parametrize("suppress", [True, False])
def test_free_energy_follows_pushes_on_a_graph_grown_after_subscribing(suppress: bool) -> None:
    """Subscribed before the observation exists: prior -> transition -> x (an open end), then an
    observation and its data are added. Every push of the prior or the data changes F, which
    must equal -log N(y; C (A m), C (A V A^T + Q) C^T + R) each time."""
    A, Q = np.array([[1.0, 0.3], [-0.2, 0.9]]), 0.2 * np.eye(2)
    C, R = np.array([[1.0, 0.5], [0.0, 2.0]]), np.diag([0.4, 0.7])
    g = FactorGraph(suppress=suppress)
    x0, x = g.edge("x0", 2), g.edge("x", 2)
    p = g.add(Prior("p", x0, Gaussian(np.zeros(2), np.eye(2))))
    g.add(LinearGaussian("t", x0, x, A, Q))
    values: list[float] = []
    g.free_energy.subscribe(values.append)
    y = g.edge("y", 2)
    g.add(LinearGaussian("o", x, y, C, R))
    data = g.add(Data("d", y))
    rng = np.random.default_rng(2)
    observed = np.zeros(2)
    for step in range(6):
        if step % 2:
            p.push(Gaussian(rng.normal(size=2), (0.5 + step) * np.eye(2)))
        else:
            observed = rng.normal(size=2)
            data.push(observed)
        prior = p.message
        S = C @ (A @ prior.cov @ A.T + Q) @ C.T + R
        ref = -float(Gaussian(C @ A @ prior.mean, S).logpdf(observed))
        assert values[-1] == pytest.approx(ref, rel=1e-10)
