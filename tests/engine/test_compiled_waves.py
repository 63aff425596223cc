"""Compiled waves (rxspike.engine._plan) against the interpreted propagator and against a
rule-by-rule propagation, and the numba kernels against extended-precision oracles.

A graph's wave is compiled once it has been traced, so every test here runs several waves from
the same sources; the interpreted side is the same graph built again with its planner removed
(``graph._propagator.planner = None``: every wave interpreted). Agreement: norm-wise relative
1e-12 with an absolute floor of 1e-12, compared in the form the message was built in.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import mpmath
import numpy as np
import pytest

from rxspike import Data, Equality, FactorGraph, Gaussian, LinearGaussian, Prior
from rxspike import _kernels as K
from rxspike.engine import _plan as plan
from rxspike.errors import RuleError
from rxspike.gaussian.slots import _load, _view
from rxspike.models.state_space import FilterSlice
from tests.engine.test_random_graphs import _close, _gaussian, _observe, _reference, _spd, _Tree

pytestmark = pytest.mark.skipif(not plan.ENABLED[0], reason="compiled waves need numba")


def _push_all(tree: _Tree) -> None:
    """New messages for every source (the same pushed set each wave: the wave compiles)."""
    with tree.graph.batch():
        for node in tree.sources:
            if isinstance(node, Data):
                node.push(tree._observation(node.interfaces["in"].edge.dim))
            elif node.message is not None and node.message.is_point:
                node.push(Gaussian.point(tree.rng.standard_normal(node.message.dim)))
            else:
                node.push(_gaussian(tree.rng, node.message.dim))


@contextlib.contextmanager
def _numpy_rules() -> Iterator[None]:
    """Run the numpy rules (no kernel, interpreted waves): the independent side of a test."""
    K.ENABLED[0] = False
    try:
        yield
    finally:
        K.ENABLED[0] = True


def _replays(graph: FactorGraph) -> list[Any]:
    planner = graph._propagator.planner
    return [p for p in planner.programs.values() if isinstance(p, plan.Program)]


@pytest.mark.parametrize("seed", range(24))
def test_compiled_waves_equal_interpreted_ones_and_the_rules_on_random_trees(seed):
    trees = []
    for compiled in (True, False):
        tree = _Tree(seed, size=6 + seed % 10)
        tree.graph.suppress = False
        if not compiled:
            tree.graph._propagator.planner = None
        trees.append((tree, _observe(tree.graph)))
        tree.observe()
    (fast, fast_seen), (_, slow_seen) = trees
    for _ in range(4):
        _push_all(fast)
        with _numpy_rules():  # the interpreted tree and the rule-by-rule one: numpy rules
            _push_all(trees[1][0])
            messages = _reference(fast.graph)
        for key, values in slow_seen.items():
            got = fast_seen[key]
            assert len(got) == len(values), key  # the same emissions, once per wave
            _close(got[-1], values[-1], f"{key} vs interpreted")
            if key[1] != "marginal":
                _close(got[-1], messages[key], f"{key} vs rule by rule")
    assert _replays(fast.graph), "no wave of the tree was compiled"


def _random_system(d: int, seed: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng([seed, d])
    A = np.linalg.qr(rng.standard_normal((d, d)))[0] * 0.97
    k = max(1, d // 2)
    C = rng.standard_normal((k, d))
    return A, _spd(rng, d, 0.1), C, _spd(rng, k, 0.5)


@pytest.mark.parametrize("d", range(1, 9))
def test_a_compiled_filter_equals_the_interpreted_one_with_missing_data_and_point_masses(d):
    A, Q, C, R = _random_system(d, 3)
    rng = np.random.default_rng(d)
    prior = Gaussian(np.zeros(d), 10 * np.eye(d))
    fast, slow = FilterSlice(A, Q, C, R, prior), FilterSlice(A, Q, C, R, prior)
    slow.graph._propagator.planner = None
    for t in range(40):
        y = None if t % 7 == 3 else rng.standard_normal(C.shape[0])
        if t == 20:  # a known state (a point mass) pushed into the prior
            point = Gaussian.point(rng.standard_normal(d))
            fast.posterior = slow.posterior = point
        with _numpy_rules():
            expected = slow.step(y)
        _close(fast.step(y), expected, f"step {t}")
    assert _replays(fast.graph)


def test_a_posterior_sent_undecoded_reads_copies_and_pickles_as_the_interpreted_one():
    """The filter's posterior, which a compiled wave sends with its flags undecoded (its
    observer only keeps it), reads, copies, pickles and compares as the interpreted filter's
    posterior, to 1e-12, however it is first touched."""
    import copy
    import pickle

    d = 3
    A, Q, C, R = _random_system(d, 12)
    prior = Gaussian(np.zeros(d), 10 * np.eye(d))
    fast, slow = FilterSlice(A, Q, C, R, prior), FilterSlice(A, Q, C, R, prior)
    slow.graph._propagator.planner = None
    rng = np.random.default_rng(5)
    firsts = [
        lambda q: q.mean,
        lambda q: copy.deepcopy(q),
        lambda q: pickle.loads(pickle.dumps(q)),
        lambda q: repr(q),
        lambda q: q.precision,
        lambda q: q.is_point,
    ]
    for k, first in enumerate(firsts):
        y = rng.standard_normal(C.shape[0])
        q, want = fast.step(y), slow.step(y)
        assert type(q).__name__ == "_Unread"  # (the case under test)
        first(q)
        assert type(q) is Gaussian
        for got in (q, copy.deepcopy(q), pickle.loads(pickle.dumps(q))):
            _close(got, want, f"first touch {k}")
            np.testing.assert_allclose(got.cov, want.cov, rtol=1e-12, atol=1e-12)


def test_a_wave_the_kernels_cannot_run_is_interpreted_from_the_unchanged_state():
    """A degenerate prior (singular covariance) makes the marginal's kernel defer; the wave
    runs interpreted and the next regular wave runs compiled again."""
    d = 3
    A, Q, C, R = _random_system(d, 5)
    fast, slow = FilterSlice(A, 0 * Q, C, R, Gaussian(np.zeros(d), np.eye(d))), None
    slow = FilterSlice(A, 0 * Q, C, R, Gaussian(np.zeros(d), np.eye(d)))
    slow.graph._propagator.planner = None
    rng = np.random.default_rng(0)
    for t in range(12):
        y = rng.standard_normal(C.shape[0])
        if t == 6:
            degenerate = Gaussian(np.ones(d), np.diag([1.0, 1.0, 0.0]))  # singular: no kernel
            fast.posterior = slow.posterior = degenerate
        with _numpy_rules():
            expected = slow.step(y)
        _close(fast.step(y), expected, f"step {t}")
    assert _replays(fast.graph)


def test_a_failing_rule_in_a_compiled_graph_names_its_node():
    """Q = 0 and a point-mass prior: the observation's backward message is fine, but the
    transition then sends a point mass, and a second data node behind a Linear-free path is not
    needed: the failure is the interpreted one (a product of two different point masses)."""
    g = FactorGraph(suppress=False)
    x, y = g.edge("x", 2), g.edge("y", 2)
    prior = g.add(Prior("prior", x, Gaussian(np.zeros(2), np.eye(2))))
    g.add(LinearGaussian("obs", x, y, np.eye(2), np.zeros((2, 2))))
    data = g.add(Data("data", y))
    got: list[Any] = []
    errors: list[Exception] = []
    g.edges["x"].marginal.subscribe(got.append, errors.append)
    for t in range(4):
        with g.batch():
            prior.push(Gaussian(np.full(2, float(t)), np.eye(2)))
            data.push(np.full(2, float(t)))
    assert not errors and len(got) == 4
    with g.batch():
        prior.push(Gaussian.point(np.zeros(2)))
        data.push(np.ones(2))
    assert len(errors) == 1 and isinstance(errors[0], RuleError)
    assert "marginal of edge 'x'" in str(errors[0])


def test_a_new_observer_invalidates_the_compiled_wave_and_gets_every_later_message():
    d = 3
    A, Q, C, R = _random_system(d, 7)
    prior = Gaussian(np.zeros(d), np.eye(d))
    fast, slow = FilterSlice(A, Q, C, R, prior), FilterSlice(A, Q, C, R, prior)
    slow.graph._propagator.planner = None
    rng = np.random.default_rng(1)
    late: dict[str, list[Gaussian]] = {"fast": [], "slow": []}
    for t in range(10):
        y = rng.standard_normal(C.shape[0])
        if t == 5:  # the backward message into x_prev was skipped (nobody read it) until now
            for name, filt in (("fast", fast), ("slow", slow)):
                filt.graph.edges["x_prev"].backward.subscribe(late[name].append)
        _close(fast.step(y), slow.step(y), f"step {t}")
    assert len(late["fast"]) == len(late["slow"]) == 6  # its value at the subscription, then 5
    for a, b in zip(late["fast"], late["slow"], strict=True):
        _close(a, b, "x_prev.backward")


def test_an_observer_that_raises_during_a_compiled_wave_gets_the_wave_completed_first():
    d = 2
    A, Q, C, R = _random_system(d, 9)
    filt = FilterSlice(A, Q, C, R, Gaussian(np.zeros(d), np.eye(d)))
    seen: list[Gaussian] = []

    def fragile(message: Gaussian) -> None:
        seen.append(message)
        if len(seen) == 6:
            raise RuntimeError("observer failed")

    filt.graph.edges["y"].backward.subscribe(fragile)
    rng = np.random.default_rng(2)
    for _ in range(5):
        filt.step(rng.standard_normal(C.shape[0]))
    assert _replays(filt.graph)
    y = rng.standard_normal(C.shape[0])
    with pytest.raises(RuntimeError, match="observer failed"):
        filt.step(y)
    marginal = filt.graph.edges["x"].marginal.value  # the wave completed: the marginal settled
    expected = filt.graph.edges["x"].forward.value * filt.graph.edges["x"].backward.value
    _close(marginal, expected, "marginal after a failing observer")


def test_the_free_energy_after_a_compiled_wave_equals_the_interpreted_one_and_raises_last():
    """The free energy runs after a compiled wave (its last phase alone): the same values as
    the interpreted filter's, and a subscriber's exception reaches the step after the wave and
    the free energy completed; the next steps go on."""
    d = 3
    A, Q, C, R = _random_system(d, 4)
    prior = Gaussian(np.zeros(d), 10 * np.eye(d))
    fast, slow = FilterSlice(A, Q, C, R, prior), FilterSlice(A, Q, C, R, prior)
    slow.graph._propagator.planner = None
    got: list[float] = []
    want: list[float] = []

    def fragile(value: float) -> None:
        got.append(value)
        if len(got) == 6:
            raise RuntimeError("subscriber failed")

    fast.graph.free_energy.subscribe(fragile)
    slow.graph.free_energy.subscribe(want.append)
    rng = np.random.default_rng(8)
    for t in range(12):
        y = None if t == 9 else rng.standard_normal(C.shape[0])
        if t == 5:
            with pytest.raises(RuntimeError, match="subscriber failed"):
                fast.step(y)
            fast.posterior = fast.graph.edges["x"].marginal.value  # the wave completed
        else:
            fast.step(y)
        slow.step(y)
    assert _replays(fast.graph)
    assert len(got) == len(want) == 12
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    assert got[9] == 0.0  # missing: -log of a density's integral


def test_a_push_from_a_callback_during_a_compiled_wave_starts_the_next_wave():
    """A marginal's subscriber that pushes an observation while a compiled wave emits gets it
    propagated after the wave, as in the interpreted graph, and the source takes later pushes
    (the compiled wave dequeues its own tasks only); the free energy of each wave is the
    interpreted one's."""
    d = 2
    A, Q, C, R = _random_system(d, 9)
    prior = Gaussian(np.zeros(d), 10 * np.eye(d))
    fast, slow = FilterSlice(A, Q, C, R, prior), FilterSlice(A, Q, C, R, prior)
    slow.graph._propagator.planner = None
    energies: dict[str, list[float]] = {"fast": [], "slow": []}
    for name, filt in (("fast", fast), ("slow", slow)):
        filt.graph.free_energy.subscribe(energies[name].append)
        pushed: list[bool] = []

        def push_once(_q: Gaussian, filt: FilterSlice = filt, pushed: list[bool] = pushed) -> None:
            if filt.graph._propagator.wave == 4 and not pushed:
                pushed.append(True)
                filt.data_node.push(np.full(C.shape[0], 100.0))

        filt.state.marginal.subscribe(push_once)
    rng = np.random.default_rng(2)
    for _ in range(6):
        y = rng.standard_normal(C.shape[0])
        _close(fast.step(y), slow.step(y), "step")
    assert fast.graph._propagator.wave == slow.graph._propagator.wave
    np.testing.assert_allclose(energies["fast"], energies["slow"], rtol=1e-12, atol=1e-12)
    assert not fast.data_node._outbounds["in"].scheduled


def _log_evidence_terms(A, Q, C, R, prior: Gaussian, ys: list[Any]) -> list[float]:
    """``-log p(y_t | y_1:t-1)`` per step from a textbook numpy Kalman filter (0 if missing)."""
    m, V = prior.mean, prior.cov
    terms = []
    for y in ys:
        m, V = A @ m, A @ V @ A.T + Q
        if y is None:
            terms.append(0.0)
            continue
        S = C @ V @ C.T + R
        r = y - C @ m
        terms.append(0.5 * (r @ np.linalg.solve(S, r) + np.linalg.slogdet(2 * np.pi * S)[1]))
        K_gain = np.linalg.solve(S, C @ V).T
        m, V = m + K_gain @ r, V - K_gain @ S @ K_gain.T
    return terms


@pytest.mark.parametrize("d", [1, 2, 3, 5, 8])
def test_a_compiled_wave_computes_the_filters_free_energy_as_the_kalman_evidence(d, monkeypatch):
    """The compiled wave of a filter slice computes its free energy in the program (one term
    per chain, no interpreted free-energy task runs): each step's value is ``-log p(y_t |
    y_1:t-1)`` of a numpy Kalman filter; a missing observation, and an observed breakdown,
    leave it to the interpreted free energy, with the same values."""
    from rxspike.engine.free_energy import FreeEnergy

    interpreted: list[int] = []  # the steps in which the interpreted free energy ran
    now = [-1]
    run = FreeEnergy.run
    monkeypatch.setattr(FreeEnergy, "run", lambda self: (interpreted.append(now[0]), run(self))[1])
    A, Q, C, R = _random_system(d, 6)
    prior = Gaussian(np.zeros(d), 10 * np.eye(d))
    rng = np.random.default_rng(d)
    ys = [None if t == 7 else rng.standard_normal(C.shape[0]) for t in range(14)]
    filt = FilterSlice(A, Q, C, R, prior)
    got: list[float] = []
    filt.graph.free_energy.subscribe(got.append)
    terms: list[Any] = []
    for t, y in enumerate(ys):
        now[0] = t
        if t == 10:  # the breakdown observed from here on: the interpreted sum
            filt.graph.free_energy_terms.subscribe(terms.append)  # (computed now: step 9's)
            replay = got.pop()
            assert replay == pytest.approx(got[-1], rel=1e-12) and terms.pop().total == replay
        filt.step(y)
    assert sorted(set(interpreted)) == [-1, 7, 10, 11, 12, 13]  # (-1: on subscription)
    want = _log_evidence_terms(A, Q, C, R, prior, ys)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)
    assert [t.total for t in terms] == got[10:]  # (one value, two streams)


# ---------------------------------------------------------------------- kernels vs mpmath
mpmath.mp.dps = 50


def _mp(a: np.ndarray) -> Any:
    return mpmath.matrix(a.tolist())


def _np(a: Any) -> np.ndarray:
    return np.array(a.tolist(), dtype=float)


def _slot(arena: np.ndarray, base: int, g: Gaussian) -> None:
    _load(arena, base, g)


def _rel(x: np.ndarray, y: np.ndarray) -> float:
    return float(np.linalg.norm(x - y) / max(np.linalg.norm(y), 1.0))


@pytest.mark.parametrize("d", range(1, 9))
def test_the_pd_inverse_kernel_equals_the_extended_precision_inverse(d):
    rng = np.random.default_rng(d)
    S = _spd(rng, d, 2.0)
    D = np.diag(10.0 ** rng.uniform(-3, 3, d))  # variances spanning 12 orders of magnitude
    V = D @ S @ D
    out = np.empty((d, d))
    assert K._pd_inverse(V, out) == 1
    inv = _mp(V) ** -1
    # scaled (entry-wise) error: the kernel inverts the diagonally scaled matrix
    scale = np.sqrt(np.outer(np.diag(_np(inv)), np.diag(_np(inv))))
    assert np.abs((out - _np(inv)) / scale).max() < 1e-13 * np.linalg.cond(S)
    singular = np.outer(np.ones(d), np.ones(d))
    assert d == 1 or K._pd_inverse(singular, out) == 0


@pytest.mark.parametrize("d", range(1, 9))
def test_a_slot_messages_other_form_is_made_by_the_kernel_as_in_extended_precision(d):
    """A message in a slot that holds one form makes the other in a new slot of both forms
    (``V = W^-1``, ``m = V xi`` and back), equal to 50-digit mpmath; a partly flat canonical
    form has no moments, as numpy decides."""
    rng = np.random.default_rng(40 + d)
    D = np.diag(10.0 ** rng.uniform(-3, 3, d))
    W, xi = D @ _spd(rng, d, 2.0) @ D, rng.standard_normal(d)
    for g, made in ((Gaussian.from_canonical(xi, W), "moments"), (Gaussian(xi, W), "canonical")):
        arena = np.empty(K.slot_size(d))
        _load(arena, 0, g)
        arena.setflags(write=False)
        view = _view(arena, 0, d)
        if made == "moments":
            got_vec, got_mat, want_mat = view.mean, view.cov, _mp(W) ** -1
            want_vec = want_mat * _mp(xi.reshape(d, 1))
        else:
            got_vec, got_mat, want_mat = view.xi, view.precision, _mp(W) ** -1
            want_vec = want_mat * _mp(xi.reshape(d, 1))
        assert view._arena is not arena and view._arena[1] == view._arena[2] == 1.0
        scale = np.sqrt(np.outer(np.diag(_np(want_mat)), np.diag(_np(want_mat))))
        cond = np.linalg.cond(W / np.sqrt(np.outer(np.diag(W), np.diag(W))))
        assert np.abs((got_mat - _np(want_mat)) / scale).max() < 1e-13 * cond
        assert _rel(got_vec, _np(want_vec).ravel()) < 1e-12 * cond
    flat = np.diag(np.r_[np.ones(d - 1), 0.0])
    arena = np.empty(K.slot_size(d))
    _load(arena, 0, Gaussian.from_canonical(np.zeros(d), flat))
    arena.setflags(write=False)
    assert _view(arena, 0, d).has_moments is False


@pytest.mark.parametrize("d", range(1, 9))
def test_the_product_kernel_equals_the_extended_precision_product(d):
    """A moment form times a canonical form (the square-root update where it is chosen, else
    natural parameters): ``V' = (V^-1 + W)^-1``, ``m' = V' (V^-1 m + xi)``."""
    rng = np.random.default_rng(10 + d)
    for weak in (True, False):
        V = _spd(rng, d, 1.0)
        scale = 1e-3 if weak else 3.0
        W = _spd(rng, d, scale)
        m, xi = rng.standard_normal(d), rng.standard_normal(d)
        a = Gaussian(m, V)
        b = Gaussian.from_canonical(xi, W)
        size = K.slot_size(d)
        arena = np.zeros(3 * size)
        _slot(arena, 0, a)
        _slot(arena, size, b)
        assert K._product(arena, 2 * size, 0, size, d)
        got = _view(arena, 2 * size, d)
        Vi = _mp(V) ** -1
        Vn = (Vi + _mp(W)) ** -1
        mn = Vn * (Vi * _mp(m.reshape(d, 1)) + _mp(xi.reshape(d, 1)))
        assert _rel(got.cov, _np(Vn)) < 1e-12
        assert _rel(got.mean, _np(mn).ravel()) < 1e-12


@pytest.mark.parametrize("d", range(1, 9))
def test_the_convolution_kernels_equal_the_extended_precision_convolution(d):
    """Moment form ``N(m, V + S)``; canonical form ``W' = (W^-1 + S)^-1``,
    ``xi' = W' W^-1 xi``; the linear forward ``N(A m + b, A V A^T + Q)``."""
    rng = np.random.default_rng(20 + d)
    S, W, V = _spd(rng, d, 0.5), _spd(rng, d, 2.0), _spd(rng, d, 1.0)
    xi, m, b = rng.standard_normal(d), rng.standard_normal(d), rng.standard_normal(d)
    size = K.slot_size(d)
    arena = np.zeros(2 * size)
    _slot(arena, 0, Gaussian.from_canonical(xi, W))
    assert K._convolve(arena, size, 0, d, S)
    got = _view(arena, size, d)
    Wn = ((_mp(W) ** -1) + _mp(S)) ** -1
    assert _rel(got.precision, _np(Wn)) < 1e-12
    assert _rel(got.xi, _np(Wn * (_mp(W) ** -1) * _mp(xi.reshape(d, 1))).ravel()) < 1e-12
    A = rng.standard_normal((d, d))
    params = np.concatenate([A.ravel(), b, S.ravel()])
    _slot(arena, 0, Gaussian(m, V))
    assert K._linear_forward(arena, size, 0, d, d, params, 0, K.HAS_B | K.HAS_Q)
    got = _view(arena, size, d)
    mA = _mp(A)
    assert _rel(got.cov, _np(mA * _mp(V) * mA.T + _mp(S))) < 1e-12
    assert _rel(got.mean, _np(mA * _mp(m.reshape(d, 1)) + _mp(b.reshape(d, 1))).ravel()) < 1e-12


def test_a_compiled_product_of_two_moment_forms_keeps_a_badly_scaled_mean():
    # the equality node's output is the product of two moment forms, one with standard
    # deviations 2.4e-3 and 0.63: natural parameters alone lose their ratio in the mean
    Va = np.array([[537.37793213, -10.81070345], [-10.81070345, 746.86306328]])
    Vb = np.array([[5.74931857e-06, -1.09686243e-03], [-1.09686243e-03, 3.96484053e-01]])
    ma, mb = np.array([3.1, -7.2]), np.array([9.887, -1.6726])
    with mpmath.workdps(40):
        M = mpmath.matrix
        ref = M(ma.tolist()) + M(Va.tolist()) * (M(Va.tolist()) + M(Vb.tolist())) ** -1 * (
            M(mb.tolist()) - M(ma.tolist()))
        want = np.array([float(v) for v in ref])
    means = []
    for compiled in (True, False):
        g = FactorGraph()
        a, b, out = g.edge("a", 2), g.edge("b", 2), g.edge("out", 2)
        pa, pb = g.add(Prior("pa", a)), g.add(Prior("pb", b))
        g.add(Equality("eq", [a, b], [out]))
        g.suppress = False  # (a graph that suppresses unchanged emissions stays interpreted)
        if not compiled:
            g._propagator.planner = None
        seen: list[Gaussian] = []
        out.forward.subscribe(seen.append)
        for _ in range(3):  # new messages from the same sources: the later waves compile
            with g.batch():
                pa.push(Gaussian(ma, Va))
                pb.push(Gaussian(mb, Vb))
        means.append(seen[-1].mean)
        if compiled:
            assert _replays(g), "the wave was not compiled"
    scale = np.abs(want) + np.sqrt(np.diag(seen[-1].cov))
    for got in means:
        assert (np.abs(got - want) / scale).max() <= 1e-15


def test_a_compiled_sum_of_a_partly_flat_and_a_canonical_message_equals_the_numpy_rule():
    """``out = in1 + in2`` with a partly flat ``in1`` (no moments) and a canonical ``in2`` whose
    moments the kernel makes itself: the shift by ``in2``'s mean uses those moments."""
    from rxspike.engine import Addition

    def build() -> tuple[FactorGraph, Prior, Prior, list[Gaussian]]:
        g = FactorGraph(suppress=False)
        a, b, c = g.edge("a", 2), g.edge("b", 2), g.edge("c", 2)
        pa, pb = g.add(Prior("pa", a)), g.add(Prior("pb", b))
        g.add(Addition("sum", a, b, c))
        seen: list[Gaussian] = []
        c.forward.subscribe(seen.append)
        return g, pa, pb, seen

    fast, slow = build(), build()
    for scale in (1.0, 2.0, 3.0, 4.0):
        for (g, pa, pb, _), numpy_rules in ((fast, False), (slow, True)):
            partly_flat = Gaussian.from_canonical([scale, 0.0], np.diag([1.0, 0.0]))
            canonical = Gaussian.from_canonical([2.0, 3.0 * scale], [[2.0, 0.5], [0.5, 1.0]])
            with _numpy_rules() if numpy_rules else contextlib.nullcontext():
                with g.batch():
                    pa.push(partly_flat)
                    pb.push(canonical)
        _close(fast[3][-1], slow[3][-1], f"scale {scale}")
    assert _replays(fast[0])
