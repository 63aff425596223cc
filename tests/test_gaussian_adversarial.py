"""Adversarial property tests of Gaussian products, divisions and form conversions (issue 14).

Strategies: rotated, mixed-scale covariances and precisions (eigenvalues spread over up to 24
decades, 1e-12..1e12, under a random rotation), singular and near-singular factors, point
masses, flat and partly flat messages, in dimensions 1..6. Each example is a few small numpy
calls; ``CI=true`` runs 2000 examples per property, a local run 200.

Bounds: ``kappa`` is the condition number of the diagonally scaled matrix and ``eps`` the
float64 machine epsilon; a round trip is exact to ``C d kappa eps`` (C = 8) in scaled units.
"""

from __future__ import annotations

import os

import mpmath
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from rxspike.errors import MessageError
from rxspike.gaussian import PSD_TOL, Gaussian
from rxspike.linalg import rank_tol, scaled_min_eigenvalue
from rxspike.rules import gaussian_node

EPS = float(np.finfo(float).eps)
EXAMPLES = settings(max_examples=2000 if os.environ.get("CI") else 200, deadline=None)


def _rotation(seed: int, d: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).standard_normal((d, d)))
    return q * np.sign(np.diag(r))


def _psd(seed: int, logs: list[float], zeros: int = 0) -> np.ndarray:
    """``U diag(10**logs) U^T`` with ``zeros`` eigenvalues set to 0 (exactly symmetric)."""
    d = len(logs)
    lam = 10.0 ** np.asarray(logs)
    lam[:zeros] = 0.0
    u = _rotation(seed, d)
    m = (u * lam) @ u.T
    return (m + m.T) * 0.5


def _matrix(seed: int, d: int, lo: float, hi: float, singular: bool) -> np.ndarray:
    """A rotated PSD matrix with log10-eigenvalues in ``[lo, hi]`` drawn from ``seed`` (the
    extremes included with probability 1/2); singular (some zero eigenvalues) with
    probability 1/4 if ``singular``."""
    rng = np.random.default_rng(seed)
    logs = rng.uniform(lo, hi, d)
    if d > 1 and rng.random() < 0.5:
        logs[:2] = lo, hi
    zeros = int(rng.integers(1, d)) if singular and d > 1 and rng.random() < 0.25 else 0
    return _psd(seed + 1, list(rng.permutation(logs)), zeros)


SEEDS = st.integers(0, 2**32 - 2)


KINDS = ["moments", "moments", "canonical", "canonical", "point", "flat"]


def _message(kind: str, seed: int, d: int, lo: float, hi: float) -> Gaussian:
    """Moment or canonical form from :func:`_matrix`, a point mass or the flat message."""
    loc = np.random.default_rng(seed + 7).uniform(-10.0, 10.0, d)
    if kind == "point":
        return Gaussian.point(loc)
    if kind == "flat":
        return Gaussian.flat(d)
    mat = _matrix(seed, d, lo, hi, singular=True)
    try:
        if kind == "moments":
            return Gaussian(loc, mat)
        return Gaussian.from_canonical(mat @ loc, mat)
    except MessageError:  # rotation round-off beyond the PSD tolerance: not an input
        return Gaussian.flat(d)


DIMS = st.integers(1, 6)
MSG = st.tuples(st.sampled_from(KINDS), SEEDS)


def _pairs(d: int, *specs: tuple[str, int]) -> list[Gaussian]:
    return [_message(kind, seed, d, -12.0, 12.0) for kind, seed in specs]


def _native(g: Gaussian) -> tuple[np.ndarray, np.ndarray]:
    return (g.mean, g.cov) if g.native_form == "moments" else (g.xi, g.precision)


def _assert_psd(g: Gaussian) -> None:
    _, mat = _native(g)
    assert np.isfinite(mat).all()
    np.testing.assert_array_equal(mat, mat.T)
    if mat.any():
        assert scaled_min_eigenvalue(mat) >= -PSD_TOL


def _product(a: Gaussian, b: Gaussian) -> Gaussian | None:
    try:
        return a * b
    except MessageError:
        return None


@pytest.mark.slow
@EXAMPLES
@given(DIMS, MSG, MSG)
def test_products_are_psd(d, sa, sb):
    a, b = _pairs(d, sa, sb)
    out = _product(a, b)
    if out is not None:
        _assert_psd(out)
        if out.has_moments:
            _assert_psd(Gaussian(out.mean, out.cov))


@pytest.mark.slow
@EXAMPLES
@given(DIMS, MSG, MSG)
@example(d=3, sa=("moments", 12583932), sb=("moments", 90100271))  # two singular covariances
def test_product_commutes(d, sa, sb):
    a, b = _pairs(d, sa, sb)
    ab, ba = _product(a, b), _product(b, a)
    assert (ab is None) == (ba is None)
    if ab is None:
        return
    assert ab.native_form == ba.native_form
    (la, ma), (lb, mb) = _native(ab), _native(ba)
    s = np.sqrt(np.maximum(np.abs(np.diag(ma)), np.abs(np.diag(mb))))
    assert (np.abs(ma - mb) <= 1e-10 * np.outer(s, s)).all()
    assert (np.abs(la - lb) <= 1e-10 * (np.maximum(np.abs(la), np.abs(lb)) + s)).all()


@pytest.mark.slow
@EXAMPLES
@given(DIMS, MSG, MSG, MSG)
def test_product_associative_in_natural_parameters(d, sa, sb, sc):
    """Canonical factors (proper, partly flat or flat): natural parameters add, so both
    groupings agree to the rounding of the sums, ``4 eps (|W_a| + |W_b| + |W_c|)``."""
    triple = _pairs(d, sa, sb, sc)
    canon = [g if g.native_form == "canonical" else Gaussian.flat(g.dim) for g in triple]
    a, b, c = canon
    left, right = (a * b) * c, a * (b * c)
    tot_w = sum(np.abs(g.precision) for g in canon)
    tot_x = sum(np.abs(g.xi) for g in canon)
    assert (np.abs(left.precision - right.precision) <= 4 * EPS * tot_w).all()
    assert (np.abs(left.xi - right.xi) <= 4 * EPS * tot_x).all()


@pytest.mark.slow
@EXAMPLES
@given(DIMS, SEEDS, SEEDS)
def test_division_undoes_product(d, sa, sb):
    a, b = _pairs(d, ("canonical", sa), ("canonical", sb))
    if a.native_form != "canonical" or b.native_form != "canonical":
        return
    back = (a * b) / b
    assert (
        np.abs(back.precision - a.precision)
        <= 2 * EPS * (np.abs(a.precision) + np.abs(b.precision))
    ).all()
    assert (np.abs(back.xi - a.xi) <= 2 * EPS * (np.abs(a.xi) + np.abs(b.xi))).all()


def _kappa(mat: np.ndarray) -> float:
    s = np.sqrt(np.diag(mat))
    return float(np.linalg.cond(mat / np.outer(s, s))) if (s > 0).all() else np.inf


@pytest.mark.slow
@EXAMPLES
@given(DIMS, SEEDS, st.booleans())
def test_moment_canonical_round_trip(d, seed, canonical):
    """A PD matrix converts to the other form and back within ``8 d kappa eps`` (scaled), and
    a matrix is declared singular only when its ``kappa >= 1 / rank_tol(d)`` (up to 2x)."""
    mat = _matrix(seed, d, -12.0, 12.0, singular=False)
    s = np.sqrt(np.diag(mat))
    kappa = _kappa(mat)
    loc = np.linspace(-1.0, 1.0, d)
    g = Gaussian.from_canonical(loc, mat) if canonical else Gaussian(loc, mat)
    if not (g.has_moments if canonical else g.has_canonical):
        assert kappa > 0.5 / rank_tol(d)
        return
    h = Gaussian(g.mean, g.cov) if canonical else Gaussian.from_canonical(g.xi, g.precision)
    inv = g.cov if canonical else g.precision
    kappa = max(kappa, _kappa(inv))
    if not (h.has_canonical if canonical else h.has_moments):
        assert kappa > 0.5 / rank_tol(d)
        return
    back = h.precision if canonical else h.cov
    assert np.abs((back - mat) / np.outer(s, s)).max() <= 8 * d * kappa * EPS


def _mp_product(a: Gaussian, b: Gaussian) -> tuple[np.ndarray, np.ndarray]:
    """Product moments in 30-digit mpmath from the float parameters of two moment forms."""
    with mpmath.workdps(30):
        M = mpmath.matrix
        Va, Vb = M(a.cov.tolist()), M(b.cov.tolist())
        ma, mb = M(a.mean.tolist()), M(b.mean.tolist())
        Sinv = (Va + Vb) ** -1
        V = Va * Sinv * Vb
        V = (V + V.T) / 2
        m = ma + Va * Sinv * (mb - ma)
        return np.array(m.tolist(), dtype=float).ravel(), np.array(V.tolist(), dtype=float)


@pytest.mark.slow
@EXAMPLES
@given(st.integers(1, 3), SEEDS, SEEDS)
# two moment forms, one with standard deviations 2.4e-3 and 0.63 (natural parameters alone
# lost their ratio, 260, in the mean: 2.6e-13 against a bound of 4.9e-14)
@example(d=2, sa=21421, sb=152495)
def test_product_matches_mpmath(d, sa, sb):
    """Moment-form products (the second factor PD or exactly singular) against mpmath, within
    ``8 d (kappa_a + kappa_b + kappa_out) eps`` in scaled units (the conversions' bound)."""
    Va, Vb = _matrix(sa, d, -6.0, 6.0, singular=False), _matrix(sb, d, -6.0, 6.0, singular=False)
    zero = sb % (d + 1)  # Vb is exactly singular (a zero row and column) unless zero == d
    if zero < d:
        kb = _kappa(np.delete(np.delete(Vb, zero, 0), zero, 1)) if d > 1 else 1.0
        Vb[zero, :] = Vb[:, zero] = 0.0
    else:
        kb = _kappa(Vb)
    locs = np.random.default_rng(sa + sb).uniform(-10.0, 10.0, 2 * d)
    a, b = Gaussian(locs[:d], Va), Gaussian(locs[d:], Vb)
    out = a * b
    # an exactly singular Vb is never inverted (square-root Kalman form): its kappa is the
    # one of its nonzero block
    bound = 8 * d * (_kappa(Va) + kb + _kappa(out.cov)) * EPS
    if not bound <= 1e-3:  # the float64 inputs do not determine the product usefully
        return
    m_ref, V_ref = _mp_product(a, b)
    s = np.sqrt(np.abs(np.diag(V_ref)))
    assert np.abs((out.cov - V_ref) / np.outer(s, s)).max() <= bound
    # the mean is a weighted sum of the two means: its rounding scales with their size
    size = np.maximum(np.maximum(np.abs(a.mean), np.abs(b.mean)), np.abs(m_ref)) + s
    assert (np.abs(out.mean - m_ref) / size).max() <= bound


# ---------------------------------------------------------------- the five cases
def _cov(t: float, a: float, b: float) -> np.ndarray:
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    V = R @ np.diag([a, b]) @ R.T
    return (V + V.T) / 2


def test_case1_product_of_mixed_scale_messages_is_psd_and_commutes():
    a = Gaussian([0.0, 0.0], _cov(0.3, 1e-11, 1e10))
    b = Gaussian([0.0, 0.0], _cov(1.0, 1e12, 1e-6))
    ab, ba = a * b, b * a
    for g in (ab, ba):
        assert np.diag(g.cov).min() >= 0.0
        _assert_psd(g)
    # both factors are deterministic, to the resolution of their float64 entries (1e10 eps,
    # 1e12 eps), along two different directions: the product is concentrated at the origin
    assert np.abs(ab.cov).max() <= 1e12 * EPS
    np.testing.assert_allclose(ab.cov, ba.cov, rtol=0, atol=1e-10 * 1e10)
    # the milder 3-D and 4-D forms: rotated covariances with variances 1e-7..1e9
    for d in (3, 4):
        for seed in range(20):
            rng = np.random.default_rng(seed)
            x = Gaussian(rng.standard_normal(d), _psd(seed, list(rng.uniform(-7, 9, d))))
            y = Gaussian(rng.standard_normal(d), _psd(seed + 99, list(rng.uniform(-7, 9, d))))
            xy, yx = x * y, y * x
            _assert_psd(xy)
            s = np.sqrt(np.diag(xy.cov))
            assert np.abs((xy.cov - yx.cov) / np.outer(s, s)).max() <= 1e-10


def test_case3_well_defined_ill_conditioned_posterior_is_readable():
    import reactivex

    from rxspike import kalman_filter

    out: list[Gaussian] = []
    reactivex.from_iterable([1.0]).pipe(
        kalman_filter(
            np.eye(2),
            1e-12 * np.eye(2),
            [[1.0, 1.0]],
            [[0.01]],
            Gaussian([0.0, 0.0], 1e12 * np.eye(2)),
        )
    ).subscribe(out.append)
    # exact: precision W = 1e-12 I + 100 [[1, 1], [1, 1]] (the prediction adds 1e-12 to 1e12),
    # mean = W^-1 (100, 100)
    with mpmath.workdps(40):
        W = mpmath.matrix(
            [
                [100 + mpmath.mpf(1) / (10**12 + mpmath.mpf(10) ** -12), 100],
                [100, 100 + mpmath.mpf(1) / (10**12 + mpmath.mpf(10) ** -12)],
            ]
        )
        m = W**-1 * mpmath.matrix([100, 100])
        V = W**-1
    np.testing.assert_allclose(out[0].mean, [float(m[0]), float(m[1])], rtol=1e-12)
    # the covariance: kappa ~ 2e14, so its entries carry ~kappa eps = 4% (d kappa eps bound)
    V_ref = np.array(V.tolist(), dtype=float)
    assert np.abs(out[0].cov - V_ref).max() <= 2 * 2e14 * EPS * 1e12


def test_case4_exactly_singular_covariance_is_singular():
    u = np.array([1.0, -1.0, 0.01])
    u /= np.linalg.norm(u)
    g = Gaussian(np.zeros(3), np.eye(3) - np.outer(u, u))
    assert not g.has_canonical
    with pytest.raises(MessageError, match="support does not contain it"):
        Gaussian.point(u) * g
    # a point inside the support is fine, and g's logdet is -inf (no density)
    v = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)
    assert (Gaussian.point(v) * g).is_point
    assert g.logdet_cov() == -np.inf


def test_case5_edges_outside_the_range():
    np.testing.assert_allclose(Gaussian([0, 0], 1e308 * np.eye(2)).precision, 1e-308 * np.eye(2))
    np.testing.assert_allclose(Gaussian([1e308] * 2, 1e308 * np.eye(2)).xi, [1.0, 1.0])
    big = Gaussian.from_canonical([0.0, 0.0], 1e308 * np.eye(2))
    with np.errstate(over="ignore"):
        with pytest.raises(MessageError, match="product overflows"):
            big * big
        neg = Gaussian.from_canonical([0.0, 0.0], -1e308 * np.eye(2), allow_improper=True)
        with pytest.raises(MessageError, match="division overflows"):
            big / neg
    with pytest.raises(MessageError, match="mean is complex"):
        Gaussian([1.0 + 1.0j, 0.0], np.eye(2))
    with pytest.raises(MessageError, match="covariance is complex"):
        Gaussian([1.0, 0.0], np.eye(2) * (1 + 0j))
    with pytest.raises(MessageError, match="ragged"):
        Gaussian([0.0, 0.0], [[1.0, 0.0], [0.0]])
    with pytest.raises(MessageError, match=r"covariance has shape \(1,\)"):
        Gaussian([0.0], np.array([1.0]))
    assert Gaussian([0.0], 2.0).cov.shape == (1, 1)  # a scalar covariance is accepted for d = 1


def test_documented_symmetry_tolerance_is_the_applied_one():
    from rxspike.gaussian import SYMMETRY_RTOL

    # the check is per entry, relative to sqrt(|A_ii A_jj|): an asymmetry inside a 1e-12 block
    # next to a 1e12 variance is caught
    V = np.diag([1e12, 1e-12, 1e-12])
    V[1, 2], V[2, 1] = 0.0, 2 * SYMMETRY_RTOL * 1e-12
    with pytest.raises(MessageError, match="not symmetric"):
        Gaussian(np.zeros(3), V)
    V[2, 1] = 0.5 * SYMMETRY_RTOL * 1e-12
    Gaussian(np.zeros(3), V)


@pytest.mark.slow
@EXAMPLES
@given(SEEDS, SEEDS, st.booleans())
def test_two_dimensional_convolution_matches_numpy_reference(sw, sc, singular):
    """The d = 2 Python-float path of ``gaussian_node.convolve`` against its numpy reference:
    the same message embedded in 3-D next to an independent coordinate (W singular or PD)."""
    W = _matrix(sw, 2, -3.0, 3.0, singular=False)
    if singular:  # exactly partly flat: flat along one coordinate
        W[sw % 2, :] = W[:, sw % 2] = 0.0
    cov = _matrix(sc, 2, -3.0, 3.0, singular=False)
    xi = np.random.default_rng(sw).uniform(-10.0, 10.0, 2)
    out2 = gaussian_node.convolve(Gaussian.from_canonical(xi, W), cov)
    W3, cov3 = np.zeros((3, 3)), np.zeros((3, 3))
    W3[:2, :2], cov3[:2, :2] = W, cov
    W3[2, 2] = cov3[2, 2] = 1.0
    out3 = gaussian_node.convolve(Gaussian.from_canonical(np.append(xi, 0.0), W3), cov3)
    _assert_psd(out2)
    ref_w, ref_x = out3.precision[:2, :2], out3.xi[:2]
    # both paths agree to the rounding of the inputs, amplified by the condition numbers of
    # their factorisations (of W, of cov, of I + W cov); W' <= W, so W's scale bounds W''s
    keep = np.diag(W) > 0
    cond_w = float(np.linalg.cond(W[np.ix_(keep, keep)]))
    cond_n = float(np.linalg.cond(np.eye(2) + W @ cov))
    tol = 64 * (cond_w + float(np.linalg.cond(cov)) + cond_n) * EPS
    sw_ = np.sqrt(np.diag(W))
    assert (np.abs(out2.precision - ref_w) <= tol * np.outer(sw_, sw_)).all()
    assert (np.abs(out2.xi - ref_x) <= tol * (np.abs(xi).max() + np.abs(ref_x))).all()


@pytest.mark.slow
@EXAMPLES
@given(DIMS, st.integers(1, 6), MSG, SEEDS, st.booleans())
def test_node_rules_return_psd_messages(d, k, spec, seed, rank_deficient):
    """Every rule output (or MessageError) for adversarial inputs: a ``(k, d)`` matrix ``A``
    (rank-deficient or not) and a rotated mixed-scale noise covariance ``Q``."""
    from rxspike.rules import linear, linear_gaussian

    rng = np.random.default_rng(seed)
    A = rng.standard_normal((k, d)) * 10.0 ** rng.uniform(-3, 3, (k, 1))
    if rank_deficient and min(k, d) > 1:
        A[-1] = A[0] * 2.0
    Q = _matrix(seed, k, -6.0, 6.0, singular=True)
    (msg,) = _pairs(d, spec)
    out_msg = _message(spec[0], spec[1] + 1, k, -6.0, 6.0)
    calls = [
        lambda: linear.forward(msg, A),
        lambda: linear_gaussian.forward(msg, A, None, Q),
        lambda: linear.backward(out_msg, A),
        lambda: linear_gaussian.backward(out_msg, A, None, Q),
        lambda: gaussian_node.forward(out_msg, Q),
    ]
    for call in calls:
        try:
            res = call()
        except MessageError:
            continue
        if res.native_form == "canonical" and not res.is_proper:
            continue  # improper in, improper out: allowed (the improper-message policy)
        _assert_psd(res)
