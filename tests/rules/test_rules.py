"""Tests of the pure message-passing rules in rxspike.rules against independent oracles.

Oracles: dense joint-Gaussian conditioning computed here with numpy (posterior = forward message
times backward message on an edge), moments of sums, Monte Carlo with seeded generators, and a
textbook Kalman filter. Deterministic oracles are compared at rtol 1e-9 (the test problems have
condition numbers below 1e3, so the expected error is ~1e-13); Monte Carlo at 5 standard errors.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rxspike.errors import MessageError
from rxspike.gaussian import Gaussian
from rxspike.linalg import as_covariance, as_matrix, as_vector
from rxspike.rules import (
    addition,
    equality,
    gaussian_node,
    linear,
    linear_gaussian,
)

RTOL = 1e-9


def rand_cov(rng: np.random.Generator, d: int, scale: float = 1.0) -> np.ndarray:
    X = rng.standard_normal((d, d + 2))
    return scale * (X @ X.T / (d + 2) + 0.1 * np.eye(d))


def rand_gauss(rng: np.random.Generator, d: int, scale: float = 1.0) -> Gaussian:
    return Gaussian(np.sqrt(scale) * rng.standard_normal(d), rand_cov(rng, d, scale))


def condition(m0, V0, A, b, my, Vy):
    """Posterior of x ~ N(m0, V0) given observation A x + b + e = my, e ~ N(0, Vy)."""
    S = A @ V0 @ A.T + Vy
    K = V0 @ A.T @ np.linalg.inv(S)
    return m0 + K @ (my - A @ m0 - b), V0 - K @ A @ V0


def assert_moments(g: Gaussian, mean, cov, rtol=RTOL, atol=1e-12):
    scale = max(1.0, float(np.abs(cov).max()))
    np.testing.assert_allclose(g.mean, mean, rtol=rtol, atol=atol * scale)
    np.testing.assert_allclose(g.cov, cov, rtol=rtol, atol=atol * scale)


# ---------------------------------------------------------------- equality
def test_equality_outbound():
    rng = np.random.default_rng(0)
    msgs = [rand_gauss(rng, 2) for _ in range(5)]
    msgs[2] = Gaussian.flat(2)
    W = sum(np.linalg.inv(m.cov) for m in msgs if not m.is_flat)
    xi = sum(np.linalg.solve(m.cov, m.mean) for m in msgs if not m.is_flat)
    out = equality.outbound(*msgs)
    assert_moments(out, np.linalg.solve(W, xi), np.linalg.inv(W))
    with pytest.raises(MessageError, match="at least one"):
        equality.outbound()


# ---------------------------------------------------------------- gaussian node
def test_gaussian_node_forward_backward():
    rng = np.random.default_rng(1)
    g, Sigma = rand_gauss(rng, 3), rand_cov(rng, 3)
    fw = gaussian_node.forward(g, Sigma)
    assert_moments(fw, g.mean, g.cov + Sigma)
    # backward from a point mass: N(y, Sigma)
    bw = gaussian_node.backward(Gaussian.point([1.0, 2.0, 3.0]), Sigma)
    assert_moments(bw, [1.0, 2.0, 3.0], Sigma)
    # and it is the likelihood: prior * bw == conditioning on y = x + e
    m0, V0 = rng.standard_normal(3), rand_cov(rng, 3)
    post = Gaussian(m0, V0) * bw
    assert_moments(
        post, *condition(m0, V0, np.eye(3), np.zeros(3), np.array([1.0, 2.0, 3.0]), Sigma)
    )
    assert gaussian_node.forward(Gaussian.flat(3), Sigma).is_flat
    with pytest.raises(MessageError, match="shape"):
        gaussian_node.forward(g, np.eye(2))


def test_gaussian_node_backward_partly_flat_matches_limit():
    # out message flat along x2; oracle: huge variance along x2 (limit), compared in canonical form
    Sigma = np.array([[0.5, 0.1], [0.1, 0.3]])
    pf = Gaussian.from_canonical([2.0, 0.0], [[4.0, 0.0], [0.0, 0.0]])
    bw = gaussian_node.backward(pf, Sigma)
    assert not bw.has_moments and bw.is_proper
    big = 1e10
    lim = Gaussian([0.5, 0.0], np.diag([0.25, big]))
    ref = Gaussian(lim.mean, lim.cov + Sigma)
    np.testing.assert_allclose(bw.precision, ref.precision, atol=1e-8)
    np.testing.assert_allclose(bw.xi, ref.xi, atol=1e-8)
    # a singular noise covariance (zero noise) is fine too
    same = gaussian_node.backward(pf, np.zeros((2, 2)))
    np.testing.assert_allclose(same.precision, pf.precision, rtol=1e-15)


def test_gaussian_node_improper_inbound():
    Sigma = np.eye(2)
    # mildly improper: W + Sigma^-1 still PD, integral converges -> exact formula
    q = Gaussian.from_canonical([0.0, 1.0], [[-0.5, 0.0], [0.0, 1.0]], allow_improper=True)
    out = gaussian_node.forward(q, Sigma)
    # oracle in precision form: (W^-1 + Sigma)^-1 for the diagonal case, per coordinate
    w = np.array([-0.5, 1.0])
    w_out = 1.0 / (1.0 / w + 1.0)
    np.testing.assert_allclose(np.diagonal(out.precision), w_out, rtol=1e-12)
    np.testing.assert_allclose(out.xi, w_out * np.array([0.0, 1.0]) / w, rtol=1e-12)
    bad = Gaussian.from_canonical([0.0, 0.0], [[-2.0, 0.0], [0.0, 1.0]], allow_improper=True)
    with pytest.raises(MessageError, match="diverges"):
        gaussian_node.forward(bad, Sigma)


# ---------------------------------------------------------------- linear
@settings(max_examples=40, deadline=None)
@given(
    st.integers(1, 3),
    st.integers(1, 3),
    st.integers(0, 2**32 - 1),
    st.sampled_from([1e-6, 1.0, 1e6]),
)
def test_linear_backward_times_prior_is_conditioning(k, d, seed, scale):
    """prior(x) * linear.backward(N(my, Vy)) equals dense conditioning, any A shape."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((k, d))
    b = rng.standard_normal(k)
    m0, V0 = np.sqrt(scale) * rng.standard_normal(d), rand_cov(rng, d, scale)
    my, Vy = rng.standard_normal(k), rand_cov(rng, k, scale)
    post = Gaussian(m0, V0) * linear.backward(Gaussian(my, Vy), A, b)
    m_ref, V_ref = condition(m0, V0, A, b, my, Vy)
    assert_moments(post, m_ref, V_ref, rtol=1e-8, atol=1e-10)


def test_linear_forward_moments_and_monte_carlo():
    rng = np.random.default_rng(2)
    g = rand_gauss(rng, 2)
    A = np.array([[1.0, 2.0], [0.5, -1.0], [3.0, 0.0]])  # 3x2: degenerate out message
    b = np.array([0.1, 0.2, 0.3])
    fw = linear.forward(g, A, b)
    assert_moments(fw, A @ g.mean + b, A @ g.cov @ A.T)
    assert not fw.has_canonical  # rank 2 in 3-D
    x = g.sample(np.random.default_rng(3), size=100_000)
    y = x @ A.T + b
    se = np.sqrt(np.diagonal(fw.cov) / len(y))
    assert (np.abs(y.mean(0) - fw.mean) < 5 * se).all()
    np.testing.assert_allclose(np.cov(y.T), fw.cov, rtol=0.03, atol=0.03 * fw.cov.max())


def test_linear_partly_flat_and_point_cases():
    A = np.array([[2.0, 1.0], [0.0, 1.0]])
    b = np.array([1.0, -1.0])
    A_inv = np.linalg.inv(A)
    # forward of a partly flat message through invertible A: transform the density exactly
    pf = Gaussian.from_canonical([1.0, 0.0], [[2.0, 0.0], [0.0, 0.0]])
    fw = linear.forward(pf, A, b)
    y = np.array([0.3, -0.7])
    x = A_inv @ (y - b)
    # log-density (up to a constant) agrees: -y'Wy/2 + xi'y vs -x'W x/2 + xi'x
    lhs = -0.5 * y @ fw.precision @ y + fw.xi @ y
    rhs = -0.5 * x @ pf.precision @ x + pf.xi @ x
    y0 = np.zeros(2)
    x0 = A_inv @ (y0 - b)
    lhs0 = -0.5 * y0 @ fw.precision @ y0 + fw.xi @ y0
    rhs0 = -0.5 * x0 @ pf.precision @ x0 + pf.xi @ x0
    assert np.isclose(lhs - lhs0, rhs - rhs0, rtol=1e-12)
    assert linear.forward(Gaussian.flat(2), np.array([[1.0, 1.0]])).is_flat
    with pytest.raises(MessageError, match="not invertible"):
        linear.forward(pf, np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]))
    # backward of a point mass through invertible A: the point A^-1 (y - b)
    pt = linear.backward(Gaussian.point(y), A, b)
    assert pt.is_point
    np.testing.assert_allclose(pt.mean, x, rtol=1e-12)
    with pytest.raises(MessageError, match="point mass"):
        linear.backward(Gaussian.point([1.0]), np.array([[1.0, 0.0]]))
    # backward of a partly flat out message through rank-deficient A
    bw = linear.backward(Gaussian.from_canonical([1.0, 0.0], np.diag([1.0, 0.0])), np.ones((2, 2)))
    np.testing.assert_allclose(bw.precision, np.ones((2, 2)), rtol=1e-15)
    np.testing.assert_allclose(bw.xi, [1.0, 1.0], rtol=1e-15)
    with pytest.raises(MessageError, match="shape"):
        linear.forward(pf, np.ones((2, 3)))


# ---------------------------------------------------------------- linear gaussian
def test_linear_gaussian_forward_and_backward():
    rng = np.random.default_rng(4)
    A = rng.standard_normal((2, 3))
    b = rng.standard_normal(2)
    Q = rand_cov(rng, 2)
    g = rand_gauss(rng, 3)
    fw = linear_gaussian.forward(g, A, b, Q)
    assert_moments(fw, A @ g.mean + b, A @ g.cov @ A.T + Q)
    # Monte Carlo of the generative process
    gen = np.random.default_rng(5)
    x = g.sample(gen, size=100_000)
    y = x @ A.T + b + Gaussian(np.zeros(2), Q).sample(gen, size=100_000)
    se = np.sqrt(np.diagonal(fw.cov) / len(y))
    assert (np.abs(y.mean(0) - fw.mean) < 5 * se).all()
    # backward: point mass (Kalman update) and Gaussian out message, vs conditioning
    for my, Vy in (
        (np.array([0.5, -1.0]), np.zeros((2, 2))),
        (rng.standard_normal(2), rand_cov(rng, 2)),
    ):
        out_msg = Gaussian(my, Vy)
        bw = linear_gaussian.backward(out_msg, A, b, Q)
        composed = linear.backward(gaussian_node.backward(out_msg, Q), A, b)
        assert bw.allclose(composed, rtol=1e-14)
        post = g * bw
        assert_moments(post, *condition(g.mean, g.cov, A, b, my, Vy + Q))


def test_linear_gaussian_forward_without_moments():
    rng = np.random.default_rng(6)
    A = rng.standard_normal((2, 2))
    Q = rand_cov(rng, 2)
    fw = linear_gaussian.forward(Gaussian.flat(2), A, None, Q)
    np.testing.assert_allclose(fw.precision, np.zeros((2, 2)), atol=1e-12)
    # partly flat in, non-square A (1x2): compare to the huge-variance limit
    A1 = np.array([[1.0, 0.5]])
    Q1 = np.array([[0.2]])
    pf = Gaussian.from_canonical([1.0, 0.0], np.diag([2.0, 0.0]))
    out = linear_gaussian.forward(pf, A1, np.array([0.3]), Q1)
    # the flat direction maps onto out, so out is flat: no precision and no linear tilt
    # (the non-invertible path computes it as a difference, so zero up to round-off)
    assert out.is_flat or (np.abs(out.precision).max() < 1e-12 and np.abs(out.xi).max() < 1e-12)
    A2 = np.array([[1.0, 0.0]])  # observes only the informative coordinate
    out2 = linear_gaussian.forward(pf, A2, np.array([0.3]), Q1)
    assert_moments(out2, [0.5 + 0.3], [[0.5 + 0.2]])


# ---------------------------------------------------------------- addition
def test_addition_rules_moments_and_monte_carlo():
    rng = np.random.default_rng(7)
    g1, g2, go = rand_gauss(rng, 2), rand_gauss(rng, 2), rand_gauss(rng, 2)
    out = addition.out(g1, g2)
    assert_moments(out, g1.mean + g2.mean, g1.cov + g2.cov)
    gen = np.random.default_rng(8)
    s = g1.sample(gen, size=100_000) + g2.sample(gen, size=100_000)
    se = np.sqrt(np.diagonal(out.cov) / len(s))
    assert (np.abs(s.mean(0) - out.mean) < 5 * se).all()
    np.testing.assert_allclose(np.cov(s.T), out.cov, rtol=0.03, atol=0.03 * out.cov.max())
    assert_moments(addition.in1(go, g2), go.mean - g2.mean, go.cov + g2.cov)
    assert_moments(addition.in2(go, g1), go.mean - g1.mean, go.cov + g1.cov)
    # in1 is the likelihood of x1 given x1 + x2 = y: prior(x1) * in1 == conditioning
    y = np.array([0.4, -0.2])
    post = g1 * addition.in1(Gaussian.point(y), g2)
    assert_moments(post, *condition(g1.mean, g1.cov, np.eye(2), g2.mean, y, g2.cov))
    assert addition.out(Gaussian.flat(2), g2).is_flat


def test_addition_partly_flat_and_errors():
    pf = Gaussian.from_canonical([1.0, 0.0], np.diag([2.0, 0.0]))
    g = Gaussian([1.0, 2.0], np.diag([0.5, 0.1]))
    out = addition.out(pf, g)
    # x1 ~ N(0.5, 0.5) + N(1, 0.5) = N(1.5, 1); x2 flat
    np.testing.assert_allclose(out.precision, np.diag([1.0, 0.0]), atol=1e-15)
    np.testing.assert_allclose(out.xi, [1.5, 0.0], atol=1e-15)
    with pytest.raises(MessageError, match="neither inbound message"):
        addition.out(pf, pf)
    with pytest.raises(MessageError, match="dimensions differ"):
        addition.out(g, Gaussian(0.0, 1.0))


# ---------------------------------------------------------------- parameters
def test_parameter_validators():
    assert as_matrix(2.0, "A").shape == (1, 1)
    assert as_vector(2.0, "b").shape == (1,)
    with pytest.raises(MessageError, match="parameter 'A' has shape"):
        as_matrix(np.ones((2, 3)), "A", shape=(2, 2))
    with pytest.raises(MessageError, match="parameter 'b' contains NaN"):
        as_vector([np.nan], "b")
    with pytest.raises(MessageError, match="parameter 'Q' is not symmetric"):
        as_covariance([[1.0, 0.1], [0.0, 1.0]], "Q")
    with pytest.raises(MessageError, match="parameter 'Q' is not positive semi-definite"):
        as_covariance([[1.0, 3.0], [3.0, 1.0]], "Q")
    np.testing.assert_array_equal(as_covariance(np.zeros((2, 2)), "Q", dim=2), np.zeros((2, 2)))


# ---------------------------------------------------------------- end to end
def test_kalman_filter_matches_textbook():
    """Forward filtering with linear_gaussian rules equals the textbook Kalman filter,
    including steps with missing observations (flat data messages)."""
    rng = np.random.default_rng(9)
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    Q = np.diag([1e-4, 1e-2])
    C = np.array([[1.0, 0.0]])
    R = np.array([[0.05]])
    msg = Gaussian([0.0, 0.0], np.eye(2))
    m, P = np.zeros(2), np.eye(2)
    x = np.zeros(2)
    for t in range(200):
        x = A @ x + rng.multivariate_normal(np.zeros(2), Q)
        y = C @ x + rng.normal(0.0, np.sqrt(R[0, 0]), 1)
        obs = None if t % 7 == 3 else y
        msg = linear_gaussian.forward(msg, A, None, Q) * linear_gaussian.backward(
            Gaussian.flat(1) if obs is None else Gaussian.point(obs), C, None, R
        )
        m, P = A @ m, A @ P @ A.T + Q
        if obs is not None:
            S = C @ P @ C.T + R
            K = P @ C.T @ np.linalg.inv(S)
            m, P = (
                m + K @ (y - C @ m),
                (np.eye(2) - K @ C) @ P @ (np.eye(2) - K @ C).T + K @ R @ K.T,
            )
    assert_moments(msg, m, P, rtol=1e-8, atol=1e-12)


def test_linear_gaussian_point_backward_with_frozen_parameters():
    """Frozen (read-only) A, Q take a cached path; it must equal the generic composition and
    the closed form (A^T Q^-1 (y - b), A^T Q^-1 A)."""
    rng = np.random.default_rng(3)
    for k, d in ((2, 2), (1, 2), (3, 2), (2, 3)):
        A = rng.standard_normal((k, d))
        L = rng.standard_normal((k, k))
        Q = L @ L.T + 0.5 * np.eye(k)
        b = rng.standard_normal(k)
        frozen_A, frozen_Q = A.copy(), Q.copy()
        frozen_A.flags.writeable = False
        frozen_Q.flags.writeable = False
        y = Gaussian.point(rng.standard_normal(k))
        for off in (None, b):
            fast = linear_gaussian.backward(y, frozen_A, off, frozen_Q)
            slow = linear_gaussian.backward(y, A, off, Q)  # writable: generic path
            Qi = np.linalg.inv(Q)
            r = y.mean if off is None else y.mean - off
            W = A.T @ Qi @ A
            np.testing.assert_allclose(fast.precision, W, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(fast.xi, A.T @ Qi @ r, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(fast.precision, slow.precision, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(fast.xi, slow.xi, rtol=1e-12, atol=1e-14)
        # a different frozen Q of the same values is a different cache entry, same result
        other_Q = Q.copy() * 2.0
        other_Q.flags.writeable = False
        twice = linear_gaussian.backward(y, frozen_A, None, other_Q)
        np.testing.assert_allclose(
            twice.precision, A.T @ np.linalg.inv(2.0 * Q) @ A, rtol=1e-9, atol=1e-12
        )
    # a singular frozen Q falls back to the generic path (and its error)
    Z = np.zeros((2, 2))
    Z.flags.writeable = False
    eye = np.eye(2)
    eye.flags.writeable = False
    out = linear_gaussian.backward(Gaussian.point([1.0, 2.0]), eye, None, Z)
    assert out.is_point and np.allclose(out.mean, [1.0, 2.0])


@pytest.mark.parametrize("with_b", [False, True])
def test_linear_two_by_two_float_path_matches_numpy(with_b):
    rng = np.random.default_rng(8)
    for _ in range(20):
        A = rng.standard_normal((2, 2))
        b = rng.standard_normal(2) if with_b else None
        L = rng.standard_normal((2, 2))
        V = L @ L.T + 0.1 * np.eye(2)
        m = rng.standard_normal(2)
        Q = np.diag(rng.uniform(0.1, 2.0, 2))
        msg = Gaussian(m, V)
        shift = np.zeros(2) if b is None else b
        fwd = linear.forward(msg, A, b)
        np.testing.assert_allclose(fwd.mean, A @ m + shift, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(fwd.cov, A @ V @ A.T, rtol=1e-12, atol=1e-14)
        lg = linear_gaussian.forward(msg, A, b, Q)
        np.testing.assert_allclose(lg.cov, A @ V @ A.T + Q, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(lg.mean, A @ m + shift, rtol=1e-12, atol=1e-14)
        W, xi = msg.precision, msg.xi
        bwd = linear.backward(msg, A, b)
        np.testing.assert_allclose(bwd.precision, A.T @ W @ A, rtol=1e-12, atol=1e-13)
        expected_xi = A.T @ (xi - W @ shift)
        np.testing.assert_allclose(bwd.xi, expected_xi, rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize(("w", "q"), [(1e-6, 1e-12), (1.0, 1e-12), (1e6, 1e-3)])
def test_linear_gaussian_forward_of_partly_flat_message_has_no_cancellation(w, q):
    """A partly flat in-message W = diag(w, 0) through A (invertible) with a tiny Q: exact
    answer W' = (A W^+ A^T + Q)^-1 on the observed direction, written out here."""
    A = np.array([[2.0, 0.5], [0.0, 1.0]])
    m = Gaussian.from_canonical(np.array([3.0 * w, 0.0]), np.diag([w, 0.0]))
    out = linear_gaussian.forward(m, A, None, q * np.eye(2))
    # in-message: x0 ~ N(3, 1/w), x1 flat. out = A x + e: the observed combination is
    # out0 - 0.5 out1 = 2 x0 + (e0 - 0.5 e1), variance 4/w + 1.25 q, along u = (1, -0.5)
    u = np.array([1.0, -0.5])
    lam = 1.0 / (4.0 / w + 1.25 * q)
    np.testing.assert_allclose(out.precision, lam * np.outer(u, u), rtol=1e-9, atol=1e-12 * lam)
    np.testing.assert_allclose(out.xi, lam * u * 6.0, rtol=1e-9)


def test_invertibility_does_not_depend_on_units():
    from rxspike.rules.linear import invertible_inverse

    A = np.diag([1e6, 1e-7])  # invertible whatever the units of the two variables
    np.testing.assert_allclose(invertible_inverse(A) @ A, np.eye(2), atol=1e-12)
    assert invertible_inverse(np.array([[1.0, 2.0], [2.0, 4.0]])) is None  # rank 1
    assert invertible_inverse(np.ones((2, 3))) is None
    # a point-mass backward message through the badly scaled A is a point mass
    out = linear.backward(Gaussian.point([2e6, 3e-7]), A, None)
    np.testing.assert_allclose(out.mean, [2.0, 3.0])


def test_linear_gaussian_backward_2d_canonical_fast_path_matches_composition() -> None:
    """The fused d = 2 backward (canonical out) equals convolve-then-map-back on numpy."""
    from rxspike.rules import gaussian_node, linear, linear_gaussian

    rng = np.random.default_rng(11)
    for _ in range(30):
        F = rng.normal(size=(2, 2))
        W = F @ F.T + 1e-2 * np.eye(2)
        m_out = Gaussian.from_canonical(rng.normal(size=2), W)
        A = rng.normal(size=(2, 2))
        A.setflags(write=False)
        G = rng.normal(size=(2, 2))
        Q = G @ G.T + 0.1 * np.eye(2)
        Q.setflags(write=False)
        b = rng.normal(size=2)
        fast = linear_gaussian.backward(m_out, A, b, Q)
        expected = linear.backward(gaussian_node.backward(m_out, Q), A, b)
        np.testing.assert_allclose(fast.precision, expected.precision, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(fast.xi, expected.xi, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("with_b", [False, True])
def test_linear_gaussian_factored_backward_matches_dense_conditioning(with_b: bool) -> None:
    """The 2-D backward rule through the cached Cholesky factor of a frozen PD ``Q`` equals the
    dense formula ``A^T (W^-1 + Q)^-1 A`` (PD ``W``), agrees with the square-root path for a
    singular ``W`` and stays PSD; a writable ``Q`` takes the square-root path."""
    rng = np.random.default_rng(11)
    for trial in range(40):
        A = rng.normal(size=(2, 2))
        Q = rand_cov(rng, 2, 10.0 ** rng.uniform(-3, 3))
        b = rng.normal(size=2) if with_b else None
        F = rng.normal(size=(2, 2)) * 10.0 ** rng.uniform(-2, 2)
        W = F @ F.T if trial % 4 else np.outer(F[0], F[0])  # PD, or rank 1 (partly flat)
        xi = W @ rng.normal(size=2)
        msg = Gaussian.from_canonical(xi, W)
        frozen = [M.copy() for M in (A, Q)] + ([b.copy()] if with_b else [])
        for M in frozen:
            M.setflags(write=False)
        fast = linear_gaussian.backward(msg, frozen[0], frozen[2] if with_b else None, frozen[1])
        slow = linear_gaussian.backward(msg, A, b, Q)  # writable: the square-root path
        scale = np.abs(slow.precision).max()
        np.testing.assert_allclose(fast.precision, slow.precision, rtol=RTOL, atol=RTOL * scale)
        np.testing.assert_allclose(
            fast.xi, slow.xi, rtol=RTOL, atol=RTOL * (np.abs(slow.xi).max() + scale)
        )
        assert np.linalg.eigvalsh(fast.precision).min() >= -1e-12 * scale
        if trial % 4:
            Wc = np.linalg.inv(np.linalg.inv(W) + Q)
            shift = np.zeros(2) if b is None else b
            m_b = np.linalg.solve(W, xi)
            np.testing.assert_allclose(fast.precision, A.T @ Wc @ A, rtol=RTOL, atol=RTOL * scale)
            np.testing.assert_allclose(
                fast.xi, A.T @ Wc @ (m_b - shift), rtol=RTOL, atol=RTOL * scale
            )
