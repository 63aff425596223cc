"""Benchmark: Kalman filtering and RTS smoothing of RxInfer's 2-D LGSSM (README example).

Model: rotation ``A`` (theta = pi/15), observation matrix ``B = diag(1.3, 0.7)``, process noise
``P = 0.05 I``, observation noise ``Q = 10 I``, prior ``x_0 ~ N(0, 100 I)``; 1000 observations
from a seeded simulation. Prints ONE JSON object (``--json``) or a readable summary:

- ``filter_ms``: rxspike streaming filter (``observations.pipe(kalman_filter(...))``, one
  reactive time slice, one batch wave per observation);
- ``smooth_ms``: rxspike batch smoother (``rts_smoother``: builds the 1000-slice chain graph and
  runs one wave, graph construction included);
- ``numpy_filter_ms``: a plain numpy Kalman filter on the same data in the same run;
- ``max_abs_diff``: max |rxspike filter mean - numpy filter mean| over all steps.

Times are medians over ``--repeats`` runs (RxInfer reports 11.2 ms / 91.5 ms on an M4 Max).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import reactivex

from rxspike._args import add_json_flags, emit_json
from rxspike.gaussian import Gaussian
from rxspike.operators import kalman_filter, rts_smoother


def model() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, Gaussian]:
    """The RxInfer README LGSSM: (A, process noise, observation matrix, obs. noise, prior)."""
    theta = np.pi / 15
    A = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    B = np.diag([1.3, 0.7])
    P = 0.05 * np.eye(2)
    Q = 10.0 * np.eye(2)
    prior = Gaussian(np.zeros(2), 100.0 * np.eye(2))
    return A, P, B, Q, prior


def simulate(n: int, seed: int) -> list[np.ndarray]:
    """``n`` observations of the model, starting from ``x_0 = (10, -10)``."""
    A, P, B, Q, _ = model()
    rng = np.random.default_rng(seed)
    x = np.array([10.0, -10.0])
    ys = []
    for _ in range(n):
        x = rng.multivariate_normal(A @ x, P)
        ys.append(rng.multivariate_normal(B @ x, Q))
    return ys


def numpy_filter(ys: list[np.ndarray]) -> list[np.ndarray]:
    """Plain numpy Kalman filter (predict, update) returning the filtered means."""
    A, P, B, Q, prior = model()
    m, V = prior.mean.copy(), prior.cov.copy()
    means = []
    for y in ys:
        m = A @ m
        V = A @ V @ A.T + P
        S = B @ V @ B.T + Q
        K = np.linalg.solve(S, B @ V).T
        m = m + K @ (y - B @ m)
        V = V - K @ S @ K.T
        means.append(m)
    return means


def rx_filter(ys: list[np.ndarray]) -> list[Gaussian]:
    A, P, B, Q, prior = model()
    out: list[Gaussian] = []
    reactivex.from_iterable(ys).pipe(kalman_filter(A, P, B, Q, prior)).subscribe(out.append)
    return out


def rx_smoother(ys: list[np.ndarray]) -> list[Gaussian]:
    A, P, B, Q, prior = model()
    out: list[list[Gaussian]] = []
    reactivex.from_iterable(ys).pipe(rts_smoother(A, P, B, Q, prior)).subscribe(out.append)
    return out[0]


def median_ms(fn: Callable[[], Any], repeats: int) -> tuple[float, Any]:
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times), result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000, help="number of observations")
    parser.add_argument("--repeats", type=int, default=5, help="repeats (median reported)")
    parser.add_argument("--seed", type=int, default=42, help="simulation seed")
    add_json_flags(parser, "the results")
    args = parser.parse_args()
    ys = simulate(args.n, args.seed)
    rx_filter(ys[:10])  # warm-up (imports, caches)
    filter_ms, filtered = median_ms(lambda: rx_filter(ys), args.repeats)
    smooth_ms, smoothed = median_ms(lambda: rx_smoother(ys), args.repeats)
    numpy_ms, reference = median_ms(lambda: numpy_filter(ys), args.repeats)
    diff = max(float(np.abs(g.mean - m).max()) for g, m in zip(filtered, reference, strict=True))
    result = {
        "n_obs": args.n,
        "filter_ms": round(filter_ms, 2),
        "smooth_ms": round(smooth_ms, 2),
        "numpy_filter_ms": round(numpy_ms, 2),
        "max_abs_diff": diff,
    }
    if len(smoothed) != args.n:
        raise SystemExit(f"smoother returned {len(smoothed)} marginals for {args.n} observations")
    emit_json(args, result)


if __name__ == "__main__":
    main()
