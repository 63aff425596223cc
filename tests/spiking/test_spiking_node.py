"""The spiking transition node in a reactive graph, against the same graph with the analytic g."""

from __future__ import annotations

import numpy as np
import pytest

from rxspike.approx import batched
from rxspike.engine import Evidence, FactorGraph, GaussianNode, Prior
from rxspike.engine.nonlinear_node import Nonlinear
from rxspike.gaussian import Gaussian
from rxspike.mountain_car import build_mountain_car
from rxspike.mountain_car.physics import transition
from rxspike.rules import nonlinear
from rxspike.spiking import spiking_node
from rxspike.tracing import Tracer


def _graph(make_node):
    g = FactorGraph()
    s0, u, sf, s1 = g.edge("s0", 2), g.edge("u", 1), g.edge("s1.f", 2), g.edge("s1", 2)
    prior = g.add(Prior("s0.prior", s0, Gaussian([-0.6, 0.02], 1e-4 * np.eye(2))))
    g.add(Prior("u.prior", u, Gaussian([0.0], [[1e12]])))
    node = g.add(make_node(s0, u, sf))
    g.add(GaussianNode("s1.noise", sf, s1, 1e-4 * np.eye(2)))
    goal = g.add(Evidence("s1.goal", s1, Gaussian([-0.5, 0.06], 1e-3 * np.eye(2))))
    seen = {}
    s1.forward.subscribe(lambda m: seen.__setitem__("fwd", m))
    s0.marginal.subscribe(lambda m: seen.__setitem__("s0", m))
    u.marginal.subscribe(lambda m: seen.__setitem__("u", m))
    return g, node, prior, goal, seen


@pytest.fixture(scope="module")
def function():
    return build_mountain_car(seed=0)


def test_spiking_node_messages_agree_with_the_analytic_node(function):
    _, node, _, _, spk = _graph(lambda s, u, o: spiking_node("g", [s, u], o, function))
    _, _, _, _, ref = _graph(lambda s, u, o: Nonlinear("g", [s, u], o, batched(transition)))
    assert node.evaluations == 1  # forward and both backward messages from one batch
    # forward: the spiking g is within ~0.15% of the force spans of the analytic g
    np.testing.assert_allclose(spk["fwd"].mean, ref["fwd"].mean, atol=2e-3)
    np.testing.assert_allclose(spk["fwd"].cov, ref["fwd"].cov, rtol=0.05, atol=1e-6)
    # backward: the control posterior sees the same pull towards the goal
    assert np.sign(spk["u"].mean[0]) == np.sign(ref["u"].mean[0])
    assert spk["u"].mean[0] == pytest.approx(ref["u"].mean[0], rel=0.1)
    np.testing.assert_allclose(spk["s0"].mean, ref["s0"].mean, atol=1e-3)


def test_spiking_node_runs_the_simulator_once_per_input_change(function):
    g, node, prior, goal, _ = _graph(lambda s, u, o: spiking_node("g", [s, u], o, function))
    with Tracer() as tracer:
        g.set_tracer(tracer)  # the spiking node subscribes the tracer to its spikes
        goal.push(Gaussian([-0.4, 0.07], 1e-3 * np.eye(2)))  # only the backward side changes
        assert node.evaluations == 1 and not tracer.memory.spike_batches
        prior.push(Gaussian([-0.7, 0.0], 1e-4 * np.eye(2)))  # a new input: one new batch
        assert node.evaluations == 2
    batches = tracer.memory.spike_batches
    assert {b.evaluation for b in batches} == {batches[0].evaluation}
    assert sorted({b.batch for b in batches}) == list(range(7))  # all 7 sigma points, one call
    assert sum(len(b) for b in batches) > 1000


def test_spikes_stream_carries_every_spike_of_an_evaluation(function):
    _, node, prior, _, _ = _graph(lambda s, u, o: spiking_node("g", [s, u], o, function))
    got = []
    sub = node.spikes.subscribe(got.append)
    prior.push(Gaussian([-0.55, 0.01], 1e-4 * np.eye(2)))
    sub.dispose()
    assert node.evaluations == 2 and got
    assert len({b.evaluation for b in got}) == 1
    assert all(len(b) > 0 and b.node == "g" for b in got)  # only populations that fired
    # oracle: the same points through the (deterministic) function, evaluated afresh
    means = [np.array([-0.55, 0.01]), np.array([0.0])]
    covs = [1e-4 * np.eye(2), np.array([[1e12]])]
    points = node.method.statistics(function, means, covs).points
    ev = function.evaluate(points)
    assert {b.population for b in got} == {p.population for p in ev.spikes}
    assert "output" in {b.population for b in got}  # the P -> Q form: Q's spikes too
    assert sum(len(b) for b in got) == ev.events
    for pop in ev.spikes:
        mine = [b for b in got if b.population == pop.population]
        for b in mine:
            n = pop.trains.n_neurons
            want = np.concatenate([pop.trains.neuron(b.point, i) for i in range(n)])
            np.testing.assert_array_equal(b.times, want)
    # after dispose nothing more arrives
    prior.push(Gaussian([-0.5, 0.0], 1e-4 * np.eye(2)))
    assert {b.evaluation for b in got} == {got[0].evaluation}


def test_clipped_inputs_are_counted_per_population(function):
    _, node, prior, _, _ = _graph(lambda s, u, o: spiking_node("g", [s, u], o, function))
    # u ~ N(0, 1e12): the two control sigma points (+-1.7e6) are clipped to the engine's [-3, 3]
    assert node.last_clipped == {"gravity[0]": 0, "gravity[1]": 0, "friction[0]": 0,
                                 "engine[0]": 2}
    prior.push(Gaussian([-2.5, 0.01], 1e-4 * np.eye(2)))  # all x sigma points beyond [-2, 0]
    assert node.last_clipped["gravity[1]"] == 7 and node.last_clipped["engine[0]"] == 2
    assert node.clipped["engine[0]"] == 4 and node.clipped["gravity[1]"] == 7


def test_spiking_forward_operator_matches_the_analytic_g(function):
    import reactivex

    from rxspike.approx import Unscented
    from rxspike.errors import MessageError
    from rxspike.spiking import spiking_forward

    inputs = [
        (Gaussian([-0.6, 0.02], 1e-4 * np.eye(2)), Gaussian([0.0], [[1e12]])),
        (Gaussian([-0.9, -0.01], 1e-5 * np.eye(2)), Gaussian([1.0], [[0.5]])),
        (Gaussian([0.3, 0.03], 1e-4 * np.eye(2)), Gaussian([-2.0], [[1.0]])),
    ]
    got, errors = [], []
    reactivex.from_iterable(inputs).pipe(spiking_forward(function)).subscribe(
        got.append, errors.append
    )
    assert not errors and len(got) == len(inputs)
    ut = Unscented()
    for (s, u), q in zip(inputs, got, strict=True):
        ref = nonlinear.forward(nonlinear.statistics(ut, batched(transition), (s, u)))
        # the direct form's tolerances against the analytic g (see the node test above)
        np.testing.assert_allclose(q.mean, ref.mean, atol=2e-3)
        np.testing.assert_allclose(q.cov, ref.cov, rtol=0.05, atol=1e-6)
    # a malformed item ends the stream through on_error, naming the function
    reactivex.of((Gaussian([0.0], [[1.0]]),)).pipe(spiking_forward(function)).subscribe(
        got.append, errors.append
    )
    assert len(errors) == 1 and isinstance(errors[0], MessageError)
    assert "mountain car g" in str(errors[0])


def test_clip_counts_reach_the_trace(function, tmp_path):
    from rxspike.tracing import ClipRecord, JsonlSink, summarize

    path = tmp_path / "run.jsonl"
    g, _, prior, _, _ = _graph(lambda s, u, o: spiking_node("g", [s, u], o, function))
    with Tracer(JsonlSink(path)) as tracer:
        memory = Tracer()
        g.set_tracer(tracer)
        prior.push(Gaussian([-2.5, 0.01], 1e-4 * np.eye(2)))  # x beyond [-2, 0]: all 7 clipped
        g.set_tracer(memory)
        prior.push(Gaussian([-0.5, 0.01], 1e-4 * np.eye(2)))
        g.set_tracer(None)
    clips = [r for r in memory.memory.records if isinstance(r, ClipRecord)]
    assert [c.counts for c in clips] == [{"engine[0]": 2}]
    assert summarize(path).clipped_per_population == {"gravity[1]": 7, "engine[0]": 2}
    assert "clipped inputs per population" in summarize(path).to_text()


def test_spiking_forward_skips_failed_items(function):
    """With errors="skip" a failed item emits nothing and is reported; the others are mapped as
    the analytic g's UT gives them (the tolerances of the test above)."""
    import reactivex

    from rxspike.approx import Unscented
    from rxspike.errors import MessageError
    from rxspike.spiking import spiking_forward

    good = (Gaussian([-0.6, 0.02], 1e-4 * np.eye(2)), Gaussian([0.0], [[1.0]]))
    items = [good, (Gaussian([0.0], [[1.0]]),), (Gaussian.flat(2), Gaussian([0.0], [[1.0]])), good]
    got, faults, errors = [], [], []
    reactivex.from_iterable(items).pipe(
        spiking_forward(function, errors="skip", on_fault=lambda i, e: faults.append((i, e)))
    ).subscribe(got.append, errors.append)
    assert not errors and [i for i, _ in faults] == [1, 2]
    assert all(isinstance(e, MessageError) for _, e in faults)
    ref = nonlinear.forward(nonlinear.statistics(Unscented(), batched(transition), good))
    assert len(got) == 2
    for q in got:
        np.testing.assert_allclose(q.mean, ref.mean, atol=2e-3)
        np.testing.assert_allclose(q.cov, ref.cov, rtol=0.05, atol=1e-6)
