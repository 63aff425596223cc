"""The engine's core mechanics: the propagator's queue, streams' reactivex state, disposal that
frees a graph without the cyclic collector, readers of skipped messages, and the 2-D float
paths (lazy arrays, a LinearGaussian's parameter plan, Data's points, the free energy's
compiled predictive density) against the general numpy rules."""

from __future__ import annotations

import gc
import warnings

import numpy as np
import pytest

from rxspike import _kernels as K
from rxspike.engine import Data, Evidence, FactorGraph, GaussianNode, LinearGaussian, Prior, Stream
from rxspike.engine.latest import latest_value, watch
from rxspike.engine.nonlinear_node import Nonlinear
from rxspike.engine.propagation import PropagationWarning, Propagator
from rxspike.errors import GraphError, MessageError
from rxspike.gaussian import Gaussian
from rxspike.gaussian.slots import _load, _view
from rxspike.models.state_space import build_chain
from rxspike.rules import energy, linear_gaussian


# ----------------------------------------------------------------------------- propagator
class _Task:
    """A task that logs its runs and may schedule others when it runs."""

    def __init__(self, label: str, height: int, log: list[str]) -> None:
        self.label, self.height, self.log = label, height, log
        self.scheduled, self.wave, self.count = False, -1, 0
        self.then: list[_Task] = []
        self.propagator: Propagator | None = None

    def run(self) -> None:
        self.log.append(self.label)
        for task in self.then:
            self.propagator.schedule(task)  # type: ignore[union-attr]


def test_queue_runs_lowest_height_first_in_arrival_order_and_lets_a_loop_preempt():
    log: list[str] = []
    propagator = Propagator(10, lambda: None)
    tasks = {name: _Task(name, h, log) for name, h in [("a", 2), ("b", 0), ("c", 1), ("d", 1)]}
    low = _Task("low", 0, log)  # scheduled by c while height 1 runs (a loop): runs before d
    tasks["c"].then = [low, tasks["a"]]  # a is pending already: coalesced
    for task in [*tasks.values(), low]:
        task.propagator = propagator
    with propagator.batch():
        for name in ["a", "b", "c", "d"]:
            propagator.schedule(tasks[name])
        propagator.schedule(tasks["b"])  # already pending: no second run
    assert log == ["b", "c", "low", "d", "a"]
    # a task of a height beyond the queue (the queue grows)
    tall = _Task("tall", 5000, log)
    propagator.schedule(tall)
    propagator.drain()
    assert log[-1] == "tall"


# ----------------------------------------------------------------------------- streams
def test_stream_composes_with_reactivex_operators_and_replays_the_latest():
    import reactivex
    from reactivex import operators as ops

    a, b = Stream("a"), Stream("b")
    doubled: list[int] = []
    pairs: list[tuple[int, int]] = []
    sums: list[int] = []
    a.pipe(ops.map(lambda v: 2 * v)).subscribe(doubled.append)
    reactivex.combine_latest(a, b).subscribe(pairs.append)
    reactivex.merge(a, b).pipe(ops.scan(lambda acc, v: acc + v, 0)).subscribe(sums.append)
    a.on_next(1)
    b.on_next(10)
    a.on_next(2)
    assert doubled == [2, 4] and pairs == [(1, 10), (2, 10)] and sums == [1, 11, 13]
    late: list[int] = []
    subscription = a.subscribe(late.append)  # replay-latest
    assert late == [2]
    subscription.dispose()
    a.on_next(3)
    assert late == [2]
    errors: list[Exception] = []
    c = Stream("c")
    c.on_error(ValueError("x"))
    c.subscribe(late.append, on_error=errors.append)  # a terminated stream replays its error
    assert len(errors) == 1 and isinstance(errors[0], ValueError)


# ----------------------------------------------------------------------------- disposal
def _garbage_after_a_smoothed_chain(n: int) -> int:
    rng = np.random.default_rng(n)
    A, Q, C, R = np.eye(2), 0.1 * np.eye(2), np.eye(2), 0.5 * np.eye(2)
    prior = Gaussian(np.zeros(2), np.eye(2))
    chain = build_chain(A, Q, C, R, prior, n)
    with chain.graph.batch():
        for node in chain.data:
            node.push(rng.normal(size=2))
        marginals = [edge.marginal for edge in chain.states]
        for marginal in marginals:
            watch(marginal)
    assert all(m.value is not None for m in marginals)
    chain.graph.dispose()
    del chain, marginals
    return gc.collect()


@pytest.mark.slow
def test_disposal_frees_a_graph_without_the_cyclic_collector():
    gc.collect()
    enabled = gc.isenabled()
    gc.disable()
    try:
        _garbage_after_a_smoothed_chain(20)  # warm-up: imports, caches
        small, large = _garbage_after_a_smoothed_chain(20), _garbage_after_a_smoothed_chain(400)
    finally:
        if enabled:
            gc.enable()
    # what is left for the collector (the template's scratch graph) does not grow with the
    # chain: before disposal released the cycles, every slice left ~80 objects
    assert large < small + 50 and small < 200


def test_disposed_graph_forgets_its_parts_and_refuses_work():
    g = FactorGraph()
    x, y = g.edge("x", 1), g.edge("y", 1)
    prior = g.add(Prior("p", x, Gaussian([0.0], [[1.0]])))
    node = g.add(LinearGaussian("lg", x, y, [[2.0]], [[1.0]]))
    data = g.add(Data("d", y))
    data.push([1.0])
    completed: list[int] = []
    y.marginal.subscribe(lambda _m: None, on_completed=lambda: completed.append(1))
    g.dispose()
    assert completed == [1] and g.nodes == {} and g.edges == {}
    assert node.interfaces["in"].edge is x and node.name == "lg"  # still readable
    with pytest.raises(GraphError, match="disposed"):
        prior.push(Gaussian([1.0], [[1.0]]))
    with pytest.raises(GraphError, match="disposed"):
        data.push([2.0])
    with pytest.raises(MessageError, match="not finite"):  # bad data is still named
        data.push([np.nan])
    late: list[int] = []
    x.forward.subscribe(lambda _m: None, on_completed=lambda: late.append(1))
    assert late == [1]


# ----------------------------------------------------------------------------- skipped inputs
def test_a_new_reader_of_a_message_whose_input_was_skipped_gets_it_computed():
    g = FactorGraph()
    x0, x1, x2 = g.edge("x0", 1), g.edge("x1", 1), g.edge("x2", 1)
    g.add(Prior("p", x0, Gaussian([0.5], [[2.0]])))
    g.add(LinearGaussian("lg", x0, x1, [[2.0]], [[0.5]]))
    g.add(GaussianNode("noise", x1, x2, [[0.3]]))
    g.add(Evidence("e", x2, Gaussian([1.0], [[0.2]])))
    forward: list[Gaussian] = []
    x2.forward.subscribe(forward.append)  # the first wave: nobody reads the backward messages
    assert x1.backward.stale and g._propagator.skipped
    posterior: list[Gaussian] = []
    x0.marginal.subscribe(posterior.append)  # needs them: computed now, through the skip
    # closed form: x2 = 2 x0 + noise of variance 0.8, evidence N(1, 0.2) on x2
    precision = 1 / 2.0 + 4.0 / 1.0
    mean = (0.5 / 2.0 + 2.0 * 1.0 / 1.0) / precision
    np.testing.assert_allclose(posterior[-1].mean, [mean], rtol=1e-12)
    np.testing.assert_allclose(posterior[-1].cov, [[1 / precision]], rtol=1e-12)
    np.testing.assert_allclose(forward[-1].cov, [[4 * 2.0 + 0.8]], rtol=1e-12)


def test_a_terminated_stream_does_not_make_a_graph_loopy():
    g = FactorGraph()
    x, y = g.edge("x", 2), g.edge("y", 2)
    g.add(Prior("p", x, Gaussian(np.zeros(2), np.eye(2))))
    g.add(GaussianNode("n", x, y, np.eye(2)))
    errors: list[Exception] = []
    y.forward.subscribe(lambda _m: None, errors.append)
    y.forward.on_error(RuntimeError("stopped"))  # the stream terminated
    z = g.edge("z", 2)
    g.add(GaussianNode("m", y, z, np.eye(2)))  # reads the terminated stream
    z.forward.subscribe(lambda _m: None, errors.append)
    assert not g.is_loopy and len(errors) == 2


def test_latest_value_of_a_watched_stream():
    stream: Stream[int] = Stream("s")
    watch(stream)
    with pytest.raises(GraphError, match="the thing was not computed"):
        latest_value(stream, "the thing")
    stream.on_next(4)
    assert latest_value(stream, "the thing") == 4
    stream.on_error(RuntimeError("broken"))
    with pytest.raises(RuntimeError, match="broken"):
        latest_value(stream, "the thing")


# ----------------------------------------------------------------------------- kernel rules
def _random_spd(rng: np.random.Generator, d: int) -> tuple[np.ndarray, np.ndarray]:
    L = rng.normal(size=(d, d))
    return rng.normal(size=d), L @ L.T + 0.1 * np.eye(d)


def _in_slot(g: Gaussian) -> Gaussian:
    """``g`` as a message in a slot of a read-only arena (as a kernel makes them)."""
    arena = np.empty(K.slot_size(g.dim))
    _load(arena, 0, g)
    arena.setflags(write=False)
    return _view(arena, 0, g.dim)


@pytest.mark.parametrize("d", [1, 2, 3, 5])
def test_the_kernel_product_equals_the_closed_form_and_its_arrays_are_read_only(d):
    """A moment form times a canonical form, in the compiled rule: ``V' = (V^-1 + W)^-1``,
    ``m' = V' (V^-1 m + xi)`` (numpy's inverses as the oracle)."""
    rng = np.random.default_rng(3 + d)
    for _ in range(10):
        m, V = _random_spd(rng, d)
        xi, W = _random_spd(rng, d)
        product = Gaussian(m, V) * Gaussian.from_canonical(xi, W)
        assert product._arena is not None  # made by the kernel
        V_ref = np.linalg.inv(np.linalg.inv(V) + W)
        np.testing.assert_allclose(product.cov, V_ref, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(
            product.mean, V_ref @ (np.linalg.solve(V, m) + xi), rtol=1e-9, atol=1e-12
        )
        with pytest.raises(ValueError):
            product.cov[0, 0] = 1.0  # views of a read-only arena


@pytest.mark.parametrize("frozen", [True, False])
@pytest.mark.parametrize("d", [1, 2, 3, 4])
def test_the_linear_gaussian_kernel_gives_the_numpy_rules_messages(frozen, d):
    rng = np.random.default_rng(11 + d)
    k = max(1, d - 1)
    for _ in range(10):
        A = rng.normal(size=(k, d))
        b = rng.normal(size=k)
        _, Q = _random_spd(rng, k)
        if frozen:
            for array in (A, b, Q):
                array.setflags(write=False)
        packed = linear_gaussian._Kernel(A, b, Q)
        assert (packed.backward is not packed.forward) == frozen  # point factors: frozen only
        m, V = _random_spd(rng, d)
        message = Gaussian(m, V)
        forward = linear_gaussian.forward(message, A, b, Q, packed)
        assert forward._arena is not None
        np.testing.assert_allclose(forward.mean, A @ m + b, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(forward.cov, A @ V @ A.T + Q, rtol=1e-12, atol=1e-12)
        mo, Vo = _random_spd(rng, k)
        for out in (Gaussian.from_canonical(mo, Vo), Gaussian.point(mo)):
            backward = linear_gaussian.backward(out, A, b, Q, packed)
            expected = linear_gaussian.backward(out, A, b, Q)  # the numpy rules
            assert backward._arena is not None and expected._arena is None
            np.testing.assert_allclose(backward.precision, expected.precision, rtol=1e-9)
            np.testing.assert_allclose(backward.xi, expected.xi, rtol=1e-9, atol=1e-12)


def test_data_points_from_floats_equal_the_general_path():
    g = FactorGraph()
    y = g.edge("y", 2)
    data = g.add(Data("d", y))
    for value in (np.array([1.5, -2.0]), np.array([1, 2]), [0.25, 4.0], np.float32([1.0, 3.0])):
        data.push(value)
        message = data._message
        assert message.is_point
        np.testing.assert_array_equal(message.mean, np.asarray(value, dtype=float))
    for bad in (np.array([np.inf, 0.0]), np.array([np.nan, 1.0])):
        with pytest.raises(MessageError, match="not finite"):
            data.push(bad)


def test_compiled_predictive_density_equals_scipy_for_messages_in_slots():
    """Messages in the slots of a read-only arena (their arrays made on first use) reach the
    compiled predictive energy as any other message."""
    from scipy import stats

    rng = np.random.default_rng(5)
    for _ in range(30):
        m, V = _random_spd(rng, 2)
        source_xi, source_W = _random_spd(rng, 2)
        A, b, y = rng.normal(size=(2, 2)), rng.normal(size=2), rng.normal(size=2)
        _, Q = _random_spd(rng, 2)
        message = _in_slot(Gaussian(m, V))
        point = _in_slot(Gaussian.point(y))
        source = _in_slot(Gaussian.from_canonical(source_xi, source_W))
        constants = energy.predictive_constants(A, b, Q)
        fast = energy.predictive(message, point, constants, source)
        oracle = -stats.multivariate_normal(A @ m + b, A @ V @ A.T + Q).logpdf(y)
        assert fast == pytest.approx(oracle, rel=1e-9, abs=1e-9)
    improper = _in_slot(Gaussian.from_canonical([0.0, 0.0], [[-1.0, 0.0], [0.0, 1.0]],
                                                validate=False))
    assert energy.predictive(message, point, constants, improper) is None


def test_messages_in_slots_survive_copy_and_pickle():
    import copy
    import pickle

    moments = _in_slot(Gaussian([1.0, 2.0], [[1.0, 0.1], [0.1, 2.0]]))
    product = moments * Gaussian.from_canonical([0.5, 1.0], [[2.0, 0.0], [0.0, 1.0]])
    for message in (moments, product):
        clones = (pickle.loads(pickle.dumps(message)), copy.deepcopy(message), copy.copy(message))
        for clone in clones:
            np.testing.assert_array_equal(clone.mean, message.mean)
            np.testing.assert_array_equal(clone.precision, message.precision)


def test_a_warning_raised_as_an_error_leaves_the_queue_consistent():
    log: list[str] = []
    propagator = Propagator(2, lambda: None)
    loop = _Task("loop", 1, log)
    loop.then = [loop]  # reschedules itself: the budget of 2 runs per wave is reached
    loop.propagator = propagator
    with warnings.catch_warnings():
        warnings.simplefilter("error", PropagationWarning)
        with pytest.raises(PropagationWarning):
            propagator.schedule(loop)
            propagator.drain()
    assert log == ["loop", "loop"]
    loop.then = []
    propagator.schedule(loop)
    propagator.drain()  # the next wave runs it once, with a consistent queue
    assert log == ["loop", "loop", "loop"] and propagator._pending == 0


def test_a_node_wired_after_a_skip_gets_its_inputs_computed():
    # the nonlinear node's backward rule reads its own output's inbound message: attaching the
    # noise node replays x0's message, which is skipped downstream, then the next attach must
    # activate (the closed form: e3 = 3 x1, x1 ~ N(x0, 1), evidence N(2, 0.5) on e3)
    g = FactorGraph()
    x0 = g.edge("x0", 1)
    g.add(Prior("p", x0, Gaussian([0.0], [[1.0]])))
    x0.forward.subscribe(lambda _m: None)
    e2, e3 = g.edge("e2", 1), g.edge("e3", 1)
    g.add(Nonlinear("f", [e2], e3, lambda x: 3.0 * x))
    g.add(Evidence("e", e3, Gaussian([2.0], [[0.5]])))
    g.add(GaussianNode("n", x0, e2, [[1.0]]))
    posterior: list[Gaussian] = []
    x0.marginal.subscribe(posterior.append)
    # x0 ~ N(0, 1), 3 x0 + noise of variance 9 * 1 + 0.5 observed at 2
    precision = 1.0 + 9.0 / 9.5
    mean = (3.0 * 2.0 / 9.5) / precision
    np.testing.assert_allclose(posterior[-1].mean, [mean], rtol=1e-9)
    np.testing.assert_allclose(posterior[-1].cov, [[1 / precision]], rtol=1e-9)


def test_a_marginal_first_asked_for_after_disposal_completes_at_once():
    g = FactorGraph()
    x = g.edge("x", 1)
    g.add(Prior("p", x, Gaussian([0.0], [[1.0]])))
    g.dispose()
    completed: list[int] = []
    x.marginal.subscribe(lambda _m: None, on_completed=lambda: completed.append(1))
    assert completed == [1]


def test_the_engine_loads_neither_numba_nor_scipy():
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from rxspike import FactorGraph\n"
        "import rxspike.engine, rxspike.gaussian, rxspike.models.operators\n"
        "print(sorted(m for m in ('numba', 'scipy') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
