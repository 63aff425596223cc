"""Reactive engine: streams, wiring errors, glitch-free waves, loops, errors and disposal."""

from __future__ import annotations

import time
import warnings

import numpy as np
import pytest
from reactivex import operators as ops

from rxspike.engine import (
    HEAD,
    TAIL,
    Addition,
    Data,
    Equality,
    FactorGraph,
    GaussianNode,
    Linear,
    LinearGaussian,
    Node,
    Prior,
    PropagationWarning,
    SliceTemplate,
    Stream,
)
from rxspike.errors import GraphError, MessageError, RuleError
from rxspike.gaussian import Gaussian


def count_rule_calls(graph):
    """Wrap every outbound rule of every node with a call counter (white-box)."""
    counts = {}
    for node in graph.nodes.values():
        for task in node._outbounds.values():
            counts[task.label] = 0

            def counted(*messages, _f=task.compute, _label=task.label):
                counts[_label] += 1
                return _f(*messages)

            task.compute = counted
    return counts


# ----------------------------------------------------------------------------- streams
def test_stream_replays_latest_and_pipes():
    s = Stream("s")
    early = []
    sub = s.subscribe(early.append)
    s.on_next(1)
    s.on_next(2)
    late = []
    s.pipe(ops.map(lambda v: 10 * v)).subscribe(late.append)
    assert late == [20]  # only the latest is replayed
    s.on_next(3)
    sub.dispose()
    s.on_next(4)
    assert early == [1, 2, 3]
    assert late == [20, 30, 40]
    done = []
    s.on_completed()
    s.subscribe(on_completed=lambda: done.append(True))
    assert done == [True]


# ----------------------------------------------------------------------------- wiring errors
def test_wiring_errors_name_node_and_edge():
    g = FactorGraph()
    x, y = g.edge("x", 2), g.edge("y", 2)
    g.add(Prior("p1", x))
    with pytest.raises(GraphError, match=r"'p2'.*tail of edge 'x'.*'p1'"):
        g.add(Prior("p2", x))
    with pytest.raises(GraphError, match=r"'lin'.*edges 'y' \(dim 2\) and 'x' \(dim 2\)"):
        Linear("lin", x, y, np.ones((3, 2)))
    z = g.edge("z", 3)
    with pytest.raises(GraphError, match=r"'eq'.*edge 'z' has dimension 3"):
        Equality("eq", [x], [z])
    with pytest.raises(GraphError, match=r"'g'.*edge 'z' has dimension 3"):
        GaussianNode("g", y, z, np.eye(2))
    with pytest.raises(GraphError, match="already exists"):
        g.edge("x", 2)
    with pytest.raises(GraphError, match="dim"):
        g.edge("w", 0)
    other = FactorGraph().edge("o", 2)
    with pytest.raises(GraphError, match=r"'d'.*edge 'o' belongs to another graph"):
        g.add(Data("d", other))
    with pytest.raises(GraphError, match="already used"):
        g.add(Data("p1", y))
    with pytest.raises(MessageError, match="not positive semi-definite"):
        GaussianNode("neg", x, y, -np.eye(2))


# ----------------------------------------------------------------------------- trees
def build_tree():
    """Two priors -> Addition -> s -> Equality -> (two noisy observations, one open end)."""
    g = FactorGraph()
    a, b, s, s1, s2, s3 = (g.edge(n, 2) for n in ("a", "b", "s", "s1", "s2", "s3"))
    y1, y2 = g.edge("y1", 2), g.edge("y2", 1)
    pa, pb = g.add(Prior("pa", a)), g.add(Prior("pb", b))
    g.add(Addition("add", a, b, s))
    g.add(Equality("eq", [s], [s1, s2, s3]))
    g.add(GaussianNode("noise", s1, y1, np.diag([0.5, 2.0])))
    g.add(LinearGaussian("proj", s2, y2, [[1.0, -1.0]], [[0.3]]))
    d1, d2 = g.add(Data("d1", y1)), g.add(Data("d2", y2))
    return g, (pa, pb, d1, d2), (a, b, s, s1, s2, s3, y1, y2)


def dense_posterior(ma, Va, mb, Vb, y1, y2):
    """Joint Gaussian over (a, b) conditioned on y1 = a + b + e1, y2 = [1,-1](a + b) + e2."""
    m = np.concatenate([ma, mb])
    V = np.block([[Va, np.zeros((2, 2))], [np.zeros((2, 2)), Vb]])
    S = np.hstack([np.eye(2), np.eye(2)])
    H = np.vstack([S, np.array([[1.0, -1.0]]) @ S])
    R = np.diag([0.5, 2.0, 0.3])
    K = V @ H.T @ np.linalg.inv(H @ V @ H.T + R)
    mp = m + K @ (np.concatenate([y1, y2]) - H @ m)
    Vp = V - K @ H @ V
    return mp, Vp


def test_tree_exact_and_each_outbound_once_per_wave():
    g, (pa, pb, d1, d2), edges = build_tree()
    counts = count_rule_calls(g)
    emissions = {e.name: [] for e in edges}
    for e in edges:
        e.marginal.subscribe(emissions[e.name].append)
    counts.update(dict.fromkeys(counts, 0))  # (subscribing polled the empty sources)
    rng = np.random.default_rng(0)
    for wave in range(3):
        ma, mb = rng.normal(size=2), rng.normal(size=2)
        Va, Vb = np.diag(rng.uniform(0.5, 2, 2)), np.diag(rng.uniform(0.5, 2, 2))
        y1, y2 = rng.normal(size=2), rng.normal(size=1)
        with g.batch():
            pa.push(Gaussian(ma, Va))
            pb.push(Gaussian(mb, Vb))
            d1.push(y1)
            d2.push(y2)
        # every outbound (all streams are observed by a marginal) computed exactly once
        assert all(c == wave + 1 for c in counts.values()), counts
        # every marginal emitted exactly once per wave (glitch-free)
        assert all(len(v) == wave + 1 for v in emissions.values())
        mp, Vp = dense_posterior(ma, Va, mb, Vb, y1, y2)
        qa, qb = emissions["a"][-1], emissions["b"][-1]
        np.testing.assert_allclose(qa.mean, mp[:2], rtol=1e-9)
        np.testing.assert_allclose(qb.cov, Vp[2:, 2:], rtol=1e-9)
        qs = emissions["s"][-1]
        np.testing.assert_allclose(qs.mean, mp[:2] + mp[2:], rtol=1e-9)
        for name in ("s1", "s2", "s3"):  # the equality node's edges share the marginal
            assert emissions[name][-1].allclose(qs, rtol=1e-9)


def test_unbatched_pushes_are_separate_waves_and_suppression():
    g, (pa, pb, d1, d2), edges = build_tree()
    counts = count_rule_calls(g)
    seen = []
    edges[0].marginal.subscribe(seen.append)
    prior = Gaussian(np.zeros(2), np.eye(2))
    pa.push(prior)
    pb.push(prior)
    d1.push(np.ones(2))
    d2.push([0.5])
    sources = {"a.forward", "b.forward", "y1.backward", "y2.backward"}

    def downstream():
        return {k: v for k, v in counts.items() if k not in sources}

    n_seen, before = len(seen), downstream()
    assert n_seen >= 1
    pa.push(Gaussian(np.zeros(2), np.eye(2)))  # equal message: suppressed at the source
    d1.push(np.ones(2))
    assert downstream() == before and len(seen) == n_seen
    d1.push(np.array([1.0, 1.0 + 1e-14]))  # within rtol=1e-10: suppressed too
    assert downstream() == before
    d1.push(np.array([1.0, 2.0]))  # a real change: one more emission
    assert len(seen) == n_seen + 1


@pytest.mark.slow
def test_long_chain_has_no_recursion_limit():
    n = 100_000
    g = FactorGraph()
    prev = g.edge("e0", 1)
    prior = g.add(Prior("prior", prev))
    cov = [[0.01]]
    for i in range(1, n + 1):
        nxt = g.edge(f"e{i}", 1)
        cov = g.add(GaussianNode(f"g{i}", prev, nxt, cov)).cov  # validated once, then reused
        prev = nxt
    got = []
    prev.marginal.subscribe(got.append)  # the last edge: open head, flat backward message
    start = time.perf_counter()
    prior.push(Gaussian([3.0], [[1.0]]))
    elapsed = time.perf_counter() - start
    assert got[-1].mean[0] == pytest.approx(3.0)
    assert got[-1].cov[0, 0] == pytest.approx(1.0 + 0.01 * n, rel=1e-9)
    assert elapsed < 30.0


# ----------------------------------------------------------------------------- loops
def build_cycle(n, dim, rng, max_iterations=1000):
    """Variables x_i on a cycle with priors N(mu_i, P_i) and couplings x_{i+1} ~ N(x_i, S)."""
    g = FactorGraph(max_iterations=max_iterations)
    S = np.diag(rng.uniform(0.5, 1.5, dim))
    p_edges = [g.edge(f"p{i}", dim) for i in range(n)]
    outs = [g.edge(f"c{i}", dim) for i in range(n)]  # leaves Eq_i
    ins = [g.edge(f"d{i}", dim) for i in range(n)]  # enters Eq_i
    priors = []
    for i in range(n):
        priors.append(g.add(Prior(f"prior{i}", p_edges[i])))
        g.add(Equality(f"eq{i}", [p_edges[i], ins[i]], [outs[i]]))
        g.add(GaussianNode(f"g{i}", outs[i], ins[(i + 1) % n], S))
    return g, priors, p_edges, S


def dense_means(mus, Ps, S):
    n, d = len(mus), len(mus[0])
    J = np.zeros((n * d, n * d))
    h = np.zeros(n * d)
    Si = np.linalg.inv(S)
    for i in range(n):
        blk = slice(i * d, (i + 1) * d)
        Pi = np.linalg.inv(Ps[i])
        J[blk, blk] += Pi + 2 * Si
        h[blk] = Pi @ mus[i]
        j = (i + 1) % n
        bj = slice(j * d, (j + 1) * d)
        J[blk, bj] -= Si
        J[bj, blk] -= Si
    return np.linalg.solve(J, h).reshape(n, d)


@pytest.mark.parametrize(("n", "dim"), [(3, 1), (5, 2)])
def test_loopy_gaussian_bp_converges_to_exact_means(n, dim):
    rng = np.random.default_rng(n)
    g, priors, p_edges, S = build_cycle(n, dim, rng)
    marginals = [[] for _ in range(n)]
    for i, e in enumerate(p_edges):
        e.marginal.subscribe(marginals[i].append)
    for _ in range(2):  # a second wave starts from the converged messages of the first
        mus = [rng.normal(size=dim) for _ in range(n)]
        Ps = [np.diag(rng.uniform(0.5, 2.0, dim)) for _ in range(n)]
        with warnings.catch_warnings():
            warnings.simplefilter("error", PropagationWarning)
            with g.batch():
                for p, m, P in zip(priors, mus, Ps, strict=True):
                    p.push(Gaussian(m, P))
        assert g.is_loopy and g.exhausted == []
        exact = dense_means(mus, Ps, S)
        for i in range(n):
            np.testing.assert_allclose(marginals[i][-1].mean, exact[i], rtol=1e-7, atol=1e-9)


class Flip(Node):
    """out = N(1 - mean(in), 1): iterating it on a loop oscillates 0, 1, 0, ... forever."""

    def __init__(self, name, inp, out):
        super().__init__(name)
        self.declare_interface("in", inp, HEAD)
        self.declare_interface("out", out, TAIL, inp.dim)
        self.declare_outbound("out", self._forward)
        self.declare_outbound("in", lambda m_out: Gaussian.flat(inp.dim))

    def _forward(self, m_in):
        mean = m_in.mean if m_in.has_moments else np.zeros(m_in.dim)
        return Gaussian(1.0 - mean, np.eye(m_in.dim))


def test_budget_stops_an_oscillating_loop():
    g = FactorGraph(max_iterations=40)
    u, v = g.edge("u", 1), g.edge("v", 1)
    g.add(Flip("flip", u, v))
    g.add(Linear("copy", v, u, [[1.0]]))
    seen = []
    start = time.perf_counter()
    with pytest.warns(PropagationWarning, match=r"'[uv]\.forward'.*budget of 40"):
        v.forward.subscribe(seen.append)  # starts the loop (from the flat message on u)
    assert time.perf_counter() - start < 10
    assert g.is_loopy and g.exhausted
    assert 39 <= len(seen) <= 41
    assert [q.mean[0] for q in seen[:4]] == [1.0, 0.0, 1.0, 0.0]


# ----------------------------------------------------------------------------- custom nodes
class Scale(Node):
    """out = k * in (test node written with the public subclass API); ``fail`` makes it raise.

    Its backward message also depends on its own input (as a linearised nonlinear node does).
    """

    def __init__(self, name, inp, out, k, fail=False):
        super().__init__(name)
        self.k, self.fail = k, fail
        self.declare_interface("in", inp, HEAD)
        self.declare_interface("out", out, TAIL, inp.dim)
        self.declare_outbound("out", self._forward)
        self.declare_outbound("in", self._backward, depends=("out", "in"))
        self.backward_inputs = []

    def _forward(self, m_in):
        if self.fail:
            raise ZeroDivisionError("boom")
        return Gaussian(self.k * m_in.mean, self.k**2 * m_in.cov)

    def _backward(self, m_out, m_in):
        self.backward_inputs.append((m_out, m_in))
        if m_out.is_flat:
            return m_out
        return Gaussian(m_out.mean / self.k, m_out.cov / self.k**2)


def test_custom_node_dependencies_include_own_input():
    g = FactorGraph()
    x, y = g.edge("x", 1), g.edge("y", 1)
    prior = g.add(Prior("p", x))
    node = g.add(Scale("scale", x, y, 2.0))
    data = g.add(Data("d", y))
    got = []
    x.marginal.subscribe(got.append)
    prior.push(Gaussian([1.0], [[1.0]]))
    data.push(None)  # missing observation: flat message, marginal = prior
    np.testing.assert_allclose(got[-1].mean, [1.0])
    data.push([4.0])
    assert got[-1].is_point and got[-1].mean[0] == pytest.approx(2.0)
    m_out, m_in = node.backward_inputs[-1]
    assert m_in.mean[0] == 1.0 and m_out.mean[0] == 4.0


def test_rule_error_reaches_downstream_subscribers_and_push_does_not_raise():
    g = FactorGraph()
    x, y, z = g.edge("x", 1), g.edge("y", 1), g.edge("z", 1)
    prior = g.add(Prior("p", x))
    g.add(Scale("bad", x, y, 2.0, fail=True))
    g.add(GaussianNode("after", y, z, [[1.0]]))
    errors, values = [], []
    z.marginal.subscribe(values.append, errors.append)
    y_errors = []
    y.forward.subscribe(on_error=y_errors.append)
    prior.push(Gaussian([1.0], [[1.0]]))  # does not raise
    assert values == []
    assert len(errors) == 1 and isinstance(errors[0], RuleError)
    msg = str(errors[0])
    assert "'bad'" in msg and "'y'" in msg and "forward" in msg and "boom" in msg
    assert y_errors == [errors[0]]
    assert isinstance(errors[0].__cause__, ZeroDivisionError)
    prior.push(Gaussian([2.0], [[1.0]]))  # the branch is terminated: nothing more, no hang
    assert len(errors) == 1


def test_bad_data_raises_at_push_and_none_is_flat():
    g = FactorGraph()
    x, y = g.edge("x", 2), g.edge("y", 2)
    g.add(Prior("p", x, Gaussian(np.zeros(2), np.eye(2))))
    g.add(GaussianNode("noise", x, y, np.eye(2)))
    data = g.add(Data("obs", y))
    got = []
    x.marginal.subscribe(got.append)
    n = len(got)
    with pytest.raises(MessageError, match=r"'obs'.*not finite"):
        data.push([1.0, np.nan])
    with pytest.raises(MessageError, match=r"'obs'.*shape"):
        data.push([1.0, 2.0, 3.0])
    with pytest.raises(MessageError, match=r"'obs'.*not numeric"):
        data.push("abc")
    assert len(got) == n  # nothing was emitted
    data.push(None)
    np.testing.assert_allclose(got[-1].cov, np.eye(2))
    data.push([2.0, 0.0])
    np.testing.assert_allclose(got[-1].mean, [1.0, 0.0])
    with pytest.raises(MessageError, match=r"'p'.*dimension"):
        g.nodes["p"].push(Gaussian([0.0], [[1.0]]))


# ----------------------------------------------------------------------------- laziness
def test_unobserved_streams_are_computed_on_demand():
    g = FactorGraph()
    x, y = g.edge("x", 1), g.edge("y", 1)
    prior = g.add(Prior("p", x))
    g.add(GaussianNode("noise", x, y, [[2.0]]))
    data = g.add(Data("d", y))
    counts = count_rule_calls(g)
    prior.push(Gaussian([1.0], [[1.0]]))
    data.push([0.5])
    # nothing listens to y.forward (the data node is a sink) or x.backward (the prior is one)
    assert counts["y.forward"] == 0 and counts["x.backward"] == 0
    late = []
    y.forward.subscribe(late.append)
    assert counts["y.forward"] == 1
    np.testing.assert_allclose(late[-1].cov, [[3.0]])


# ----------------------------------------------------------------------------- disposal
def test_dispose_stops_everything():
    g, (pa, pb, d1, d2), edges = build_tree()
    seen, completed = [], []
    for e in edges:
        e.marginal.subscribe(seen.append, on_completed=lambda: completed.append(1))
        e.forward.subscribe(seen.append)
    with g.batch():
        pa.push(Gaussian(np.zeros(2), np.eye(2)))
        pb.push(Gaussian(np.zeros(2), np.eye(2)))
        d1.push(np.ones(2))
        d2.push([0.0])
    n = len(seen)
    g.dispose()
    assert len(completed) == len(edges)
    with pytest.raises(GraphError, match="disposed"):
        pa.push(Gaussian(np.ones(2), np.eye(2)))
    with pytest.raises(GraphError, match="disposed"):
        g.edge("new", 1)
    edges[0].forward.on_next(Gaussian(np.ones(2), np.eye(2)))
    assert len(seen) == n
    late = []
    edges[0].marginal.subscribe(late.append, on_completed=lambda: late.append("done"))
    assert late == ["done"]
    g.dispose()  # idempotent


def test_large_wave_pauses_and_restores_the_garbage_collector():
    import gc

    from rxspike.engine.propagation import GC_PAUSE_TASKS

    for enabled in (True, False):
        g = FactorGraph()
        seen: list[bool] = []
        sources = []
        for i in range(GC_PAUSE_TASKS + 1):
            x = g.edge(f"x{i}", 1)
            sources.append(g.add(Prior(f"p{i}", x)))
            x.marginal.subscribe(lambda _q, seen=seen: seen.append(gc.isenabled()))
        (gc.enable if enabled else gc.disable)()
        try:
            with g.batch():
                for i, prior in enumerate(sources):
                    prior.push(Gaussian([float(i)], [[1.0]]))
            assert gc.isenabled() == enabled  # restored after the wave
        finally:
            gc.enable()
            g.dispose()
        assert len(seen) == len(sources) and not any(seen)  # paused during the wave


def test_a_raising_subscriber_does_not_freeze_the_graph():
    """An exception in a user's callback reaches the pusher after the wave has completed; the
    other streams are still updated in that wave and in later ones."""
    g = FactorGraph()
    x, y = g.edge("x", 1), g.edge("y", 1)
    prior = g.add(Prior("p", x))
    g.add(GaussianNode("n", x, y, [[1.0]]))
    g.add(Data("d", y))
    seen_x, calls = [], []

    def flaky(message):
        calls.append(message)
        if len(calls) == 1:
            raise RuntimeError("user callback failed")

    y.forward.subscribe(flaky)
    x.marginal.subscribe(seen_x.append)
    g.nodes["d"].push(1.0)
    with pytest.raises(RuntimeError, match="user callback failed"):
        prior.push(Gaussian(0.5, 1.0))
    assert len(seen_x) == 1  # the other marginal was still emitted in the failing wave
    prior.push(Gaussian(2.0, 1.0))
    assert len(seen_x) == 2 and len(calls) == 2
    # x's marginal: the prior N(2, 1) times the backward message N(1, 1) from y = 1
    assert seen_x[-1].mean[0] == pytest.approx(1.5)


def test_a_failing_push_inside_a_batch_still_propagates_the_others():
    g = FactorGraph()
    x, y = g.edge("x", 1), g.edge("y", 1)
    prior = g.add(Prior("p", x, Gaussian(0.0, 1.0)))
    g.add(GaussianNode("n", x, y, [[1.0]]))
    data = g.add(Data("d", y))
    means = []
    y.forward.subscribe(lambda m: means.append(m.mean[0]))
    assert means == [0.0]
    with pytest.raises(MessageError, match="'d'"):
        with g.batch():
            prior.push(Gaussian(10.0, 1.0))
            data.push(float("nan"))
    assert means == [0.0, 10.0]  # applied at the end of the failed batch, not later
    other = g.edge("z", 1)
    g.add(Prior("q", other, Gaussian(3.0, 1.0)))
    assert means == [0.0, 10.0]


def test_slice_template_stamps_copies_and_rejects_bad_stamps():
    scratch = FactorGraph()
    a, b = scratch.edge("a", 1), scratch.edge("b", 1)
    scratch.add(LinearGaussian("f", a, b, [[2.0]], [[0.5]]))
    template = SliceTemplate(scratch, [a])
    g = FactorGraph()
    x = g.edge("x", 1)
    g.add(Prior("p", x, Gaussian([1.0], [[1.0]])))
    (b1,), (f1,) = template.stamp(g, "1", [x])
    (b2,), (f2,) = template.stamp(g, "2", [b1])
    assert (b1.name, f1.name, f2.interfaces["in"].edge) == ("b1", "f1", b1)
    assert f2.A is f1.A is template.nodes[0].A  # the validated parameters are shared
    got = []
    b2.marginal.subscribe(got.append)  # x ~ N(1, 1) -> b1 ~ N(2, 4.5) -> b2 ~ N(4, 18.5)
    np.testing.assert_allclose([got[0].mean[0], got[0].cov[0, 0]], [4.0, 18.5], rtol=1e-12)
    with pytest.raises(GraphError, match="the head of edge 'x' is already attached to node 'f1'"):
        template.stamp(g, "3", [x])
    with pytest.raises(GraphError, match="edge 'z' belongs to another graph"):
        template.stamp(g, "3", [FactorGraph().edge("z", 1)])
    with pytest.raises(GraphError, match="edge 'w' has dimension 2, input 'a' needs 1"):
        template.stamp(g, "3", [g.edge("w", 2)])
    with pytest.raises(GraphError, match="node name 'f2' already used"):
        template.stamp(g, "2", [b2])
    with pytest.raises(GraphError, match="1 input edges needed, got 0"):
        template.stamp(g, "3", [])
    g.edge("b3", 1)
    with pytest.raises(GraphError, match="edge 'b3' already exists"):
        template.stamp(g, "3", [b2])
    assert "f3" not in g.nodes and b2.head is None  # a rejected stamp adds nothing
    g.dispose()
    with pytest.raises(GraphError, match="disposed"):
        template.stamp(g, "4", [b2])


def _slot_values(obj):
    """Every slot of an engine object, objects of the graph replaced by their names."""

    def name(value):
        if isinstance(value, (list, tuple)):
            return type(value).__name__, [name(item) for item in value]
        if isinstance(value, Node):
            return "node", value.name
        if isinstance(value, Gaussian):
            return "gaussian", repr(value)
        if isinstance(value, Stream):
            return "stream", value.name
        if hasattr(value, "dependents"):  # an interface
            return "interface", value.node.name if value.node else None, value.name
        if hasattr(value, "tail"):  # an edge
            return "edge", value.name
        if hasattr(value, "label"):  # a marginal
            return "task", value.label
        if hasattr(value, "__self__"):  # a bound method: of which object
            owner = value.__self__
            return "method", value.__func__.__qualname__, getattr(owner, "name", type(owner))
        if type(value).__module__.startswith("rxspike."):  # a user's observer, the propagator
            return type(value).__name__
        return value

    slots = [key for cls in type(obj).__mro__ for key in cls.__dict__.get("__slots__", ())]
    return {key: name(getattr(obj, key)) for key in slots}


def test_slice_template_stamps_what_graph_add_builds_under_every_policy():
    from rxspike.tracing import Tracer

    A, Q, R = [[0.9]], [[0.5]], [[0.3]]

    def slice_by_hand(g, t, x):
        s, x_next, o, y = (g.edge(f"{name}{t}", 1) for name in ("s", "x", "o", "y"))
        g.add(LinearGaussian(f"transition{t}", x, s, A, Q))
        g.add(Equality(f"equality{t}", [s], [x_next, o]))
        g.add(GaussianNode(f"observation{t}", o, y, R))
        return x_next, g.add(Data(f"data{t}", y)), s

    scratch = FactorGraph()
    x = scratch.edge("x_prev", 1)
    slice_by_hand(scratch, "", x)
    template = SliceTemplate(scratch, [x])

    def slice_stamped(g, t, x):
        (s, x_next, _, _), nodes = template.stamp(g, str(t), [x])
        return x_next, nodes[3], s

    for errors in ("terminate", "rollback"):
        for traced in (False, True):
            runs = []
            for make in (slice_by_hand, slice_stamped):
                g = FactorGraph(errors=errors)
                tracer = Tracer()
                if traced:
                    g.set_tracer(tracer)
                x = g.edge("x0", 1)
                g.add(Prior("prior", x, Gaussian([0.0], [[1.0]])))
                data, states = [], []
                for t in (1, 2, 3, 4):
                    if t == 3:  # stamps into a graph that ran a wave (and skipped messages)
                        x.forward.subscribe(lambda _: None)  # replayed to the new slice
                        with g.batch():
                            for node, y in zip(data, (1.0, -0.5), strict=True):
                                node.push(y)
                        assert g._propagator.skipped and x.forward.value is not None
                    x, node, s = make(g, t, x)
                    data.append(node)
                    states.append(s)
                slots = [
                    _slot_values(obj)
                    for edge in g.edges.values()
                    for obj in (edge, edge.forward, edge.backward)
                ]
                slots += [
                    _slot_values(iface)
                    for node in g.nodes.values()
                    for iface in node._interfaces.values()
                ]
                p = g._propagator
                slots.append((p.observed, p._pending, [t.label for b in p._buckets for t in b]))
                with g.batch():
                    for node, y in zip(data, (1.0, -0.5, 0.25, 2.0), strict=True):
                        node.push(y)
                got = []
                for edge in states:
                    edge.marginal.subscribe(got.append)
                records = len(tracer.sinks[0].records)
                runs.append((slots, [(m.mean[0], m.cov[0, 0]) for m in got], records))
            assert runs[0][0] == runs[1][0], (errors, traced)  # the same objects, slot by slot
            assert runs[0][1:] == runs[1][1:], (errors, traced)  # the same waves


def test_slice_template_copies_attributes_of_any_name_and_renews_mutable_ones():
    class Tagged(Node):
        def __init__(self, name, inp, out):
            super().__init__(name)
            setattr(self, "scale factor", 2.0)  # not an identifier
            setattr(self, "lambda", 1.0)  # a keyword
            self.seen = []  # mutable: one list per copy
            self.declare_interface("in", inp, HEAD)
            self.declare_interface("out", out, TAIL)
            self.declare_outbound("out", self._out)

        def _out(self, m):
            self.seen.append(m)
            shift = getattr(self, "lambda")
            return Gaussian(getattr(self, "scale factor") * m.mean + shift, m.cov)

    scratch = FactorGraph()
    a, b = scratch.edge("a", 1), scratch.edge("b", 1)
    scratch.add(Tagged("n", a, b))
    template = SliceTemplate(scratch, [a])
    g = FactorGraph()
    x = g.edge("x", 1)
    g.add(Prior("p", x, Gaussian([1.0], [[1.0]])))
    (b1,), (n1,) = template.stamp(g, "1", [x])
    (b2,), (n2,) = template.stamp(g, "2", [b1])
    got = []
    b2.marginal.subscribe(got.append)  # x ~ N(1, 1) -> b1 ~ N(2 + 1, 1) -> b2 ~ N(6 + 1, 1)
    assert (got[0].mean[0], got[0].cov[0, 0]) == (7.0, 1.0)
    assert n1.seen is not n2.seen and len(n1.seen) == len(n2.seen) == 1
    assert getattr(n2, "lambda") == 1.0 and template.nodes[0].seen == []


def test_slice_template_rejects_nodes_tied_to_their_wiring():
    class Scaled(Node):
        def __init__(self, name, inp, out, closure, keep_edge):
            super().__init__(name)
            self.scale = 2.0
            if keep_edge:
                self.target = out
            self.declare_interface("in", inp, HEAD)
            self.declare_interface("out", out, TAIL)
            self.declare_outbound("out", (lambda m: self._out(m)) if closure else self._out)

        def _out(self, m):
            return Gaussian(self.scale * m.mean, m.cov)

    cases = (((True, False), "closure over the node"), ((False, True), "attribute 'target'"))
    for flags, what in cases:
        scratch = FactorGraph()
        a, b = scratch.edge("a", 1), scratch.edge("b", 1)
        scratch.add(Scaled("n", a, b, *flags))
        with pytest.raises(GraphError, match=f"node 'n': .*{what}"):
            SliceTemplate(scratch, [a])
    scratch = FactorGraph()
    a, b = scratch.edge("a", 1), scratch.edge("b", 1)
    scratch.add(Scaled("n", a, b, False, False))
    g = FactorGraph()
    x = g.edge("x", 1)
    g.add(Prior("p", x, Gaussian([1.0], [[1.0]])))
    _, (copy,) = SliceTemplate(scratch, [a]).stamp(g, "1", [x])
    copy.scale = 3.0  # the copy's rule is its own method, reading its own attributes
    got = []
    copy.interfaces["out"].edge.marginal.subscribe(got.append)
    assert got[0].mean[0] == 3.0
