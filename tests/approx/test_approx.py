"""Unscented transform, linearisation and RTS conditioning against independent oracles.

Oracles: dense joint-Gaussian algebra (linear f), closed-form Gaussian moments of sin,
Gauss-Hermite quadrature (tanh), seeded Monte Carlo (Mountain Car transition) and a numerically
integrated scalar posterior (tanh, x^3).
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.polynomial.hermite_e import hermegauss
from scipy.linalg import block_diag

from rxspike.approx import (
    Linearization,
    Unscented,
    backward_messages,
    batched,
    condition_joint,
    project_proper,
    scaled_sqrt,
    small,
)
from rxspike.errors import MessageError
from rxspike.gaussian import Gaussian
from rxspike.mountain_car.physics import transition
from rxspike.rules import nonlinear

METHODS = [Unscented(), Linearization()]
IDS = ["unscented", "linearization"]


def rel_err(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


def random_spd(rng, d, lo=0.2, hi=5.0):
    q, _ = np.linalg.qr(rng.standard_normal((d, d)))
    return (q * rng.uniform(lo, hi, d)) @ q.T


# ------------------------------------------------------------------ dense linear-Gaussian oracle
def linear_oracle(blocks, b, means, covs, xi_b, w_b):
    """Exact messages for y = sum_k A_k x_k + b with independent N(m_k, V_k) inputs and a
    canonical backward message (xi_b, W_b) on y, by dense posterior algebra over all inputs."""
    a = np.hstack(blocks)
    m, v = np.concatenate(means), block_diag(*covs)
    fwd = (a @ m + b, a @ v @ a.T, v @ a.T)
    vinv = np.linalg.inv(v)
    post_prec = vinv + a.T @ w_b @ a
    post_cov = np.linalg.inv(post_prec)
    post_mean = post_cov @ (vinv @ m + a.T @ (xi_b - w_b @ b))
    msgs, start = [], 0
    for mk, vk in zip(means, covs, strict=True):
        sl = slice(start, start + mk.size)
        start += mk.size
        marg_prec = np.linalg.inv(post_cov[sl, sl])
        fw_prec = np.linalg.inv(vk)
        msgs.append((marg_prec @ post_mean[sl] - fw_prec @ mk, marg_prec - fw_prec))
    return fwd, msgs, (post_mean, post_cov)


def linear_case(rng, sizes=(2, 1, 3), p=2):
    blocks = [rng.standard_normal((p, d)) for d in sizes]
    b = rng.standard_normal(p)
    means = [rng.standard_normal(d) for d in sizes]
    covs = [random_spd(rng, d) for d in sizes]

    @batched
    def f(*xs):
        return sum(x @ blk.T for x, blk in zip(xs, blocks, strict=True)) + b

    return blocks, b, means, covs, f


@pytest.mark.parametrize("method", METHODS, ids=IDS)
@pytest.mark.parametrize("kind", ["regular", "partly_flat", "flat"])
def test_linear_function_gives_exact_messages(method, kind):
    rng = np.random.default_rng(1)
    blocks, b, means, covs, f = linear_case(rng)
    w_b = {
        "regular": random_spd(rng, 2),
        "partly_flat": np.diag([3.0, 0.0]),
        "flat": np.zeros((2, 2)),
    }[kind]
    xi_b = w_b @ rng.standard_normal(2)
    (m_y, v_y, c), msgs, (pm, pv) = linear_oracle(blocks, b, means, covs, xi_b, w_b)
    stats = method.statistics(f, means, covs)
    assert rel_err(stats.mean_out, m_y) < 1e-9
    assert rel_err(stats.cov_out, v_y) < 1e-9
    assert rel_err(stats.cross, c) < 1e-9
    res = method.backward(stats, xi=xi_b, precision=w_b)
    for (xi_k, w_k), xi_o, w_o in zip(msgs, res.xi, res.precision, strict=True):
        if kind == "flat":
            assert not w_o.any() and not xi_o.any()  # exactly no information
        else:
            assert rel_err(w_o, w_k) < 1e-9
            assert rel_err(xi_o, xi_k) < 1e-9
    mx, vx, _, _ = condition_joint(stats, xi=xi_b, precision=w_b)
    assert rel_err(mx, pm) < 1e-9
    assert rel_err(vx, pv) < 1e-9
    assert res.improper == (False, False, False)


@pytest.mark.parametrize("method", METHODS, ids=IDS)
def test_linear_point_mass_backward_is_exact_conditioning(method):
    """A point-mass backward message (moment form, V_b = 0): oracle = dense Gaussian
    conditioning of the inputs on the exact constraint A x + b = y_obs, marginal / forward."""
    rng = np.random.default_rng(2)
    blocks, b, means, covs, f = linear_case(rng, sizes=(2, 2), p=2)
    y_obs = rng.standard_normal(2)
    stats = method.statistics(f, means, covs)
    point = method.backward(stats, mean=y_obs, cov=np.zeros((2, 2)))
    a, m, v = np.hstack(blocks), np.concatenate(means), block_diag(*covs)
    gain = v @ a.T @ np.linalg.inv(a @ v @ a.T)
    post_m, post_v = m + gain @ (y_obs - a @ m - b), v - gain @ a @ v
    for sl, mk, vk, xi_o, w_o in zip(
        stats.slices, means, covs, point.xi, point.precision, strict=True
    ):
        marg = np.linalg.inv(post_v[sl, sl])
        assert rel_err(w_o, marg - np.linalg.inv(vk)) < 1e-9
        assert rel_err(xi_o, marg @ post_m[sl] - np.linalg.solve(vk, mk)) < 1e-9


def test_point_mass_backward_on_deterministic_direction_is_an_error():
    ut = Unscented()
    stats = ut.statistics(batched(lambda x: 2.0 * x), [np.zeros(1)], [np.eye(1)])
    with pytest.raises(MessageError, match="singular"):
        ut.backward(stats, mean=np.ones(1), cov=np.zeros((1, 1)))


@pytest.mark.parametrize("method", METHODS, ids=IDS)
def test_moment_and_canonical_backward_agree(method):
    rng = np.random.default_rng(3)
    _, _, means, covs, f = linear_case(rng)
    v_b = random_spd(rng, 2)
    m_b = rng.standard_normal(2)
    stats = method.statistics(f, means, covs)
    a = method.backward(stats, mean=m_b, cov=v_b)
    w_b = np.linalg.inv(v_b)
    c = method.backward(stats, xi=w_b @ m_b, precision=w_b)
    for x1, x2, w1, w2 in zip(a.xi, c.xi, a.precision, c.precision, strict=True):
        assert rel_err(w1, w2) < 1e-10 and rel_err(x1, x2) < 1e-10


@pytest.mark.parametrize("sizes", [(2, 1), (1,), (3, 2, 1)])
def test_backward_equals_marginalise_then_divide(sizes):
    """The subtraction-free per-input formula is the RTS joint's marginal / forward message."""
    rng = np.random.default_rng(4)
    means = [0.3 * rng.standard_normal(d) for d in sizes]
    covs = [random_spd(rng, d, 0.01, 0.2) for d in sizes]

    @batched
    def f(*xs):
        z = np.concatenate(xs, axis=-1)
        return np.stack([np.sin(z.sum(-1)), np.tanh(z[..., 0]) * z[..., -1] + z[..., 0]], -1)

    ut = Unscented()
    stats = ut.statistics(f, means, covs)
    v_b = random_spd(rng, 2, 0.05, 0.5)
    m_b = rng.standard_normal(2)
    res = ut.backward(stats, mean=m_b, cov=v_b)
    mx, vx, _, _ = condition_joint(stats, mean=m_b, cov=v_b)
    for sl, mk, vk, xi_o, w_o in zip(stats.slices, means, covs, res.xi, res.precision, strict=True):
        marg_w = np.linalg.inv(vx[sl, sl])
        w_lit = marg_w - np.linalg.inv(vk)
        xi_lit = marg_w @ mx[sl] - np.linalg.solve(vk, mk)
        assert rel_err(w_o, w_lit) < 1e-8
        assert rel_err(xi_o, xi_lit) < 1e-8


def test_unscented_and_linearization_agree_for_linear_f_at_extreme_scales():
    """Two independent computational paths (sigma-point differences vs Jacobian) agree at the
    agent's scales: variances 1e-12 and 1e12 in one joint, goal precision 1e8."""
    a_s = np.array([[1.0, 0.9], [-0.1, 0.9]])
    a_u = np.array([[0.04], [0.04]])

    @batched
    def f(s, u):
        return s @ a_s.T + u @ a_u.T

    means = [np.array([-0.5, 0.0]), np.zeros(1)]
    covs = [1e-12 * np.eye(2), np.array([[1e12]])]
    xi_b, w_b = 1e8 * np.array([0.5, 0.0]), 1e8 * np.eye(2)
    out = []
    for method in METHODS:
        stats = method.statistics(f, means, covs)
        out.append((stats, method.backward(stats, xi=xi_b, precision=w_b)))
    (s1, r1), (s2, r2) = out
    assert rel_err(s1.cov_out, s2.cov_out) < 1e-9
    for k in range(2):
        assert rel_err(r1.precision[k], r2.precision[k]) < 1e-9
        assert rel_err(r1.xi[k], r2.xi[k]) < 1e-9
    # and both equal the closed form for u: W_u = a_u^T (Q_u + V_b)^-1 a_u, Q_u = a_s V_s a_s^T
    q_u = a_s @ covs[0] @ a_s.T
    w_u = a_u.T @ np.linalg.solve(q_u + np.eye(2) / 1e8, a_u)
    assert rel_err(r1.precision[1], w_u) < 1e-9


# ------------------------------------------------------------------ nonlinear forward moments
def ut_scalar(f, mu, var):
    stats = Unscented().statistics(batched(f), [np.array([mu])], [np.array([[var]])])
    return stats.mean_out[0], stats.cov_out[0, 0], stats.cross[0, 0]


def sin_moments(mu, var):
    """Exact E, Var of sin(x) and Cov(x, sin x) for x ~ N(mu, var)."""
    mean = np.sin(mu) * np.exp(-var / 2)
    second = 0.5 * (1 - np.exp(-2 * var) * np.cos(2 * mu))
    return mean, second - mean**2, var * np.cos(mu) * np.exp(-var / 2)


def quad_moments(f, mu, var, n=120):
    """E, Var of f(x) and Cov(x, f(x)) by Gauss-Hermite quadrature (exact to ~1e-14 here)."""
    z, w = hermegauss(n)
    w = w / w.sum()
    x = mu + np.sqrt(var) * z
    y = f(x)
    mean = w @ y
    return mean, w @ (y - mean) ** 2, w @ ((x - mu) * (y - mean))


@pytest.mark.parametrize(
    "f, exact", [(np.sin, sin_moments), (np.tanh, lambda m, v: quad_moments(np.tanh, m, v))]
)
@pytest.mark.parametrize("mu", [-0.7, 0.2, 1.1])
def test_scalar_forward_moments_converge_at_fourth_order(f, exact, mu):
    """The UT (alpha=1, d=1: points mu +- sd) matches the Taylor series through third order, so
    the errors in mean, variance and cross-covariance are O(sd^4): for the mean
    |f^(4)| sd^4 / 8 and for the variance about (2/3 |f' f^(3)| + |f''|^2) sd^4, below 3 sd^4 for
    sin and tanh (|f'| <= 1, |f''| <= 1, |f^(3)| <= 2). Check that bound at sd = 0.1 and 0.05 and
    that halving sd shrinks the mean and variance errors by about 2^4 = 16 (accept > 10)."""
    errs = []
    for sd in (0.1, 0.05):
        got = np.array(ut_scalar(f, mu, sd * sd))
        want = np.array(exact(mu, sd * sd))
        err = np.abs(got - want)
        errs.append(err)
        assert (err <= 3 * sd**4).all(), (sd, got, want)
    ratio = errs[0][:2] / np.maximum(errs[1][:2], 1e-300)
    assert (ratio > 10.0).all() or (errs[0][:2] < 1e-12).all()


@pytest.mark.slow
def test_mountain_car_forward_matches_monte_carlo():
    """Mountain Car g(s, u): UT mean, covariance and cross-covariance vs 1e6 seeded samples.

    Inputs: s ~ N((-0.3, 0.02), diag(1e-4, 1e-5)) (away from the kink of F_g at x = 0),
    u ~ N(0.5, 0.01). Tolerance: 5 Monte Carlo standard errors (mean: sqrt(V/n); second
    moments: sqrt(2/n) times the scale) plus the UT's own O(sd^4) bias, which is dominated by
    the engine term 0.04 tanh(u): below 0.04 * 3 sd_u^4 = 1.2e-5 (see the scalar test above;
    F_g's contribution with var 1e-4 is ~1e-8)."""
    rng = np.random.default_rng(20240601)
    m_s, v_s = np.array([-0.3, 0.02]), np.diag([1e-4, 1e-5])
    m_u, v_u = np.array([0.5]), np.array([[0.01]])
    stats = Unscented().statistics(batched(transition), [m_s, m_u], [v_s, v_u])
    n = 1_000_000
    s = rng.multivariate_normal(m_s, v_s, n)
    u = m_u + np.sqrt(v_u[0, 0]) * rng.standard_normal((n, 1))
    y = transition(s, u)
    mean = y.mean(0)
    cov = np.cov(y.T)
    x = np.hstack([s, u])
    cross = (x - x.mean(0)).T @ (y - mean) / (n - 1)
    se_mean = np.sqrt(np.diag(cov) / n)
    bias = 0.04 * 3 * v_u[0, 0] ** 2
    assert (np.abs(stats.mean_out - mean) <= 5 * se_mean + bias).all()
    scale = np.sqrt(np.outer(np.diag(cov), np.diag(cov)))
    assert (np.abs(stats.cov_out - cov) <= 5 * np.sqrt(2 / n) * scale + 0.04 * bias).all()
    sx = np.sqrt(np.outer(np.diag(np.cov(x.T)), np.diag(cov)))
    assert (np.abs(stats.cross - cross) <= 5 * np.sqrt(2 / n) * sx + 0.04 * bias).all()


# ------------------------------------------------------------------ scalar posterior (backward)
def grid_posterior(f, mu, var, m_b, v_b):
    x = np.linspace(mu - 12 * np.sqrt(var), mu + 12 * np.sqrt(var), 200_001)
    logp = -0.5 * (x - mu) ** 2 / var - 0.5 * (f(x) - m_b) ** 2 / v_b
    w = np.exp(logp - logp.max())
    w /= w.sum()
    mean = w @ x
    return mean, w @ (x - mean) ** 2


@pytest.mark.parametrize(
    "f, df, d2f, mu, sd",
    [
        (
            np.tanh,
            lambda x: 1 - np.tanh(x) ** 2,
            lambda x: -2 * np.tanh(x) * (1 - np.tanh(x) ** 2),
            0.4,
            0.05,
        ),
        (lambda x: x**3, lambda x: 3 * x**2, lambda x: 6 * x, 0.8, 0.03),
    ],
    ids=["tanh", "cube"],
)
def test_scalar_backward_matches_integrated_posterior(f, df, d2f, mu, sd):
    """Prior N(mu, sd^2) on x, backward N(f(mu) + 0.02, 0.03^2) on y = f(x). The UT's
    backward message times the prior vs the numerically integrated posterior. The UT replaces f
    by its statistical linearisation over the prior, whose offset carries the curvature bias
    f'' sd^2 / 2 of E f(x); in x units that shifts the posterior mean by at most
    |f''| sd^2 / (2 |f'|) (tolerance for the mean). The posterior precision goes with the
    slope squared, and the slope varies by |f''| sd over the prior, so the relative variance
    error is bounded by about 2 |f''| sd / (2 |f'|) = |f''| sd / |f'| (tolerance; observed:
    0.013 vs 0.038 for tanh, 0.031 vs 0.075 for the cube)."""
    var = sd**2
    m_b, v_b = float(f(mu)) + 0.02, 0.03**2
    ut = Unscented()
    stats = ut.statistics(batched(f), [np.array([mu])], [np.array([[var]])])
    res = ut.backward(stats, mean=np.array([m_b]), cov=np.array([[v_b]]))
    prec = 1 / var + res.precision[0][0, 0]
    post_mean = (mu / var + res.xi[0][0]) / prec
    want_mean, want_var = grid_posterior(f, mu, var, m_b, v_b)
    assert abs(post_mean - want_mean) < abs(d2f(mu)) * var / (2 * abs(df(mu)))
    assert abs(1 / prec - want_var) < abs(d2f(mu)) * sd / abs(df(mu)) * want_var


# ------------------------------------------------------------------ the agent's regime
@pytest.mark.parametrize("goal_var", [1e8, 1e-8])
@pytest.mark.parametrize("form", ["moments", "canonical"])
def test_agent_regime_gives_finite_psd_messages(goal_var, form):
    """State prior 1e-12 I, control prior N(0, 1e12), goal variance 1e8 or 1e-8, alpha = 1."""
    ut = Unscented()
    m_s, v_s = np.array([-0.5, 0.0]), 1e-12 * np.eye(2)
    m_u, v_u = np.zeros(1), np.array([[1e12]])
    stats = ut.statistics(batched(transition), [m_s, m_u], [v_s, v_u])
    # the force term is bounded: 0.04 tanh(u) has variance <= 0.04^2 = 1.6e-3
    assert 0.0 < stats.cov_out[1, 1] <= 0.04**2
    assert np.linalg.eigvalsh(stats.cov_out).min() >= -1e-15
    goal = np.array([0.5, 0.0])
    if form == "moments":
        res = ut.backward(stats, mean=goal, cov=goal_var * np.eye(2))
    else:
        res = ut.backward(stats, xi=goal / goal_var, precision=np.eye(2) / goal_var)
    assert res.n_improper == 0
    for xi_k, w_k in zip(res.xi, res.precision, strict=True):
        assert np.isfinite(xi_k).all() and np.isfinite(w_k).all()
        lam = np.linalg.eigvalsh(w_k)
        assert lam.min() >= -1e-10 * max(lam.max(), 1e-300)
    # the control message pulls u towards positive force (goal to the right)
    w_u, xi_u = res.precision[1][0, 0], res.xi[1][0]
    assert w_u > 0 and xi_u / w_u > 0
    # the posterior marginals from the RTS conditioning are finite and PSD
    kw = (
        {"mean": goal, "cov": goal_var * np.eye(2)}
        if form == "moments"
        else {"xi": goal / goal_var, "precision": np.eye(2) / goal_var}
    )
    _, vx, _, vy = condition_joint(stats, **kw)
    for v in (vx, vy):
        assert np.isfinite(v).all()
        assert np.linalg.eigvalsh(v / np.sqrt(np.outer(np.diag(v), np.diag(v)))).min() > -1e-9


def test_small_alpha_breaks_the_force_variance():
    """Why alpha = 1 is the default: RxInfer's alpha = 1e-3 with the 1e12 control prior reports
    an engine-force variance far above the bound 0.04^2 (feasibility study: ~533)."""
    covs = [1e-12 * np.eye(2), np.array([[1e12]])]
    means = [np.array([-0.5, 0.0]), np.zeros(1)]
    small = Unscented(alpha=1e-3).statistics(batched(transition), means, covs)
    good = Unscented().statistics(batched(transition), means, covs)
    assert small.cov_out[1, 1] > 100.0
    assert good.cov_out[1, 1] <= 0.04**2


# ------------------------------------------------------------------ improper results
def test_improper_results_are_counted_and_optionally_projected():
    """A negative centre weight (here beta = -1, so Wc_0 = -1; for d = 1 the residual is
    beta * (second difference)^2 / 4c^2) makes the residual negative; with a tight backward
    message Q + V_b < 0 and the message precision is negative. The exact result is kept and
    flagged by default, clipped on request (1-D: the message becomes flat)."""
    f = batched(np.cos)
    means, covs = [np.array([0.5])], [np.array([[1.0]])]
    xi_b, w_b = np.array([30.0]), np.array([[100.0]])
    exact = Unscented(beta=-1.0)
    res = exact.backward(exact.statistics(f, means, covs), xi=xi_b, precision=w_b)
    assert res.improper == (True,) and res.n_improper == 1 and not res.projected
    assert res.precision[0][0, 0] < 0
    proj = Unscented(beta=-1.0, project_improper=True)
    res_p = proj.backward(proj.statistics(f, means, covs), xi=xi_b, precision=w_b)
    assert res_p.improper == (True,) and res_p.n_improper == 1 and res_p.projected
    assert not res_p.precision[0].any() and not res_p.xi[0].any()  # 1-D: becomes flat


def test_project_proper_clips_negative_eigenvalues():
    q = np.array([[np.cos(0.3), -np.sin(0.3)], [np.sin(0.3), np.cos(0.3)]])
    w = q @ np.diag([2.0, -1.0]) @ q.T
    mean_kept = 1.5
    xi = q @ np.array([2.0 * mean_kept, 4.0])
    xi_p, w_p = project_proper(xi, w)
    assert np.allclose(w_p, 2.0 * np.outer(q[:, 0], q[:, 0]), atol=1e-14)
    assert np.allclose(xi_p, 2.0 * mean_kept * q[:, 0], atol=1e-14)
    assert np.allclose(
        Gaussian.from_canonical(xi, w, allow_improper=True).project_proper().precision,
        w_p,
        atol=1e-14,
    )


# ------------------------------------------------------------------ sigma points, scaled sqrt
def test_scaled_sqrt_handles_extreme_scales_singular_and_zero_variance():
    rng = np.random.default_rng(5)
    corr = np.array([[1.0, 0.6, -0.3], [0.6, 1.0, 0.2], [-0.3, 0.2, 1.0]])
    sd = np.array([1e-6, 1e6, 1.0])
    v = corr * np.outer(sd, sd)
    s, root, root_inv_t, _, regular = scaled_sqrt(v)
    assert regular
    back = np.outer(s, s) * (root @ root.T)
    assert np.abs(back - v).max() <= 1e-14 * np.abs(v).max()
    assert np.abs(back / np.outer(sd, sd) - corr).max() < 1e-14  # relative per entry
    assert np.allclose(root_inv_t.T @ root, np.eye(3), atol=1e-12)
    # singular PSD (rank 1): exact eigen root, no jitter
    x = rng.standard_normal(3) * np.array([1e-3, 1.0, 1e3])
    v1 = np.outer(x, x)
    s, root, _, _, regular = scaled_sqrt(v1)
    assert not regular
    assert np.abs(np.outer(s, s) * (root @ root.T) - v1).max() <= 1e-12 * np.abs(v1).max()
    # zero-variance coordinate: exactly zero spread
    v0 = np.diag([2.0, 0.0])
    pts = Unscented().statistics(batched(lambda x: x), [np.zeros(2)], [v0]).points
    assert not pts[:, 1].any()
    with pytest.raises(MessageError, match="positive semi-definite"):
        scaled_sqrt(np.array([[1.0, 2.0], [2.0, 1.0]]))
    with pytest.raises(MessageError, match="negative variance"):
        scaled_sqrt(np.diag([1.0, -1.0]))


def test_sigma_weights_follow_the_formulas():
    ut = Unscented(alpha=0.5, beta=2.0, kappa=1.0)
    st = ut.statistics(batched(lambda x: x), [np.zeros(2)], [np.eye(2)])
    c = 0.25 * 3.0  # alpha^2 (d + kappa)
    assert st.spread == c
    assert np.allclose(st.weights_mean, [1 - 2 / c] + [1 / (2 * c)] * 4)
    assert np.allclose(st.weights_cov[0], 1 - 2 / c + 1 - 0.25 + 2.0)
    assert np.allclose(st.weights_mean @ st.values, st.mean_out)
    dy = st.values - st.mean_out
    assert np.allclose((st.weights_cov[:, None] * dy).T @ dy, st.cov_out)
    assert np.allclose(np.abs(st.points[1:3]), np.sqrt(c) * np.eye(2))


# ------------------------------------------------------------------ linearisation specifics
def test_linearization_finite_difference_and_user_jacobian():
    means = [np.array([0.3, -1.2]), np.array([2.0])]
    covs = [np.diag([0.1, 0.2]), np.array([[0.5]])]

    def f(s, u):
        return np.array([np.tanh(s[0]) * u[0], s[1] ** 2 + np.sin(u[0])])

    def jac(s, u):
        return [
            np.array([[(1 - np.tanh(s[0]) ** 2) * u[0], 0.0], [0.0, 2 * s[1]]]),
            np.array([[np.tanh(s[0])], [np.cos(u[0])]]),
        ]

    fd = Linearization().statistics(f, means, covs)
    exact = Linearization(jacobian=jac).statistics(f, means, covs)
    assert rel_err(fd.slope, exact.slope) < 1e-9
    assert rel_err(fd.cov_out, exact.cov_out) < 1e-9
    assert np.array_equal(exact.mean_out, f(*means))


# ------------------------------------------------------------------ known inverse
@pytest.mark.parametrize("method", METHODS, ids=IDS)
def test_inverse_path_is_exact_for_linear_inverse(method):
    """out = x + 2 z, inverse for x: out - 2 z. Message to x: N(m_b - 2 m_z, V_b + 4 V_z)."""
    inv = batched(lambda out, z: out - 2.0 * z)
    m, v = method.inverse(
        inv, np.array([1.0]), np.array([[0.3]]), [np.array([0.2])], [np.array([[0.1]])]
    )
    assert np.allclose(m, [0.6], rtol=1e-12) and np.allclose(v, [[0.7]], rtol=1e-12)
    g = nonlinear.inverse(method, inv, Gaussian(1.0, 0.3), [Gaussian(0.2, 0.1)])
    assert g.allclose(Gaussian(0.6, 0.7))
    with pytest.raises(MessageError, match="no moment form"):
        nonlinear.inverse(method, inv, Gaussian.flat(1), [Gaussian(0.2, 0.1)])


# ------------------------------------------------------------------ Gaussian wrappers
def test_gaussian_wrappers_match_array_api():
    ut = Unscented()
    g = batched(transition)
    ins = [Gaussian([-0.5, 0.0], 1e-12 * np.eye(2)), Gaussian(0.0, 1e12)]
    stats = nonlinear.statistics(ut, g, ins)
    fwd = nonlinear.forward(stats)
    assert np.array_equal(fwd.mean, stats.mean_out)
    bw = Gaussian.from_canonical([0.5e8, 0.0], 1e8 * np.eye(2))
    msgs, _ = nonlinear.backward(ut, stats, bw)
    ref = ut.backward(stats, xi=bw.xi, precision=bw.precision)
    for m, x, w in zip(msgs, ref.xi, ref.precision, strict=True):
        assert rel_err(m.xi, x) < 1e-9 and rel_err(m.precision, w) < 1e-9
    flat, _ = nonlinear.backward(ut, stats, Gaussian.flat(2))
    assert all(m.is_flat for m in flat)
    # a point mass on the next state pins x_t - v_t = x_{t-1} exactly: a hard constraint on s
    with pytest.raises(MessageError, match="hard constraint"):
        nonlinear.backward(ut, stats, Gaussian.point([0.5, 0.0]))
    with pytest.raises(MessageError, match="input 1"):
        nonlinear.statistics(ut, g, [ins[0], Gaussian.flat(1)])


# ------------------------------------------------------------------ calling protocol, bad f
def counting(f, is_batched):
    calls = []

    def wrapped(*args):
        calls.append(args)
        return f(*args)

    wrapped.batched = is_batched
    return wrapped, calls


@pytest.mark.parametrize("method", METHODS, ids=IDS)
def test_batched_f_is_called_once_for_forward_and_all_backward(method):
    g, calls = counting(transition, True)
    stats = method.statistics(
        g, [np.array([-0.5, 0.0]), np.zeros(1)], [1e-4 * np.eye(2), np.array([[1.0]])]
    )
    nonlinear.forward(stats)
    method.backward(stats, mean=np.array([0.5, 0.0]), cov=1e-4 * np.eye(2))
    method.backward(stats, xi=np.zeros(2), precision=np.eye(2))
    assert len(calls) == 1
    assert [a.shape for a in calls[0]] == [(7, 2), (7, 1)]


def test_unbatched_f_is_called_per_point_with_1d_arrays():
    seen = []

    def f(s, u):
        seen.append((s.shape, u.shape))
        return transition(s, u)

    batched_stats = Unscented().statistics(
        batched(transition), [np.array([-0.5, 0.0]), np.zeros(1)], [1e-4 * np.eye(2), np.eye(1)]
    )
    stats = Unscented().statistics(
        f, [np.array([-0.5, 0.0]), np.zeros(1)], [1e-4 * np.eye(2), np.eye(1)]
    )
    assert seen == [((2,), (1,))] * 7
    assert np.allclose(stats.cov_out, batched_stats.cov_out, rtol=1e-14, atol=0)


def nan_f(x):
    return np.full_like(x, np.nan)


def wrong_shape_f(x):
    return np.zeros((x.shape[0] + 1, 1))


def raising_f(x):
    raise ZeroDivisionError("boom")


@pytest.mark.parametrize("method", METHODS, ids=IDS)
@pytest.mark.parametrize(
    "bad, match",
    [
        (nan_f, r"nan_f.*NaN"),
        (wrong_shape_f, r"wrong_shape_f.*shape"),
        (raising_f, r"raising_f.*ZeroDivisionError.*boom"),
    ],
)
@pytest.mark.parametrize("as_batched", [True, False])
def test_bad_function_raises_message_error_naming_it(method, bad, match, as_batched):
    f = batched(bad) if as_batched else bad
    if bad is wrong_shape_f and not as_batched:
        calls = iter(range(100))

        def f(x):
            return np.zeros(1 + next(calls) % 2)  # inconsistent sizes between points

        match = r"f.*inconsistent"
    with pytest.raises(MessageError, match=match):
        method.statistics(f, [np.zeros(1)], [np.eye(1)])


def test_bad_inputs_raise_message_error():
    ut = Unscented()
    f = batched(np.sin)
    with pytest.raises(MessageError, match="NaN or inf"):
        ut.statistics(f, [np.zeros(1)], [np.array([[np.inf]])])
    with pytest.raises(MessageError, match="does not match"):
        ut.statistics(f, [np.zeros(2)], [np.eye(3)])
    stats = ut.statistics(f, [np.zeros(1)], [np.eye(1)])
    with pytest.raises(MessageError, match="either"):
        backward_messages(stats, xi=np.zeros(1), cov=np.eye(1))
    with pytest.raises(MessageError, match="dimension 1"):
        backward_messages(stats, mean=np.zeros(2), cov=np.eye(2))
    with pytest.raises(MessageError, match="alpha"):
        Unscented(alpha=0.0)
    with pytest.raises(MessageError, match=r"jacobian .*bad_jac"):

        def bad_jac(x):
            return np.zeros(5)

        Linearization(jacobian=bad_jac).statistics(f, [np.zeros(1)], [np.eye(1)])


# ------------------------------------------------------------------ compiled small-node path
def _spd_scaled(rng, sd):
    """Random correlation matrix scaled by standard deviations ``sd`` (any magnitudes)."""
    corr = random_spd(rng, len(sd))
    dinv = 1.0 / np.sqrt(np.diag(corr))
    return corr * np.outer(dinv, dinv) * np.outer(sd, sd)


def _small_cases():
    """(label, method, f, means, covs, backward kwargs): the Mountain Car node in the agent's
    regime (state variances 1e-4..1e-12, control 1e12, goal variance 1e8 / 1e-8 plus transition
    noise 1e-4, moment and canonical form), a nonlinear f with 1 to 4 inputs, linearisation,
    and a negative centre weight (kernel moments, numpy conditioning)."""
    rng = np.random.default_rng(7)
    g = batched(transition)
    cases = []
    for sd_s in (1e-2, 1e-6):
        for goal_var in (1e8, 1e-8):
            v_b = (goal_var + 1e-4) * np.eye(2)
            m_b = np.array([0.5, 0.0])
            means = [np.array([-0.5, 0.01]), np.zeros(1)]
            covs = [_spd_scaled(rng, [sd_s, 2 * sd_s]), np.array([[1e12]])]
            cases.append(
                (
                    f"car-{sd_s}-{goal_var}-mom",
                    Unscented(),
                    g,
                    means,
                    covs,
                    {"mean": m_b, "cov": v_b},
                )
            )
            w_b = np.linalg.inv(v_b)
            cases.append(
                (
                    f"car-{sd_s}-{goal_var}-can",
                    Unscented(),
                    g,
                    means,
                    covs,
                    {"xi": w_b @ m_b, "precision": w_b},
                )
            )

    @batched
    def h(*xs):
        z = np.concatenate(xs, axis=-1)
        return np.stack(
            [np.sin(z.sum(-1)), np.tanh(z[..., 0]) * z[..., -1] + z[..., 0], np.cos(z[..., -1])], -1
        )[..., : 2 + (z.shape[-1] > 2)]

    for sizes in [(1,), (2,), (2, 1), (1, 1, 1, 1), (3, 1), (2, 2)]:
        means = [0.3 * rng.standard_normal(k) for k in sizes]
        covs = [_spd_scaled(rng, 10.0 ** rng.uniform(-6, 3, k)) for k in sizes]
        p = 2 + (sum(sizes) > 2)
        v_b = random_spd(rng, p, 0.05, 0.5)
        kw = {"mean": rng.standard_normal(p), "cov": v_b}
        cases.append((f"h-{sizes}", Unscented(), h, means, covs, kw))
        cases.append((f"h-{sizes}-lin", Linearization(), h, means, covs, kw))
        cases.append((f"h-{sizes}-alpha", Unscented(alpha=0.5), h, means, covs, kw))
    return cases


SMALL_CASES = _small_cases()


@pytest.mark.skipif(not small.AVAILABLE, reason="numba not installed")
@pytest.mark.parametrize("case", SMALL_CASES, ids=[c[0] for c in SMALL_CASES])
def test_compiled_small_path_matches_numpy_path(monkeypatch, case):
    """The compiled kernels for small nodes and the numpy code are the same algorithm: every
    statistic and backward message agrees to rounding (relative 1e-12 of the largest entry),
    also at variances 1e-12..1e12 where the plain (non-square-root) form fails."""
    _, method, f, means, covs, kw = case
    fast = method.statistics(f, means, covs)
    fast_bw = method.backward(fast, **kw)
    monkeypatch.setattr(small, "ENABLED", False)
    slow = method.statistics(f, means, covs)
    slow_bw = method.backward(slow, **kw)
    for name in ("mean_in", "cov_in", "mean_out", "cov_out", "cross", "slope", "factors"):
        assert rel_err(getattr(fast, name), getattr(slow, name)) < 1e-12, name
    assert np.array_equal(fast.owner, slow.owner) and np.array_equal(fast.signs, slow.signs)
    assert fast_bw.improper == slow_bw.improper
    for a, b in zip(fast_bw.xi + fast_bw.precision, slow_bw.xi + slow_bw.precision, strict=True):
        assert a.shape == b.shape and rel_err(a, b) < 1e-12


@pytest.mark.skipif(not small.AVAILABLE, reason="numba not installed")
def test_mountain_car_node_takes_the_compiled_path(monkeypatch):
    """The agent's transition node (d = 3, p = 2) runs one kernel per step; a singular backward
    covariance (point mass) falls back to the numpy path, which reports the hard constraint."""
    calls = []
    for name in ("stack_sigma_points", "ut_moments", "backward_rooted"):
        kernel = getattr(small, name)
        monkeypatch.setattr(small, name, lambda *a, _k=kernel, _n=name: calls.append(_n) or _k(*a))
    ut = Unscented()
    stats = nonlinear.statistics(
        ut, batched(transition), [Gaussian([-0.5, 0.0], 1e-12 * np.eye(2)), Gaussian(0.0, 1e12)]
    )
    nonlinear.backward(ut, stats, Gaussian([0.5, 0.0], (1e-8 + 1e-4) * np.eye(2)))
    assert calls == ["stack_sigma_points", "ut_moments", "backward_rooted"]
    with pytest.raises(MessageError, match="hard constraint"):
        nonlinear.backward(ut, stats, Gaussian.point([0.5, 0.0]))


@pytest.mark.parametrize("goal_var", [1e8, 1e-8])
@pytest.mark.parametrize("form", ["moments", "canonical"])
def test_agent_regime_numpy_path(monkeypatch, goal_var, form):
    """The numpy path (no compiled kernels) passes the agent-regime checks too."""
    monkeypatch.setattr(small, "ENABLED", False)
    test_agent_regime_gives_finite_psd_messages(goal_var, form)
    test_gaussian_wrappers_match_array_api()
