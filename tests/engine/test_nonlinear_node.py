"""The nonlinear (delta) node in the reactive engine and the nonlinear filter operator.

Oracles: closed-form linear-Gaussian messages and the Linear/Addition nodes (linear f),
numerical quadrature of a scalar posterior, and an independent numpy unscented Kalman filter
written here (Cholesky sigma points, alpha=1, beta=2, kappa=0).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import reactivex

from rxspike.approx import Linearization, Unscented, batched
from rxspike.engine import Addition, Data, FactorGraph, GaussianNode, Linear, Prior
from rxspike.engine.nonlinear_node import Nonlinear
from rxspike.errors import GraphError, MessageError, RuleError
from rxspike.gaussian import Gaussian
from rxspike.models.operators import kalman_filter, nonlinear_filter
from rxspike.mountain_car.physics import transition

METHODS = {
    "unscented": lambda jac: Unscented(),
    "linearization": lambda jac: Linearization(),
    "jacobian": lambda jac: Linearization(jacobian=jac),
}


def _latest(stream) -> dict:
    box: dict = {}
    stream.subscribe(lambda m: box.__setitem__("value", m), lambda e: box.__setitem__("error", e))
    return box


def _spd(rng: np.random.Generator, d: int, scale: float = 1.0) -> np.ndarray:
    a = rng.normal(size=(d, d))
    return scale * (a @ a.T + d * np.eye(d))


# --------------------------------------------------------------------------- linear f is exact
@pytest.mark.parametrize("method", list(METHODS))
def test_linear_f_gives_closed_form_messages(method: str) -> None:
    rng = np.random.default_rng(3)
    A1, A2, b = rng.normal(size=(2, 3)), rng.normal(size=(2, 1)), np.array([0.3, -1.0])
    m1, V1 = rng.normal(size=3), _spd(rng, 3)
    m2, V2 = rng.normal(size=1), _spd(rng, 1)
    y_obs, Vb = rng.normal(size=2), _spd(rng, 2, 0.1)

    g = FactorGraph()
    x1, x2, out, y = g.edge("x1", 3), g.edge("x2", 1), g.edge("out", 2), g.edge("y", 2)
    g.add(Prior("p1", x1, Gaussian(m1, V1)))
    g.add(Prior("p2", x2, Gaussian(m2, V2)))
    f = batched(lambda a, c: a @ A1.T + c @ A2.T + b)
    jac = lambda a, c: [A1, A2]  # noqa: E731
    g.add(Nonlinear("lin", [x1, x2], out, f, METHODS[method](jac)))
    g.add(GaussianNode("noise", out, y, Vb))
    g.add(Data("data", y, y_obs))
    fwd, b1, b2 = _latest(out.forward), _latest(x1.backward), _latest(x2.backward)

    assert fwd["value"].allclose(Gaussian(A1 @ m1 + A2 @ m2 + b, A1 @ V1 @ A1.T + A2 @ V2 @ A2.T))
    for (A, B, m_other, V_other), box in (((A1, A2, m2, V2), b1), ((A2, A1, m1, V1), b2)):
        M = np.linalg.inv(Vb + B @ V_other @ B.T)
        expected = Gaussian.from_canonical(A.T @ M @ (y_obs - B @ m_other - b), A.T @ M @ A)
        assert box["value"].allclose(expected)  # rtol 1e-9


@pytest.mark.parametrize("method", list(METHODS))
def test_linear_f_matches_linear_node(method: str) -> None:
    """Same graph twice, once with the Nonlinear node, once with the Linear node."""
    rng = np.random.default_rng(4)
    A, b = rng.normal(size=(2, 2)), rng.normal(size=2)
    prior, obs = Gaussian(rng.normal(size=2), _spd(rng, 2)), rng.normal(size=2)
    results = []
    for kind in ("nonlinear", "linear"):
        g = FactorGraph()
        x, out, y = g.edge("x", 2), g.edge("out", 2), g.edge("y", 2)
        g.add(Prior("prior", x, prior))
        if kind == "linear":
            g.add(Linear("node", x, out, A, b))
        else:
            g.add(Nonlinear("node", [x], out, lambda v: A @ v + b, METHODS[method](lambda v: A)))
        g.add(GaussianNode("noise", out, y, 0.5 * np.eye(2)))
        g.add(Data("data", y, obs))
        results.append([_latest(s)["value"] for s in (out.forward, x.backward, x.marginal)])
    for got, want in zip(*results, strict=True):
        assert got.allclose(want)


# ------------------------------------------------------------------------------ inverse
def test_inverse_gives_addition_messages_without_own_input() -> None:
    """With inverse=, the backward message to in0 does not need in0's forward message (here an
    open, flat end), and equals the Addition node's rule; without it, the rule fails."""
    rng = np.random.default_rng(5)
    m_b, m_2 = (
        Gaussian(rng.normal(size=2), _spd(rng, 2)),
        Gaussian(rng.normal(size=2), _spd(rng, 2)),
    )
    for inverse in ([lambda y, x2: y - x2, None], None):
        g = FactorGraph()
        x1, x2, out, y = (g.edge(n, 2) for n in ("x1", "x2", "out", "y"))
        g.add(Prior("p2", x2, m_2))
        g.add(Nonlinear("sum", [x1, x2], out, lambda a, c: a + c, inverse=inverse))
        g.add(GaussianNode("noise", out, y, m_b.cov))
        g.add(Data("data", y, m_b.mean))
        box = _latest(x1.backward)
        if inverse is None:
            assert isinstance(box["error"], RuleError)
            assert "'sum'" in str(box["error"]) and "no moment form" in str(box["error"])
        else:
            h = FactorGraph()
            a, c, s, z = (h.edge(n, 2) for n in ("x1", "x2", "out", "y"))
            h.add(Prior("p2", c, m_2))
            h.add(Addition("sum", a, c, s))
            h.add(GaussianNode("noise", s, z, m_b.cov))
            h.add(Data("data", z, m_b.mean))
            assert box["value"].allclose(_latest(a.backward)["value"])
            assert box["value"].allclose(Gaussian(m_b.mean - m_2.mean, m_b.cov + m_2.cov))


def test_nonlinear_inverse_is_unscented_transform_of_inverse() -> None:
    g = FactorGraph()
    x, out, y = g.edge("x", 1), g.edge("out", 1), g.edge("y", 1)
    g.add(Prior("p", x, Gaussian([0.0], [[1.0]])))
    g.add(Nonlinear("exp", [x], out, np.exp, inverse=[np.log]))
    g.add(GaussianNode("noise", out, y, [[0.04]]))
    g.add(Data("data", y, [2.0]))
    got = _latest(x.backward)["value"]
    pts = 2.0 + np.array([0.0, 0.2, -0.2])  # d=1, c=1: m, m +- sqrt(V)
    vals = np.log(pts)
    wm, wc = np.array([0.0, 0.5, 0.5]), np.array([2.0, 0.5, 0.5])
    mean = wm @ vals
    assert got.allclose(Gaussian([mean], [[wc @ (vals - mean) ** 2]]), rtol=1e-12)


# ---------------------------------------------------------------------- quadrature oracle
@pytest.mark.parametrize("method", [Unscented(), Linearization()])
def test_scalar_backward_matches_quadrature(method) -> None:
    m0, v0, y_obs, vb = 0.4, 0.005, 0.45, 0.002
    g = FactorGraph()
    x, o, y = g.edge("x", 1), g.edge("o", 1), g.edge("y", 1)
    g.add(Prior("prior", x, Gaussian([m0], [[v0]])))
    g.add(Nonlinear("sin", [x], o, np.sin, method))
    g.add(GaussianNode("noise", o, y, [[vb]]))
    g.add(Data("data", y, [y_obs]))
    q, msg = _latest(x.marginal)["value"], _latest(x.backward)["value"]

    grid = np.linspace(m0 - 12 * np.sqrt(v0), m0 + 12 * np.sqrt(v0), 40001)
    logp = -0.5 * (grid - m0) ** 2 / v0 - 0.5 * (np.sin(grid) - y_obs) ** 2 / vb
    p = np.exp(logp - logp.max())
    p /= np.trapezoid(p, grid)
    mq = np.trapezoid(grid * p, grid)
    vq = np.trapezoid((grid - mq) ** 2 * p, grid)
    assert vq < 0.4 * v0  # the observation is informative
    assert abs(q.mean[0] - mq) < 0.02 * np.sqrt(vq)
    assert q.cov[0, 0] == pytest.approx(vq, rel=0.05)
    w_true = 1.0 / vq - 1.0 / v0
    assert msg.precision[0, 0] == pytest.approx(w_true, rel=0.05)
    assert msg.xi[0] / msg.precision[0, 0] == pytest.approx((mq / vq - m0 / v0) / w_true, rel=0.01)


# ------------------------------------------------------------------- 1e12 / 1e-12 regime
@pytest.mark.parametrize("goal_var", [1e8, 1e-8, (1e8, 1e-8)])
def test_extreme_variances_give_finite_psd_messages(goal_var) -> None:
    """Two Mountain Car steps: state prior 1e-12 I, control priors N(0, 1e12), goal 1e8/1e-8."""
    g = FactorGraph()
    s = g.edge("s0", 2)
    g.add(Prior("state", s, Gaussian([-0.5, 0.0], 1e-12 * np.eye(2))))
    streams, nodes = [], []
    for t in (1, 2):
        u, fx, s_next = g.edge(f"u{t}", 1), g.edge(f"f{t}", 2), g.edge(f"s{t}", 2)
        g.add(Prior(f"control{t}", u, Gaussian([0.0], [[1e12]])))
        nodes.append(g.add(Nonlinear(f"g{t}", [s, u], fx, batched(transition))))
        g.add(GaussianNode(f"noise{t}", fx, s_next, 1e-10 * np.eye(2)))
        streams += [s.backward, u.backward, u.marginal, fx.forward, fx.backward, s_next.marginal]
        s = s_next
    goal = g.edge("goal", 2)
    g.add(GaussianNode("goal_prior", s, goal, np.diag(np.broadcast_to(goal_var, 2))))
    g.add(Data("goal", goal, [0.5, 0.0]))
    boxes = [_latest(st) for st in streams]
    for st, box in zip(streams, boxes, strict=True):
        assert "error" not in box, (st.name, box.get("error"))
        msg = box["value"]
        assert msg.is_proper, st.name
        mat = msg.precision if msg.has_canonical else msg.cov
        assert np.isfinite(mat).all() and np.allclose(mat, mat.T, rtol=1e-12, atol=0.0)
        assert np.linalg.eigvalsh(mat).min() >= -1e-9 * np.abs(mat).max(), st.name
    # the bounded engine force keeps the predicted velocity variance below 0.04^2
    assert boxes[3]["value"].cov[1, 1] <= 0.04**2
    if goal_var == 1e-8:  # a tight goal informs the controls
        assert boxes[2]["value"].cov[0, 0] < 1e12
    assert all(node.evaluations == 1 for node in nodes)


# ------------------------------------------------------------------ evaluation caching
def _counting(f: Callable[..., np.ndarray], calls: list) -> Callable[..., np.ndarray]:
    def wrapped(*args: np.ndarray) -> np.ndarray:
        calls.append(tuple(a.shape for a in args))
        return f(*args)

    return wrapped


def _car_graph(f, method=None):
    g = FactorGraph()
    s, u, fx, y = g.edge("s", 2), g.edge("u", 1), g.edge("fx", 2), g.edge("y", 2)
    ps, pu = g.add(Prior("ps", s)), g.add(Prior("pu", u))
    node = g.add(Nonlinear("g", [s, u], fx, f, method))
    g.add(GaussianNode("noise", fx, y, 1e-2 * np.eye(2)))
    data = g.add(Data("data", y))
    return g, ps, pu, data, node, [s.marginal, u.marginal, fx.marginal, fx.forward, s.backward]


def test_one_evaluation_per_wave_for_forward_and_all_backward_messages() -> None:
    calls: list = []
    f = _counting(transition, calls)
    f.batched = True  # type: ignore[attr-defined]
    g, ps, pu, data, node, marginals = _car_graph(f)
    seen: list[list] = [[] for _ in marginals]
    for box, st in zip(seen, marginals, strict=True):
        st.subscribe(box.append)
    with g.batch():
        ps.push(Gaussian([-0.5, 0.0], 0.01 * np.eye(2)))
        pu.push(Gaussian([0.0], [[1.0]]))
        data.push([-0.45, 0.02])
    assert calls == [((7, 2), (7, 1))]  # all sigma points in one call
    assert node.evaluations == 1 and [len(b) for b in seen] == [1] * 5
    data.push([-0.40, 0.05])  # only out's backward message changes: no new evaluation
    assert len(calls) == 1 and [len(b) for b in seen] == [2, 2, 2, 1, 2]
    assert not seen[0][1].allclose(seen[0][0])
    pu.push(Gaussian([0.5], [[1.0]]))  # an input changes: one new call, all messages follow
    assert len(calls) == 2 and node.evaluations == 2 and [len(b) for b in seen] == [3, 3, 3, 2, 3]
    data.push(None)  # flat backward message: flat messages to the inputs, no evaluation
    assert len(calls) == 2
    assert seen[1][-1].allclose(Gaussian([0.5], [[1.0]]))


@pytest.mark.parametrize("method", [Unscented(), Linearization()])
def test_per_point_f_is_called_per_point_once_per_wave(method) -> None:
    calls: list = []
    g, ps, pu, data, node, marginals = _car_graph(_counting(transition, calls), method)
    for st in marginals:
        st.subscribe(lambda _m: None)
    with g.batch():
        ps.push(Gaussian([-0.5, 0.0], 0.01 * np.eye(2)))
        pu.push(Gaussian([0.0], [[1.0]]))
        data.push([-0.45, 0.02])
    assert len(calls) == 7 and set(calls) == {((2,), (1,))} and node.evaluations == 1


# --------------------------------------------------------------------------------- errors
def _bad_nan(s, u):
    return np.full((s.shape[0], 2), np.nan)


def _bad_shape(s, u):
    return np.zeros((s.shape[0], 3))


def _bad_raise(*_args):
    raise ZeroDivisionError("boom")


@pytest.mark.parametrize(
    ("bad", "text"),
    [(_bad_nan, "NaN"), (_bad_shape, "dimension 3"), (_bad_raise, "ZeroDivisionError: boom")],
)
def test_bad_f_reaches_on_error_naming_the_node(bad, text) -> None:
    calls: list = []
    f = batched(_counting(bad, calls))
    g, ps, pu, data, _node, marginals = _car_graph(f)
    boxes = [_latest(st) for st in marginals]
    with g.batch():
        ps.push(Gaussian([-0.5, 0.0], 0.01 * np.eye(2)))
        pu.push(Gaussian([0.0], [[1.0]]))
        data.push([-0.45, 0.02])  # does not raise
    for box in boxes:
        err = box["error"]
        assert isinstance(err, RuleError) and "value" not in box
        assert "node 'g'" in str(err) and text in str(err)
        assert isinstance(err.__cause__, MessageError)
    assert len(calls) == 1  # the failure is kept for the wave, not re-evaluated


def test_forward_stream_error_and_bad_construction() -> None:
    g = FactorGraph()
    x, out = g.edge("x", 1), g.edge("out", 1)
    g.add(Prior("p", x, Gaussian([0.0], [[1.0]])))
    g.add(Nonlinear("log", [x], out, lambda v: np.full(1, np.nan) * v))
    box = _latest(out.forward)
    assert isinstance(box["error"], RuleError)
    assert "node 'log'" in str(box["error"]) and "edge 'out'" in str(box["error"])
    with pytest.raises(GraphError, match=r"'n'.*at least one input"):
        Nonlinear("n", [], out, np.sin)
    with pytest.raises(GraphError, match=r"'n'.*method"):
        Nonlinear("n", [x], out, np.sin, method="unscented")  # type: ignore[arg-type]
    with pytest.raises(GraphError, match=r"'n'.*2 inverses"):
        Nonlinear("n", [x], out, np.sin, inverse=[None, None])


# ------------------------------------------------------------------------------- improper
@pytest.mark.parametrize("project", [False, True])
def test_improper_backward_message_is_counted(project: bool) -> None:
    """beta = -3 gives a negative centre weight; the backward message to ``a`` of
    ``a + b^2`` is then improper (exact), or projected to a proper one."""
    g = FactorGraph()
    a, b, o, y = (g.edge(n, 1) for n in ("a", "b", "o", "y"))
    g.add(Prior("pa", a, Gaussian([0.0], [[1.0]])))
    g.add(Prior("pb", b, Gaussian([0.0], [[1.0]])))
    method = Unscented(beta=-3.0, project_improper=project)
    node = g.add(Nonlinear("g", [a, b], o, lambda u, w: u + w**2, method))
    g.add(GaussianNode("noise", o, y, [[1e-3]]))
    g.add(Data("data", y, [1.0]))
    msg = _latest(a.backward)["value"]
    assert node.improper_count == 1
    assert msg.is_proper == project
    if not project:
        assert msg.precision[0, 0] < 0.0


# ---------------------------------------------------- independent numpy UKF and the operator
def _ut(f: Callable[[np.ndarray], np.ndarray], m: np.ndarray, L: np.ndarray):
    """Unscented transform with alpha=1, beta=2, kappa=0 from a square root ``L`` of the cov."""
    n = m.shape[0]
    pts = np.vstack([m, m + np.sqrt(n) * L.T, m - np.sqrt(n) * L.T])
    wm = np.full(2 * n + 1, 0.5 / n)
    wm[0] = 0.0
    wc = wm.copy()
    wc[0] = 2.0
    vals = np.array([f(p) for p in pts])
    mean = wm @ vals
    return pts, vals, mean, wc


def _ukf(f, Q, h, R, m, P, ys, us=None, Vu=None):
    out = []
    for t, y in enumerate(ys):
        if us is None:
            _, vals, mp, wc = _ut(f, m, np.linalg.cholesky(P))
        else:
            du = len(us[t])
            L = np.zeros((len(m) + du, len(m) + du))
            L[: len(m), : len(m)] = np.linalg.cholesky(P)
            L[len(m) :, len(m) :] = np.sqrt(Vu) * np.eye(du)
            d = len(m)
            _, vals, mp, wc = _ut(lambda z, d=d: f(z[:d], z[d:]), np.concatenate([m, us[t]]), L)
        Pp = (wc[:, None] * (vals - mp)).T @ (vals - mp) + Q
        if y is None:
            m, P = mp, Pp
        else:
            if callable(h):
                pts, zs, mz, wc = _ut(h, mp, np.linalg.cholesky(Pp))
                S = (wc[:, None] * (zs - mz)).T @ (zs - mz) + R
                Cxz = (wc[:, None] * (pts - mp)).T @ (zs - mz)
            else:
                mz, S, Cxz = h @ mp, h @ Pp @ h.T + R, Pp @ h.T
            K = np.linalg.solve(S, Cxz.T).T
            m, P = mp + K @ (np.asarray(y) - mz), Pp - K @ S @ K.T
        out.append(Gaussian(m, 0.5 * (P + P.T)))
    return out


def _run(operator, ys) -> list:
    got: list = []
    reactivex.from_iterable(ys).pipe(operator).subscribe(got.append, lambda e: got.append(e))
    return got


def _pendulum(x: np.ndarray) -> np.ndarray:
    dt = 0.05
    return np.array([x[0] + dt * x[1], x[1] - 9.81 * dt * np.sin(x[0])])


def test_pendulum_ukf_matches_numpy_ukf() -> None:
    rng = np.random.default_rng(7)
    Q, R = np.diag([1e-4, 1e-3]), np.array([[0.05]])
    h = lambda x: np.sin(x[:1])  # noqa: E731
    x, ys = np.array([1.2, 0.0]), []
    for t in range(30):
        x = _pendulum(x) + rng.multivariate_normal(np.zeros(2), Q)
        ys.append(None if t in (5, 6, 20) else h(x) + rng.normal(0.0, np.sqrt(R[0, 0]), 1))
    prior = Gaussian([1.0, 0.0], np.diag([0.1, 0.2]))
    got = _run(nonlinear_filter(_pendulum, Q, h, R, prior), ys)
    want = _ukf(_pendulum, Q, h, R, prior.mean, prior.cov, ys)
    assert len(got) == 30
    for q, w in zip(got, want, strict=True):
        assert q.allclose(w, rtol=1e-8)


@pytest.mark.parametrize("control_var", [0.0, 0.3])
def test_mountain_car_ukf_with_controls_matches_numpy_ukf(control_var: float) -> None:
    rng = np.random.default_rng(8)
    Q, R, C = 1e-5 * np.eye(2), np.array([[1e-4]]), np.array([[1.0, 0.0]])
    us = [np.array([np.sin(t / 3.0)]) for t in range(25)]
    x, ys = np.array([-0.5, 0.0]), []
    for u in us:
        x = transition(x, u) + rng.multivariate_normal(np.zeros(2), Q)
        ys.append(C @ x + rng.normal(0.0, 1e-2, 1))
    ys[10] = None
    controls = [Gaussian(u, [[control_var]]) for u in us] if control_var else us
    prior = Gaussian([-0.5, 0.0], 1e-4 * np.eye(2))
    f = batched(transition)
    got = _run(nonlinear_filter(f, Q, C, R, prior, controls=controls), ys)
    want = _ukf(transition, Q, C, R, prior.mean, prior.cov, ys, us, control_var)
    for q, w in zip(got, want, strict=True):
        assert q.allclose(w, rtol=1e-8)
    # too few controls: a clear error, not a hang
    late = _run(nonlinear_filter(f, Q, C, R, prior, controls=controls[:3]), ys)
    assert len(late) == 4 and isinstance(late[-1], MessageError)
    assert "no control for observation 3" in str(late[-1])


@pytest.mark.parametrize("method", [Unscented(), Linearization()])
@pytest.mark.parametrize("linear_h", [True, False])
def test_linear_model_matches_kalman_filter(method, linear_h: bool) -> None:
    rng = np.random.default_rng(9)
    theta = np.pi / 15
    A = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    C, Q, R = np.diag([1.3, 0.7]), 0.05 * np.eye(2), 2.0 * np.eye(2)
    ys = [rng.normal(size=2) * 5 for _ in range(20)]
    ys[4] = None
    prior = Gaussian([1.0, -1.0], 10.0 * np.eye(2))
    h = C if linear_h else batched(lambda x: x @ C.T)
    got = _run(nonlinear_filter(batched(lambda x: x @ A.T), Q, h, R, prior, method=method), ys)
    want = _run(kalman_filter(A, Q, C, R, prior), ys)
    assert len(got) == len(want) == 20
    for q, w in zip(got, want, strict=True):
        assert q.allclose(w, rtol=1e-9)


def test_filter_errors_reach_on_error() -> None:
    prior = Gaussian([0.0], [[1.0]])
    got = _run(nonlinear_filter(_bad_raise, [[0.1]], [[1.0]], [[0.1]], prior), [1.0])
    assert len(got) == 1 and isinstance(got[0], RuleError) and "node 'x.g'" in str(got[0])
    with pytest.raises(MessageError, match="'Q'"):
        nonlinear_filter(np.sin, [[0.1, 0.0]], [[1.0]], [[0.1]], prior)


def test_negative_centre_weight_never_sends_a_negative_variance():
    """beta = -3 makes the UT's centre covariance weight negative: for cos(3x) the signed sum
    is indefinite, which must be an error naming the node, not a message with var < 0."""
    g = FactorGraph()
    x, fx, y = g.edge("x", 1), g.edge("fx", 1), g.edge("y", 1)
    g.add(Prior("p", x, Gaussian(0.0, 4.0)))
    g.add(Nonlinear("cos3", [x], fx, lambda v: np.cos(3 * v), Unscented(beta=-3.0)))
    g.add(GaussianNode("n", fx, y, [[1e-3]]))
    errors, values = [], []
    y.forward.subscribe(values.append, errors.append)
    assert not values
    assert (
        len(errors) == 1 and "cos3" in str(errors[0]) and "positive semi-definite" in str(errors[0])
    )
