"""Kalman filter and RTS smoother against an extended-precision reference (issue 14).

Random stable systems of dimension 1..6, 1000 steps, 30% of the observations missing, some
with an ill-conditioned ``A`` (singular values spread over three decades), run through the
public operators ``kalman_filter`` and ``rts_smoother``. The oracle is the textbook filter and
RTS recursion in 80-bit ``longdouble`` (tests/lgssm_reference.py), itself checked against a
40-digit mpmath run on a 40-step chain.
"""

from __future__ import annotations

import numpy as np
import pytest
import reactivex

from rxspike import Gaussian, kalman_filter, rts_smoother
from tests.lgssm_reference import kalman_rts, kalman_rts_mpmath

TOL = 1e-10


def _system(seed: int, d: int, ill: bool):
    rng = np.random.default_rng(seed)
    U, _ = np.linalg.qr(rng.standard_normal((d, d)))
    Vt, _ = np.linalg.qr(rng.standard_normal((d, d)))
    sv = np.geomspace(0.95, 1e-3, d) if ill and d > 1 else rng.uniform(0.3, 0.95, d)
    A = (U * sv) @ Vt
    k = max(1, d - 1)
    C = rng.standard_normal((k, d))
    L = rng.standard_normal((d, d)) * 0.1
    Q = L @ L.T + 1e-3 * np.eye(d)
    R = np.diag(rng.uniform(0.05, 0.5, k))
    return A, Q, C, R, rng


def _simulate(A, Q, C, R, rng, n: int, missing: float = 0.3):
    d = A.shape[0]
    x = np.zeros(d)
    ys: list[np.ndarray | None] = []
    for _ in range(n):
        x = A @ x + rng.multivariate_normal(np.zeros(d), Q)
        y = C @ x + rng.multivariate_normal(np.zeros(C.shape[0]), R)
        ys.append(None if rng.random() < missing else y)
    return ys


def _errors(got: list[Gaussian], ref) -> tuple[float, float]:
    """Worst relative error of means (scale ``|m_i| + sqrt(V_ii)``) and covariances (scale
    ``sqrt(V_ii V_jj)``) over all steps."""
    em = ev = 0.0
    for g, (m, V) in zip(got, ref, strict=True):
        m, V = np.asarray(m, dtype=float), np.asarray(V, dtype=float)
        s = np.sqrt(np.diag(V))
        em = max(em, float((np.abs(g.mean - m) / (np.abs(m) + s)).max()))
        ev = max(ev, float((np.abs(g.cov - V) / np.outer(s, s)).max()))
    return em, ev


def _run(A, Q, C, R, prior, ys):
    filt: list[Gaussian] = []
    smooth: list[list[Gaussian]] = []
    reactivex.from_iterable(ys).pipe(kalman_filter(A, Q, C, R, prior)).subscribe(filt.append)
    reactivex.from_iterable(ys).pipe(rts_smoother(A, Q, C, R, prior)).subscribe(smooth.append)
    return filt, smooth[0]


def test_longdouble_reference_agrees_with_mpmath():
    A, Q, C, R, rng = _system(11, 3, ill=True)
    ys = _simulate(A, Q, C, R, rng, 40)
    ld = kalman_rts(A, Q, C, R, np.zeros(3), np.eye(3), ys)
    mp = kalman_rts_mpmath(A, Q, C, R, np.zeros(3), np.eye(3), ys)
    for a, b in zip(ld, mp, strict=True):
        em, ev = _errors([Gaussian(m, V) for m, V in b], a)
        assert em < 1e-15 and ev < 1e-15


@pytest.mark.slow
@pytest.mark.parametrize(
    ("seed", "d", "ill"),
    [(1, 1, False), (2, 2, True), (3, 3, False), (4, 4, True), (5, 5, True), (6, 6, True)],
)
def test_filter_and_smoother_match_extended_precision(seed, d, ill):
    A, Q, C, R, rng = _system(seed, d, ill)
    ys = _simulate(A, Q, C, R, rng, 1000)
    prior = Gaussian(np.zeros(d), np.eye(d))
    filt, smooth = _run(A, Q, C, R, prior, ys)
    ref_f, ref_s = kalman_rts(A, Q, C, R, np.zeros(d), np.eye(d), ys)
    ef, vf = _errors(filt, ref_f)
    es, vs = _errors(smooth, ref_s)
    assert max(ef, vf) < TOL, (ef, vf)
    assert max(es, vs) < TOL, (es, vs)


def test_issue_case_2_smoother_does_not_drift():
    """Ill-conditioned A and three missing observations (issue 14, case 2)."""
    c, s = np.cos(0.5), np.sin(0.5)
    Rm = np.array([[c, -s], [s, c]])
    A = Rm @ np.diag([0.9, 0.01]) @ Rm.T
    ys = [np.array([1.0, 1.0]), None, None, None, np.array([1.0, 1.0])]
    Q, C, R = 0.01 * np.eye(2), np.eye(2), 0.1 * np.eye(2)
    _, smooth = _run(A, Q, C, R, Gaussian(np.zeros(2), np.eye(2)), ys)
    _, ref = kalman_rts(A, Q, C, R, np.zeros(2), np.eye(2), ys)
    em, ev = _errors(smooth, ref)
    assert em < 1e-13 and ev < 1e-13
