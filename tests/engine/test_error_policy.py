"""The error policies of graphs, filter operators and the agent: a failed wave is rolled back.

Oracles: closed-form conjugate posteriors, and an extended-precision Kalman filter
(``lgssm_reference``) fed with the observations of the steps that did not fail (a skipped step
makes neither a prediction nor an update).
"""

from __future__ import annotations

import numpy as np
import pytest
import reactivex

from rxspike import Data, FactorGraph, Gaussian, LinearGaussian, Prior
from rxspike.approx.base import batched
from rxspike.engine import HEAD, TAIL, Node
from rxspike.errors import GraphError, RuleError, WaveError
from rxspike.models.operators import kalman_filter, nonlinear_filter
from rxspike.mountain_car import build_mountain_car, mountain_car_agent
from rxspike.mountain_car.experiment import run_mountain_car
from tests.lgssm_reference import kalman_rts


class _Flaky(Node):
    """``out = in`` (both directions), failing while ``fail`` is set."""

    def __init__(self, name: str, inp, out) -> None:
        super().__init__(name)
        self.fail = False
        self.declare_interface("in", inp, HEAD)
        self.declare_interface("out", out, TAIL)
        self.declare_outbound("out", self._pass)
        self.declare_outbound("in", self._pass)

    def _pass(self, message: Gaussian) -> Gaussian:
        if self.fail:
            raise ValueError("injected failure")
        return message


def _flaky_graph(errors: str):
    """``prior N(0, 1) -> x -> flaky -> y -> N(y, 1) -> z <- data``: the posterior of ``x`` after
    observing ``z`` is ``N(z / 2, 1 / 2)``."""
    g = FactorGraph(errors=errors)
    x, y, z = g.edge("x", 1), g.edge("y", 1), g.edge("z", 1)
    prior = g.add(Prior("prior", x, Gaussian([0.0], [[1.0]])))
    flaky = g.add(_Flaky("flaky", x, y))
    g.add(LinearGaussian("obs", y, z, [[1.0]], [[1.0]]))
    data = g.add(Data("data", z))
    return g, x, prior, flaky, data


def test_rollback_keeps_the_settled_messages_and_reports_the_wave():
    g, x, _, flaky, data = _flaky_graph("rollback")
    seen: list[float] = []
    errors: list[Exception] = []
    x.marginal.subscribe(lambda q: seen.append(float(q.mean[0])))
    g.errors.subscribe(errors.append)
    data.push(1.0)
    flaky.fail = True
    wave = g._propagator.wave + 1
    data.push(5.0)  # the push itself does not raise
    assert seen == [0.5]  # nothing of the failed wave was emitted
    assert float(x.marginal.value.mean[0]) == 0.5
    assert float(x.forward.value.mean[0]) == 0.0
    assert float(g.edges["z"].backward.value.mean[0]) == 1.0  # the data's message restored
    assert data._message.mean.tolist() == [1.0]
    (error,) = errors
    assert isinstance(error, WaveError)
    assert (error.node, error.edge, error.wave) == ("flaky", "x", wave)
    assert "injected failure" in str(error) and isinstance(error.__cause__, ValueError)
    flaky.fail = False
    data.push(3.0)  # the next push recomputes as usual
    assert seen == [0.5, 1.5]
    assert float(x.marginal.value.cov[0, 0]) == pytest.approx(0.5, rel=1e-15)


def test_terminate_policy_ends_the_streams():
    _g, x, _, flaky, data = _flaky_graph("terminate")
    received: list[object] = []
    x.marginal.subscribe(received.append, on_error=received.append)
    data.push(1.0)
    flaky.fail = True
    data.push(2.0)
    flaky.fail = False
    data.push(3.0)
    assert len(received) == 2 and isinstance(received[1], RuleError)
    assert not isinstance(received[1], WaveError)


def test_rollback_restores_a_prior_and_a_first_message():
    g, x, prior, flaky, data = _flaky_graph("rollback")
    flaky.fail = True
    data.push(1.0)  # the first wave through the flaky node fails: x had no backward message
    assert x.backward.value is None
    flaky.fail = False
    marginals: list[Gaussian] = []
    x.marginal.subscribe(marginals.append)
    assert marginals[-1].mean.tolist() == [0.5]
    g.edges["y"].marginal.subscribe(lambda _q: None)  # the prior's message now reaches y
    flaky.fail = True
    old = prior.message
    prior.push(Gaussian([10.0], [[1.0]]))
    assert prior.message is old  # the push of the failed wave was undone
    flaky.fail = False
    data.push(1.0)
    assert marginals[-1].mean.tolist() == [0.5]  # computed from the restored prior


def test_rollback_of_a_failing_marginal():
    g = FactorGraph(errors="rollback")
    x = g.edge("x", 1)
    prior = g.add(Prior("prior", x, Gaussian.point([1.0])))
    data = g.add(Data("data", x))
    errors: list[Exception] = []
    g.errors.subscribe(errors.append)
    seen: list[Gaussian] = []
    x.marginal.subscribe(seen.append)
    data.push(1.0)
    data.push(2.0)  # two different point masses: the product is zero everywhere
    assert [q.mean.tolist() for q in seen] == [[1.0]]
    assert isinstance(errors[0], WaveError) and errors[0].node is None
    assert errors[0].edge == "x" and "point masses" in str(errors[0])
    prior.push(Gaussian.point([2.0]))  # fails too: the data's message is still the old one
    assert len(errors) == 2 and data._message.mean.tolist() == [1.0]
    with g.batch():
        prior.push(Gaussian.point([2.0]))
        data.push(2.0)
    assert [q.mean.tolist() for q in seen] == [[1.0], [2.0]] and len(errors) == 2


def test_a_push_from_a_callback_under_rollback():
    _g, x, _prior, _, data = _flaky_graph("rollback")
    seen: list[float] = []

    def react(q: Gaussian) -> None:
        seen.append(float(q.mean[0]))
        if len(seen) == 1:
            data.push(3.0)  # inside the commit of the first wave

    x.marginal.subscribe(react)
    data.push(1.0)
    assert seen == [0.5, 1.5]


def test_unknown_policies_are_refused():
    with pytest.raises(GraphError, match="errors must be one of"):
        FactorGraph(errors="ignore")
    with pytest.raises(GraphError, match="errors must be one of"):
        kalman_filter(np.eye(1), np.eye(1), np.eye(1), np.eye(1), Gaussian([0.0], [[1.0]]),
                      errors="retry")


def _relative(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-12))


def _model(d: int, seed: int):
    rng = np.random.default_rng(seed)
    rot, _ = np.linalg.qr(rng.standard_normal((d, d)))
    A = 0.97 * rot
    C = rng.standard_normal((max(1, d // 2), d))
    Q = 0.05 * np.eye(d)
    R = np.eye(C.shape[0])
    x, ys = np.zeros(d), []
    for _ in range(120):
        x = rng.multivariate_normal(A @ x, Q)
        ys.append(rng.multivariate_normal(C @ x, R))
    return A, Q, C, R, Gaussian(np.zeros(d), 4.0 * np.eye(d)), ys


@pytest.mark.parametrize("d", [1, 2, 3])
def test_nonlinear_filter_survives_random_rule_failures(d):
    """About 10% of the waves fail in f (a linear f: the UT is exact, so the surviving filter
    is a Kalman filter that skipped those steps)."""
    A, Q, C, R, prior, ys = _model(d, seed=d)
    failing = np.random.default_rng(100 + d).random(len(ys)) < 0.1
    calls = {"n": 0}

    @batched
    def f(x: np.ndarray) -> np.ndarray:
        step = calls["n"]
        calls["n"] += 1
        if failing[step]:
            raise RuntimeError(f"transient failure at step {step}")
        return x @ A.T

    out: list[Gaussian] = []
    faults: list[tuple[int, Exception]] = []
    reactivex.from_iterable(ys).pipe(
        nonlinear_filter(f, Q, C, R, prior, errors="skip",
                         on_fault=lambda t, e: faults.append((t, e)))
    ).subscribe(out.append)
    failed = [t for t, _ in faults]
    assert failed == np.flatnonzero(failing).tolist() and len(failed) >= 5
    assert all(isinstance(e, WaveError) and e.node == "x.g" for _, e in faults)
    kept = [y for t, y in enumerate(ys) if not failing[t]]
    reference, _ = kalman_rts(A, Q, C, R, prior.mean, prior.cov, kept)
    assert len(out) == len(reference)
    for q, (m, V) in zip(out, reference, strict=True):
        m, V = m.astype(float), V.astype(float)
        assert _relative(q.mean, m) <= 1e-12
        assert _relative(q.cov, V) <= 1e-12


def test_kalman_filter_skips_bad_observations():
    A, Q, C, R, prior, ys = _model(2, seed=7)
    bad = {5, 17, 40}
    stream = [np.full(C.shape[0], np.nan) if t in bad else y for t, y in enumerate(ys)]
    out: list[Gaussian] = []
    faults: list[int] = []
    reactivex.from_iterable(stream).pipe(
        kalman_filter(A, Q, C, R, prior, errors="skip", on_fault=lambda t, _e: faults.append(t))
    ).subscribe(out.append)
    assert faults == sorted(bad)
    reference, _ = kalman_rts(A, Q, C, R, prior.mean, prior.cov,
                              [y for t, y in enumerate(ys) if t not in bad])
    for q, (m, V) in zip(out, reference, strict=True):
        assert _relative(q.mean, m.astype(float)) <= 1e-12
        assert _relative(q.cov, V.astype(float)) <= 1e-12
    ended: list[Exception] = []
    reactivex.from_iterable(stream).pipe(kalman_filter(A, Q, C, R, prior)).subscribe(
        lambda _q: None, on_error=ended.append)
    assert len(ended) == 1  # the default policy still ends the stream


def _fail_planning_at(agent, steps: set[int]) -> None:
    """Make the planning wave of each step in ``steps`` fail (a rule of the first transition
    node raises), as a transient fault of the node would."""
    iface = agent.planner.transitions[0].interfaces["out"]
    rule = iface.compute

    def flaky(*messages):
        if agent.t in steps:
            raise RuntimeError(f"injected planning failure at step {agent.t}")
        return rule(*messages)

    iface.compute = flaky


def test_agent_falls_back_on_its_last_plan_and_records_the_faults():
    agent = mountain_car_agent("reference", errors="fallback")
    _fail_planning_at(agent, {3, 4})
    result = run_mountain_car(agent, 8, goal=0.5, progress=False, seed=0)
    assert [(f["step"], f["phase"], f["fallback"]) for f in result.faults] == [
        (3, "plan", "plan 1"), (4, "plan", "plan 2")]
    assert "injected planning failure at step 3" in result.faults[0]["error"]
    assert "WaveError" in result.faults[0]["error"]
    assert result.to_dict()["faults"] == result.faults
    assert result.steps == 8
    # the fallback controls are the planned ones: q(u_{t+1}) of the plan made at step 2
    strict = mountain_car_agent("reference")
    _fail_planning_at(strict, {3})
    with pytest.raises(RuleError, match="injected planning failure"):
        run_mountain_car(strict, 8, goal=0.5, progress=False, seed=0)


def test_agent_without_a_plan_uses_the_safe_control():
    agent = mountain_car_agent("reference", errors="fallback")
    _fail_planning_at(agent, {0})
    agent.reset(np.array([-0.5, 0.0]))
    assert agent.act().tolist() == [0.0] and agent.control.tolist() == [0.0]
    assert agent.faults[0].fallback == "safe control"


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("kind", ["reference", "spiking"])
def test_agents_reach_the_goal_with_failed_planning_steps(kind, seed):
    """5% of the planning steps of a 40-step episode (2) fail, on seeds 0-4; they are drawn
    among the steps before the car arrives without failures, where a failure can delay it.
    (Both agents arrive by step 21 without failures, so the clean episode stops at step 24
    and the faulty one 4 steps after the clean arrival: the bound below is 3 steps.)"""
    g = build_mountain_car(seed=seed) if kind == "spiking" else None
    clean = run_mountain_car(mountain_car_agent(kind, seed=seed, transition=g), 24,
                             goal=0.5, progress=False, seed=seed)
    arrival = clean.fields["first_step_at"]["0.5"]
    assert arrival is not None
    rng = np.random.default_rng(seed)
    failing = {int(k) for k in rng.choice(arrival - 1, size=2, replace=False)}
    agent = mountain_car_agent(kind, seed=seed, transition=g, errors="fallback")
    _fail_planning_at(agent, failing)
    faulty = run_mountain_car(agent, arrival + 4, goal=0.5, progress=False, seed=seed)
    assert sorted(f["step"] for f in faulty.faults) == sorted(failing)
    reached = faulty.fields["first_step_at"]["0.5"]
    assert reached is not None and reached <= arrival + 3, (seed, failing, reached, arrival)
