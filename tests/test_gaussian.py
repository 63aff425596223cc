"""Tests of rxspike.gaussian.Gaussian and rxspike.linalg.

Tolerances. Algorithms work on diagonally scaled matrices, so errors are governed by the condition
number ``kappa`` of the *correlation* matrix ``C = S^-1 V S^-1`` (not by the spread of variances,
which here is 1e-12..1e12). A backward-stable inversion perturbs the scaled matrix by O(d eps),
so forms compared after inversions agree to ``TOL_C * d * kappa * eps`` in scaled units (entry
(i, j) of a matrix relative to ``sqrt(A_ii A_jj)``, a mean entry relative to its standard
deviation plus its magnitude). ``TOL_C = 200`` is a safety constant for the few chained
operations in each check.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st

from rxspike.errors import MessageError
from rxspike.gaussian import Gaussian

EPS = np.finfo(float).eps
TOL_C = 200.0
SETTINGS = settings(max_examples=60, deadline=None)


# ---------------------------------------------------------------- generators / metrics
def random_cov(rng: np.random.Generator, d: int, log_sd: np.ndarray, kappa: float) -> np.ndarray:
    """Covariance with standard deviations 10**log_sd and correlation condition <= ~kappa."""
    q, _ = np.linalg.qr(rng.standard_normal((d, d)))
    lam = np.geomspace(1.0, 1.0 / kappa, d)
    c = (q * lam) @ q.T
    dc = np.sqrt(np.diagonal(c))
    c = c / np.multiply.outer(dc, dc)
    sd = 10.0**log_sd
    return c * np.multiply.outer(sd, sd)


def scaled_inv(a: np.ndarray) -> np.ndarray:
    """Oracle inverse: numpy's LU inverse of the correlation matrix, rescaled."""
    s = np.sqrt(np.diagonal(a))
    return np.linalg.inv(a / np.multiply.outer(s, s)) / np.multiply.outer(s, s)


def corr_cond(a: np.ndarray) -> float:
    s = np.sqrt(np.abs(np.diagonal(a)))
    return float(np.linalg.cond(a / np.multiply.outer(s, s)))


@st.composite
def gaussians(draw, d=None, log_sd=(-6.0, 6.0), kappa_max=1e3):
    """Random proper Gaussian with variances 1e-12..1e12 and bounded correlation condition."""
    d = draw(st.integers(1, 3)) if d is None else d
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    lsd = rng.uniform(*log_sd, size=d)
    kappa = 10.0 ** rng.uniform(0.0, math.log10(kappa_max))
    V = random_cov(rng, d, lsd, kappa)
    m = 10.0**lsd * rng.uniform(-5.0, 5.0, size=d)
    return Gaussian(m, V)


def scaled_err(a_loc, a_mat, b_loc, b_mat, scale_mat=None) -> float:
    """Largest scaled difference (see module docstring)."""
    ref = b_mat if scale_mat is None else scale_mat
    s = np.sqrt(np.abs(np.diagonal(ref)))
    e_mat = np.abs(a_mat - b_mat) / np.multiply.outer(s, s)
    e_loc = np.abs(a_loc - b_loc) / (s + np.abs(b_loc))
    return float(max(e_mat.max(), e_loc.max()))


def moment_err(a: Gaussian, b: Gaussian) -> float:
    return scaled_err(a.mean, a.cov, b.mean, b.cov)


def canon_err(a: Gaussian, b: Gaussian, scale_mat=None) -> float:
    return scaled_err(a.xi, a.precision, b.xi, b.precision, scale_mat)


def tol(d: int, *covs: np.ndarray) -> float:
    kappa = max(corr_cond(c) for c in covs)
    return TOL_C * d * kappa * EPS


# ---------------------------------------------------------------- algebra properties
@SETTINGS
@given(gaussians())
def test_moment_canonical_round_trip(g):
    back = Gaussian.from_canonical(g.xi, g.precision)
    assert moment_err(back, g) <= tol(g.dim, g.cov)
    # precision really is the inverse (scaled residual of V W - I)
    s = np.sqrt(np.diagonal(g.cov))
    resid = (g.cov @ g.precision - np.eye(g.dim)) * s[None, :] / s[:, None]
    assert np.abs(resid).max() <= tol(g.dim, g.cov)


def test_round_trip_extreme_diagonal():
    g = Gaussian([1e-6, 2e6, 0.5], np.diag([1e-12, 1e12, 1.0]))
    np.testing.assert_allclose(g.precision, np.diag([1e12, 1e-12, 1.0]), rtol=1e-14)
    back = Gaussian.from_canonical(g.xi, g.precision)
    np.testing.assert_allclose(back.cov, g.cov, rtol=1e-12, atol=0)
    np.testing.assert_allclose(back.mean, g.mean, rtol=1e-12, atol=0)


@SETTINGS
@given(st.integers(1, 3).flatmap(lambda d: st.tuples(gaussians(d), gaussians(d))))
def test_product_commutative_and_matches_closed_form(pair):
    a, b = pair
    ab, ba = a * b, b * a
    assert canon_err(ab, ba) == 0.0  # natural parameters add: exactly commutative
    Wa, Wb = scaled_inv(a.cov), scaled_inv(b.cov)
    W = Wa + Wb
    xi = Wa @ a.mean + Wb @ b.mean
    ref = Gaussian.from_canonical(xi, (W + W.T) / 2)
    assert canon_err(ab, ref) <= tol(a.dim, a.cov, b.cov)
    assert moment_err(ab, ref) <= tol(a.dim, a.cov, b.cov, ab.cov) * 10


@SETTINGS
@given(st.integers(1, 3).flatmap(lambda d: st.tuples(gaussians(d), gaussians(d))))
def test_product_of_moment_forms_is_commutative_to_the_last_bit(pair):
    a, b = pair
    tied = Gaussian(b.mean, a.cov)  # every variance ties: the anchor is the smaller mean
    for other in (b, tied):
        ab, ba = a * other, other * a
        np.testing.assert_array_equal(ab.mean, ba.mean)
        np.testing.assert_array_equal(ab.cov, ba.cov)


def test_product_of_moment_forms_whose_means_differ_beyond_float64():
    # m_a - m_b overflows, the product does not: N(0, I / 2)
    a, b = Gaussian([1e308, 1.0], np.eye(2)), Gaussian([-1e308, -1.0], np.eye(2))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        p = a * b
        np.testing.assert_array_equal(p.mean, [0.0, 0.0])
    np.testing.assert_array_equal(p.cov, np.eye(2) / 2)


@SETTINGS
@given(st.integers(1, 3).flatmap(lambda d: st.tuples(gaussians(d), gaussians(d), gaussians(d))))
def test_product_associative(triple):
    a, b, c = triple
    left, right = (a * b) * c, a * (b * c)
    t = tol(a.dim, a.cov, b.cov, c.cov)
    assert canon_err(left, right) <= t
    assert moment_err(left, right) <= t * corr_cond(left.cov)


@SETTINGS
@given(st.integers(1, 3).flatmap(lambda d: st.tuples(gaussians(d), gaussians(d))))
def test_division_undoes_product(pair):
    a, b = pair
    q = (a * b) / b
    # subtraction error is eps * (|W_a| + |W_b|) entry-wise, so scale by W_a + W_b diagonals
    scale = np.diag(np.diagonal(a.precision) + np.diagonal(b.precision))
    assert canon_err(q, a, scale_mat=scale) <= tol(a.dim, a.cov, b.cov)


@SETTINGS
@given(gaussians())
def test_flat_is_identity(g):
    f = Gaussian.flat(g.dim)
    assert (g * f) is g and (f * g) is g
    gc = Gaussian.from_canonical(g.xi, g.precision)
    prod = gc * f
    assert np.array_equal(prod.xi, gc.xi) and np.array_equal(prod.precision, gc.precision)
    assert (g / f) is g


# ---------------------------------------------------------------- special messages
def test_point_mass_products():
    p = Gaussian.point([1.0, -2.0])
    g = Gaussian([0.0, 0.0], [[2.0, 0.3], [0.3, 1.0]])
    improper = Gaussian.from_canonical([1.0, 0.0], [[-1.0, 0.0], [0.0, 2.0]], allow_improper=True)
    for other in (g, Gaussian.flat(2), improper, Gaussian.from_canonical(g.xi, g.precision)):
        for prod in (p * other, other * p):
            assert prod.is_point
            np.testing.assert_array_equal(prod.mean, [1.0, -2.0])
            np.testing.assert_array_equal(prod.cov, np.zeros((2, 2)))
    assert (p * Gaussian.point([1.0, -2.0])).is_point
    with pytest.raises(MessageError, match="different point masses"):
        p * Gaussian.point([1.0, -1.0])
    with pytest.raises(MessageError, match="point mass"):
        _ = p.precision
    with pytest.raises(MessageError, match="divide by a point mass"):
        g / p
    assert p.entropy() == -math.inf


def test_flat_message_has_no_moments():
    f = Gaussian.flat(2)
    assert f.is_flat and f.is_proper and not f.is_normalizable and not f.has_moments
    with pytest.raises(MessageError, match="flat"):
        _ = f.mean
    with pytest.raises(MessageError, match="flat"):
        f.sample(np.random.default_rng(0))
    assert (Gaussian.point([3.0, 4.0]) * f).is_point
    with pytest.raises(MessageError, match="positive integer"):
        Gaussian.flat(0)


def test_partly_flat_times_proper_matches_limit():
    # precision diag(2, 0): flat along x2. Oracle: replace the 0 by a tiny precision.
    pf = Gaussian.from_canonical([1.0, 0.0], [[2.0, 0.0], [0.0, 0.0]])
    assert pf.is_proper and not pf.has_moments
    with pytest.raises(MessageError, match="partly flat"):
        _ = pf.cov
    g = Gaussian([0.5, -1.0], [[1.0, 0.4], [0.4, 2.0]])
    prod = pf * g
    W = np.array([[2.0, 0.0], [0.0, 0.0]]) + np.linalg.inv(g.cov)
    m = np.linalg.solve(W, np.array([1.0, 0.0]) + np.linalg.solve(g.cov, g.mean))
    np.testing.assert_allclose(prod.mean, m, rtol=1e-12)
    np.testing.assert_allclose(prod.cov, np.linalg.inv(W), rtol=1e-12)


@pytest.mark.parametrize("scale", [1e-12, 1.0, 1e12])
def test_degenerate_covariance_products(scale):
    # V1 rank one (x1 = x2 exactly); oracle: V1 - V1 (V1+V2)^-1 V1 and matching mean
    V1 = scale * np.array([[1.0, 1.0], [1.0, 1.0]])
    V2 = scale * np.array([[2.0, 0.5], [0.5, 1.0]])
    m1, m2 = np.sqrt(scale) * np.array([1.0, 1.0]), np.sqrt(scale) * np.array([0.0, 3.0])
    a = Gaussian(m1, V1)
    assert not a.has_canonical and a.is_proper and a.is_normalizable
    K = V1 @ np.linalg.inv(V1 + V2)
    V_ref = V1 - K @ V1
    m_ref = m1 + K @ (m2 - m1)
    for b in (
        Gaussian(m2, V2),
        Gaussian.from_canonical(np.linalg.solve(V2, m2), np.linalg.inv(V2)),
    ):
        for prod in (a * b, b * a):
            np.testing.assert_allclose(prod.cov, V_ref, rtol=1e-9, atol=1e-12 * scale)
            np.testing.assert_allclose(prod.mean, m_ref, rtol=1e-9, atol=1e-12 * np.sqrt(scale))
            assert abs(prod.mean[0] - prod.mean[1]) <= 1e-12 * np.sqrt(scale)  # stays on support
    # degenerate * degenerate sharing no deterministic direction
    b = Gaussian(m2, scale * np.array([[1.0, -1.0], [-1.0, 1.0]]))  # x1 + x2 fixed
    prod = a * b
    np.testing.assert_allclose(prod.cov, np.zeros((2, 2)), atol=1e-12 * scale)
    target = (m2[0] + m2[1]) / 2  # x1 = x2 and x1 + x2 = sum(m2)
    np.testing.assert_allclose(prod.mean, [target, target], rtol=1e-9)
    with pytest.raises(MessageError, match="common"):
        a * Gaussian(m2, V1)


def test_degenerate_times_partly_flat_kalman_form():
    a = Gaussian([1.0, 1.0], [[1.0, 1.0], [1.0, 1.0]])  # x1 = x2 ~ N(1, 1)
    pf = Gaussian.from_canonical([3.0, 0.0], [[1.0, 0.0], [0.0, 0.0]])  # x1 ~ N(3, 1), x2 flat
    prod = a * pf
    # along the line x1 = x2 = t: N(t; 1, 1) N(t; 3, 1) = N(t; 2, 1/2)
    np.testing.assert_allclose(prod.mean, [2.0, 2.0], rtol=1e-12)
    np.testing.assert_allclose(prod.cov, 0.5 * np.ones((2, 2)), rtol=1e-12)
    bad = Gaussian.from_canonical([0.0, 0.0], [[-2.0, 0.0], [0.0, 0.0]], allow_improper=True)
    with pytest.raises(MessageError, match="not normalisable"):
        _ = a * bad


def test_improper_division_and_projection():
    marginal = Gaussian([0.0, 1.0], [[1.0, 0.2], [0.2, 0.5]])
    forward = Gaussian([0.3, 0.0], [[0.5, 0.0], [0.0, 4.0]])  # more precise in x1
    q = marginal / forward
    assert not q.is_proper and not q.is_normalizable and not q.has_moments
    with pytest.raises(MessageError, match="improper"):
        _ = q.mean
    # the exact natural-parameter difference is kept
    np.testing.assert_allclose(q.precision, marginal.precision - forward.precision, rtol=1e-12)
    # multiplying back gives the marginal, although q is improper
    back = q * forward
    assert back.allclose(marginal, rtol=1e-12)
    p = q.project_proper()
    assert p.is_proper
    lam_q = np.linalg.eigvalsh(q.precision)
    lam_p = np.linalg.eigvalsh(p.precision)
    assert lam_p.min() >= -1e-12 * np.abs(lam_q).max()
    # positive eigen-directions kept unchanged
    np.testing.assert_allclose(lam_p.max(), lam_q.max(), rtol=1e-12)
    assert marginal.project_proper() is marginal


# ---------------------------------------------------------------- densities and sampling
def _scaled_logpdf(mean, cov, x):
    """Oracle in the correlation-scaled form (accurate to ~kappa(corr) * eps, kappa <= 1e2 here):
    log N(x | m, V) with V = S R S, S = diag(sqrt(diag V))."""
    s = np.sqrt(np.diag(cov))
    corr = cov / np.outer(s, s)
    z = (np.atleast_2d(x) - mean) / s
    quad = np.einsum("ij,ij->i", z @ np.linalg.inv(corr), z)
    logdet = 2.0 * np.log(s).sum() + np.linalg.slogdet(corr)[1]
    return -0.5 * (quad + logdet + mean.size * np.log(2.0 * np.pi)), logdet


@SETTINGS
@given(gaussians(log_sd=(-2.0, 2.0), kappa_max=1e2))
def test_logpdf_and_entropy_vs_scipy(g):
    ref = scipy.stats.multivariate_normal(g.mean, g.cov)
    rng = np.random.default_rng(1)
    x = g.mean + rng.standard_normal((5, g.dim)) * np.sqrt(g.var)
    oracle, logdet = _scaled_logpdf(g.mean, g.cov, x)
    np.testing.assert_allclose(g.logpdf(x), oracle, rtol=1e-9, atol=1e-9)
    assert math.isclose(g.logpdf(x[0]), oracle[0], rel_tol=1e-9, abs_tol=1e-9)
    entropy = 0.5 * (logdet + g.dim * (1.0 + np.log(2.0 * np.pi)))
    assert math.isclose(g.entropy(), entropy, rel_tol=1e-9, abs_tol=1e-9)
    gc = Gaussian.from_canonical(g.xi, g.precision)
    assert math.isclose(gc.entropy(), entropy, rel_tol=1e-9, abs_tol=1e-9)
    # scipy factors the unscaled covariance: its own error grows with the full condition number
    tol = max(1e-9, 100.0 * np.linalg.cond(g.cov) * np.finfo(float).eps)
    np.testing.assert_allclose(g.logpdf(x), ref.logpdf(x), rtol=tol, atol=tol)
    assert math.isclose(g.entropy(), float(ref.entropy()), rel_tol=tol, abs_tol=tol)


def test_logpdf_entropy_extreme_scales_vs_univariate():
    sd = np.array([1e-6, 1.0, 1e6])
    g = Gaussian([1e-6, 0.0, -3e6], np.diag(sd**2))
    x = np.array([2e-6, 0.5, 1e6])
    ref = scipy.stats.norm(g.mean, sd)
    assert math.isclose(g.logpdf(x), float(ref.logpdf(x).sum()), rel_tol=1e-12)
    assert math.isclose(g.entropy(), float(ref.entropy().sum()), rel_tol=1e-12)


def test_sampling_moments_monte_carlo():
    V = np.array([[2.0, -0.6, 0.1], [-0.6, 1.0, 0.2], [0.1, 0.2, 0.5]])
    g = Gaussian([1.0, -2.0, 0.5], V)
    n = 200_000
    x = g.sample(np.random.default_rng(42), size=n)
    assert x.shape == (n, 3)
    se = np.sqrt(np.diagonal(V) / n)
    assert (np.abs(x.mean(0) - g.mean) < 5 * se).all()
    # sample covariance entries have standard error sqrt((V_ii V_jj + V_ij^2) / n)
    se_cov = np.sqrt((np.outer(np.diagonal(V), np.diagonal(V)) + V**2) / n)
    assert (np.abs(np.cov(x.T) - V) < 5 * se_cov).all()
    assert g.sample(7).shape == (3,)
    assert np.array_equal(g.sample(np.random.default_rng(3)), g.sample(np.random.default_rng(3)))


def test_sampling_degenerate_stays_on_support():
    g = Gaussian([1.0, 1.0], [[1.0, 1.0], [1.0, 1.0]])
    x = g.sample(np.random.default_rng(0), size=(100, 2))
    assert x.shape == (100, 2, 2)
    np.testing.assert_allclose(x[..., 0], x[..., 1], atol=1e-12)
    assert abs(x[..., 0].std() - 1.0) < 0.15
    with pytest.raises(MessageError, match="singular"):
        g.logpdf([1.0, 1.0])
    assert g.entropy() == -math.inf


# ---------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("mean", "cov", "match"),
    [
        ([np.nan, 0.0], np.eye(2), "mean is not finite"),
        ([0.0, 0.0], [[1.0, np.inf], [np.inf, 1.0]], "covariance is not finite"),
        ([0.0, 0.0], np.eye(3), r"covariance has shape \(3, 3\), expected \(2, 2\)"),
        ([[0.0, 0.0]], np.eye(2), "mean must be"),
        ([0.0, 0.0], [1.0, 1.0], "np.diag"),
        ([0.0, 0.0], [[1.0, 0.3], [0.0, 1.0]], "not symmetric: max"),
        ([0.0, 0.0], -np.eye(2), "not positive semi-definite: diagonal"),
        ([0.0, 0.0], [[1.0, 2.0], [2.0, 1.0]], "not positive semi-definite: smallest eigenvalue"),
        ([], np.zeros((0, 0)), "empty"),
    ],
)
def test_validation_errors_name_the_check(mean, cov, match):
    with pytest.raises(MessageError, match=match):
        Gaussian(mean, cov)


def test_validation_canonical_and_fast_path():
    with pytest.raises(MessageError, match="precision is not positive semi-definite"):
        Gaussian.from_canonical([0.0, 0.0], [[1.0, 0.0], [0.0, -1.0]])
    g = Gaussian.from_canonical([0.0, 0.0], [[1.0, 0.0], [0.0, -1.0]], allow_improper=True)
    assert not g.is_proper
    with pytest.raises(MessageError, match="weighted mean xi is not finite"):
        Gaussian.from_canonical([np.nan, 0.0], np.eye(2))
    with pytest.raises(MessageError, match="point value is not finite"):
        Gaussian.point([np.inf])
    # validate=False still refuses NaN and symmetrises
    with pytest.raises(MessageError, match="not finite"):
        Gaussian.from_moments(np.array([0.0, np.nan]), np.eye(2), validate=False)
    with pytest.raises(MessageError, match="not finite"):
        Gaussian.from_canonical(np.zeros(3), np.full((3, 3), np.nan), validate=False)
    f = Gaussian.from_moments(np.zeros(2), np.array([[1.0, 0.2], [0.4, 1.0]]), validate=False)
    np.testing.assert_allclose(f.cov, [[1.0, 0.3], [0.3, 1.0]], rtol=1e-15)
    assert f.cov[0, 1] == f.cov[1, 0]
    # tiny asymmetry relative to the largest entry passes validation
    Gaussian([0.0, 0.0], [[1e12, 1.0], [1.0 + 1e-4, 1.0]])
    with pytest.raises(MessageError, match="dimensions 2 and 1"):
        Gaussian([0.0, 0.0], np.eye(2)) * Gaussian(0.0, 1.0)


def test_immutable_and_scalar_construction():
    g = Gaussian(2.0, 4.0)
    assert g.dim == 1 and g.mean.shape == (1,) and g.cov.shape == (1, 1)
    np.testing.assert_array_equal(g.var, [4.0])
    with pytest.raises(ValueError, match="read-only"):
        g.mean[0] = 1.0
    with pytest.raises(AttributeError):
        g.extra = 1  # __slots__
    assert "Gaussian(mean=[2.0]" in repr(g)
    assert repr(Gaussian.flat(2)) == "Gaussian.flat(2)"


def test_allclose_scaled_comparison():
    a = Gaussian([0.0, 1e6], np.diag([1e-12, 1e12]))
    b = Gaussian([1e-16, 1e6 + 1e-4], np.diag([1e-12 * (1 + 1e-11), 1e12]))
    assert a.allclose(b, rtol=1e-9)
    c = Gaussian([1e-3, 1e6], np.diag([1e-12, 1e12]))  # mean off by 1e9 standard deviations
    assert not a.allclose(c, rtol=1e-9)
    assert a.allclose(Gaussian.from_canonical(a.xi, a.precision), rtol=1e-12)
    assert not a.allclose(Gaussian.flat(2))
    assert Gaussian.flat(2).allclose(Gaussian.flat(2))


# ---------------------------------------------------------------- linalg
def _allclose_oracle(a: Gaussian, b: Gaussian, rtol: float, atol: float) -> bool:
    """The documented criterion, evaluated with numpy in moment form."""
    s = np.sqrt(np.maximum(np.abs(np.diag(a.cov)), np.abs(np.diag(b.cov))))
    loc_ok = np.abs(a.mean - b.mean) <= atol + rtol * (np.maximum(abs(a.mean), abs(b.mean)) + s)
    mat_ok = np.abs(a.cov - b.cov) <= atol + rtol * np.outer(s, s)
    return bool(loc_ok.all() and mat_ok.all())


@pytest.mark.parametrize("d", [1, 2, 3])
def test_allclose_small_dimension_fast_path_matches_oracle(d):
    rng = np.random.default_rng(11 + d)
    rtol = 1e-6
    agree = {True: 0, False: 0}
    for _ in range(300):
        L = rng.standard_normal((d, d))
        V = L @ L.T + 0.1 * np.eye(d)
        m = rng.standard_normal(d) * 10.0 ** rng.integers(-3, 4)
        a = Gaussian(m, V)
        # perturbations straddling the tolerance (about 0.3 to 3 times rtol, relative)
        scale = rtol * 10.0 ** rng.uniform(-0.5, 0.5)
        dm = scale * (np.abs(m) + np.sqrt(np.diag(V))) * rng.choice([-1.0, 0.0, 1.0], d)
        E = rng.choice([-1.0, 0.0, 1.0], (d, d))
        dV = scale * np.sqrt(np.outer(np.diag(V), np.diag(V))) * (E + E.T) / 2
        b = Gaussian(m + dm, V + dV)
        expected = _allclose_oracle(a, b, rtol, 0.0)
        assert a.allclose(b, rtol=rtol) == expected
        agree[expected] += 1
    assert agree[True] > 20 and agree[False] > 20  # both outcomes were exercised


def test_two_dimensional_conversions_match_numpy_inverse():
    rng = np.random.default_rng(5)
    for _ in range(50):
        L = rng.standard_normal((2, 2))
        V = L @ L.T + 1e-3 * np.eye(2)
        m = rng.standard_normal(2)
        g = Gaussian(m, V)
        W = np.linalg.inv(V)
        np.testing.assert_allclose(g.precision, W, rtol=1e-9, atol=1e-12 * np.abs(W).max())
        np.testing.assert_allclose(g.xi, W @ m, rtol=1e-9, atol=1e-12 * np.abs(W @ m).max())
        h = Gaussian.from_canonical(W @ m, W)
        np.testing.assert_allclose(h.cov, V, rtol=1e-9, atol=1e-12 * np.abs(V).max())
        np.testing.assert_allclose(h.mean, m, rtol=1e-9, atol=1e-12 * np.abs(m).max())
        assert not g.xi.flags.writeable and not h.cov.flags.writeable


def test_point_mass_outside_a_degenerate_support_is_an_error():
    """N(0, diag(1, 0)) pins x1 = 0; a point with x1 = 5 has zero product with it."""
    g = Gaussian([0.0, 0.0], np.diag([1.0, 0.0]))
    assert (g * Gaussian.point([0.3, 0.0])).is_point
    with pytest.raises(MessageError, match="support"):
        g * Gaussian.point([0.3, 5.0])
    line = Gaussian([0.0, 0.0], np.ones((2, 2)))  # supported on x0 = x1
    np.testing.assert_array_equal((Gaussian.point([2.0, 2.0]) * line).mean, [2.0, 2.0])
    with pytest.raises(MessageError, match="support"):
        Gaussian.point([2.0, 2.1]) * line


@pytest.mark.parametrize(
    ("cov", "match"),
    [
        ([[0.0, 1e-3], [1e-3, 1e12]], "zero variance needs a zero row"),
        ([[1e-12, 5e-4], [-5e-4, 1e12]], "not symmetric"),  # asymmetric at the 1e-12 scale
    ],
)
def test_validation_at_mixed_scales(cov, match):
    with pytest.raises(MessageError, match=match):
        Gaussian([0.0, 0.0], cov)


@pytest.mark.parametrize("d", [1, 2, 3, 4])
def test_a_message_loaded_into_a_slot_and_viewed_is_the_same_message(d: int) -> None:
    """``_load`` then ``_view`` (how kernels read and make messages) keep the forms, the flags
    and the native form of every kind of message; a viewed message is copied as one block. A
    form neither stored is made by the kernel for the view and by numpy for the message: the
    same to rounding."""
    from rxspike._kernels import slot_size
    from rxspike.gaussian.slots import _load, _view

    rng = np.random.default_rng(21 + d)
    F = rng.normal(size=(d, d))
    S = F @ F.T + 1e-2 * np.eye(d)
    messages = [
        Gaussian(rng.normal(size=d), S),
        Gaussian.from_canonical(rng.normal(size=d), S),
        Gaussian.point(rng.normal(size=d)),
        Gaussian.flat(d),
    ]
    size = slot_size(d)
    for g in messages:
        arena = np.full(2 * size, np.nan)
        _load(arena, 0, g)
        arena.setflags(write=False)
        view = _view(arena, 0, d)
        again = np.full(size, np.nan)
        _load(again, 0, view)  # the block copy
        np.testing.assert_array_equal(again, arena[:size])
        assert (view.is_point, view.is_flat, view.native_form) == (
            g.is_point,
            g.is_flat,
            g.native_form,
        )
        stored = (g._mom is True, g._can is True)
        assert (view.has_moments, view.has_canonical) == (g.has_moments, g.has_canonical)
        for (has, made), names in zip(
            ((g.has_moments, not stored[0]), (g.has_canonical, not stored[1])),
            (("mean", "cov"), ("xi", "precision")),
            strict=True,
        ):
            for name in names if has else ():
                got, want = getattr(view, name), getattr(g, name)
                if made:
                    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-15)
                else:
                    np.testing.assert_array_equal(got, want)
