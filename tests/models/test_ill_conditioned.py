"""Filter and smoother accuracy on ill-conditioned systems (issue 20, deliverable 3).

Systems of dimension d = 1..4 with a vague prior ``N(0, 1e12 I)`` and almost no process noise
(``Q = 1e-12 I``): ``A`` near the identity with coupling (``I + 0.1 G``, ``G`` standard normal,
scaled to spectral radius 0.99), ``C`` standard normal ``(d, d)`` (every component observed,
so the first update cancels the prior's 1e12 down to about ``R``: the step a covariance-form
update loses digits in), ``R`` diagonal with variances log-uniform in [1e-2, 1]; 120
observations simulated from ``x_0 ~ N(0, 100 I)``, all seeded. The oracle is the textbook
Kalman filter and RTS recursion in 60-digit mpmath (``kalman_rts_mpmath`` of
tests/lgssm_reference.py, which shares no code with rxspike) on the same float64 inputs.

Error of a run: the maximum over steps of ``||m - m_ref|| / max(||m_ref||, 1)`` (means) and of
``||V - V_ref||_F / ||V_ref||_F`` (covariances). rxspike's filter (the ``kalman_filter``
operator) and smoother (``rts_smoother``) must each be within ``max(10 * e, 1e-12)`` of the
reference, where ``e`` is the same error of filterpy on the same system: its ``KalmanFilter``
(whose ``update`` is the Joseph form ``(I - K H) P (I - K H)^T + K R K^T``) and its
``rts_smoother``. The measured errors are printed (``pytest -s``) and recorded as test
properties (``--junitxml``).
"""

from __future__ import annotations

from functools import cache

import mpmath
import numpy as np
import pytest
import reactivex
from filterpy.kalman import KalmanFilter

from rxspike import Gaussian, kalman_filter, rts_smoother
from rxspike.gaussian.products import _product_moments_canonical
from tests.lgssm_reference import kalman_rts_mpmath

DPS = 60
STEPS = 120
PRIOR_VAR = 1e12
FLOOR = 1e-12

Moments = list[tuple[np.ndarray, np.ndarray]]


def _system(d: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[np.ndarray]]:
    """(A, Q, C, R, observations) of the seeded ill-conditioned ``d``-D system."""
    rng = np.random.default_rng([20, d])
    A = np.eye(d) + 0.1 * rng.standard_normal((d, d))
    A *= 0.99 / max(abs(np.linalg.eigvals(A)))
    C = rng.standard_normal((d, d))
    R = np.diag(10.0 ** rng.uniform(-2, 0, d))
    Q = 1e-12 * np.eye(d)
    x = 10.0 * rng.standard_normal(d)
    ys = []
    for _ in range(STEPS):
        x = A @ x + rng.multivariate_normal(np.zeros(d), Q)
        ys.append(C @ x + rng.multivariate_normal(np.zeros(d), R))
    return A, Q, C, R, ys


def _filterpy(d: int) -> tuple[Moments, Moments]:
    """filterpy's filtered and smoothed moments (Joseph-form update, its RTS smoother)."""
    A, Q, C, R, ys = _system(d)
    kf = KalmanFilter(dim_x=d, dim_z=C.shape[0])
    kf.x, kf.P = np.zeros((d, 1)), PRIOR_VAR * np.eye(d)
    kf.F, kf.Q, kf.H, kf.R = A, Q, C, R
    means, covs = [], []
    for y in ys:
        kf.predict()
        kf.update(y)
        means.append(kf.x.copy())
        covs.append(kf.P.copy())
    xs, Ps, _, _ = kf.rts_smoother(np.array(means), np.array(covs))
    filtered = [(m.reshape(-1), V) for m, V in zip(means, covs, strict=True)]
    return filtered, [(m.reshape(-1), V) for m, V in zip(xs, Ps, strict=True)]


def _rxspike(d: int) -> tuple[Moments, Moments]:
    """rxspike's filtered and smoothed moments, through the public operators."""
    A, Q, C, R, ys = _system(d)
    prior = Gaussian(np.zeros(d), PRIOR_VAR * np.eye(d))
    filtered: list[Gaussian] = []
    smoothed: list[list[Gaussian]] = []
    reactivex.from_iterable(ys).pipe(kalman_filter(A, Q, C, R, prior)).subscribe(filtered.append)
    reactivex.from_iterable(ys).pipe(rts_smoother(A, Q, C, R, prior)).subscribe(smoothed.append)
    assert len(filtered) == STEPS and len(smoothed) == 1 and len(smoothed[0]) == STEPS
    return [(g.mean, g.cov) for g in filtered], [(g.mean, g.cov) for g in smoothed[0]]


def _reference(d: int) -> tuple[Moments, Moments]:
    """The 60-digit filtered and smoothed moments (rounded to float64)."""
    A, Q, C, R, ys = _system(d)
    return kalman_rts_mpmath(A, Q, C, R, np.zeros(d), PRIOR_VAR * np.eye(d), ys, dps=DPS)


@cache
def _runs(d: int) -> dict[str, tuple[Moments, Moments]]:
    """The reference, rxspike's and filterpy's (filtered, smoothed) moments of system ``d``."""
    return {"reference": _reference(d), "rxspike": _rxspike(d), "filterpy": _filterpy(d)}


def _errors(got: Moments, ref: Moments) -> tuple[float, float]:
    """(mean error, covariance error) of ``got`` against ``ref`` (see the module docstring)."""
    mean_err = cov_err = 0.0
    for (m, V), (m_ref, V_ref) in zip(got, ref, strict=True):
        mean_err = max(mean_err, np.linalg.norm(m - m_ref) / max(np.linalg.norm(m_ref), 1.0))
        cov_err = max(cov_err, np.linalg.norm(V - V_ref) / np.linalg.norm(V_ref))
    return float(mean_err), float(cov_err)


@pytest.mark.slow
@pytest.mark.parametrize("d", [1, 2, 3, 4])
@pytest.mark.parametrize("which", ["filter", "smoother"])
def test_accuracy_within_ten_times_filterpy(d: int, which: str, record_property) -> None:
    """rxspike's filter / smoother error is at most max(10 x filterpy's, 1e-12)."""
    k = 0 if which == "filter" else 1
    runs = _runs(d)
    ref = runs["reference"][k]
    rx = _errors(runs["rxspike"][k], ref)
    fp = _errors(runs["filterpy"][k], ref)
    record = {
        "rxspike_mean": rx[0], "rxspike_cov": rx[1], "filterpy_mean": fp[0], "filterpy_cov": fp[1]
    }
    for key, value in record.items():
        record_property(key, value)
    summary = ", ".join(f"{key} {value:.2e}" for key, value in record.items())
    print(f"\n{which} d={d}: {summary}")
    assert rx[0] <= max(10 * fp[0], FLOOR), f"{which} d={d} means: {summary}"
    assert rx[1] <= max(10 * fp[1], FLOOR), f"{which} d={d} covariances: {summary}"


# ---------------------------------------------------------------- the product behind the update
def _mp_product(m, V, xi, W) -> tuple[np.ndarray, np.ndarray]:
    """``N(m, V) * exp(-x^T W x / 2 + xi^T x)`` in 60 digits: ``V' = (V^-1 + W)^-1``,
    ``m' = V' (V^-1 m + xi)``, rounded to float64."""
    with mpmath.workdps(DPS):
        Vi = mpmath.matrix(V.tolist()) ** -1
        Vn = (Vi + mpmath.matrix(W.tolist())) ** -1
        mn = Vn * (Vi * mpmath.matrix(m.tolist()) + mpmath.matrix(xi.tolist()))
        return np.array(mn.tolist(), dtype=float).ravel(), np.array(Vn.tolist(), dtype=float)


def _update_cases(d: int) -> list[tuple[str, Gaussian, Gaussian]]:
    """Moment-form ``(m, V)`` and canonical ``(xi, W)`` pairs of the filter's update: a nearly
    singular ``V`` (correlation condition 1e7, a filter with almost no process noise) with a
    full-rank and with a rank-one observation, and the vague prior ``1e12 I`` with a full-rank
    one (where the update adds a lot of information)."""
    rng = np.random.default_rng([20, 3, d])
    U, _ = np.linalg.qr(rng.standard_normal((d, d)))
    V_thin = 1e-3 * (U * np.geomspace(1.0, 1e-7, d)) @ U.T
    C = rng.standard_normal((d, d))
    W_full = C.T @ C
    c = rng.standard_normal(d)
    W_one = np.outer(c, c)
    m = 10.0 * rng.standard_normal(d)
    y = rng.standard_normal(d)
    cases = [("thin V, full W", V_thin, W_full), ("vague V, full W", PRIOR_VAR * np.eye(d), W_full)]
    if d > 1:
        cases.append(("thin V, rank-one W", V_thin, W_one))
    return [
        (name, Gaussian(m, (V + V.T) / 2), Gaussian.from_canonical(W @ y, W, validate=False))
        for name, V, W in cases
    ]


@pytest.mark.parametrize("d", [1, 2, 3, 4])
@pytest.mark.parametrize("path", ["product", "array rule"])
def test_moment_times_canonical_product_against_mpmath(d: int, path: str) -> None:
    """The product of a moment form and a canonical form (the filter's update, the smoother's
    marginal) within 1e-13 of the 60-digit product (the error of this file), through
    ``Gaussian.__mul__`` (the 2-D messages on its float path) and through the array rule
    itself (which ``__mul__`` uses for every other dimension)."""
    for name, mom, can in _update_cases(d):
        if path == "product":
            got = mom * can
        else:
            got = _product_moments_canonical(mom, can)
            if got is None:  # the rule leaves this one to the natural parameters' sum
                got = Gaussian.from_canonical(mom.xi + can.xi, mom.precision + can.precision)
        ref = _mp_product(mom.mean, mom.cov, can.xi, can.precision)
        mean_err, cov_err = _errors([(got.mean, got.cov)], [ref])
        assert mean_err <= 1e-13 and cov_err <= 1e-13, f"{name}: {mean_err:.2e}, {cov_err:.2e}"
        np.testing.assert_array_equal(got.cov, got.cov.T)
        assert np.linalg.eigvalsh(got.cov).min() >= -1e-15 * np.abs(got.cov).max()
