"""Benchmark: Kalman filtering and RTS smoothing of RxInfer's 2-D LGSSM (README example).

Model: rotation ``A`` (theta = pi/15), observation matrix ``B = diag(1.3, 0.7)``, process noise
``P = 0.05 I``, observation noise ``Q = 10 I``, prior ``x_0 ~ N(0, 100 I)``; 1000 observations
from a seeded simulation. Prints ONE JSON object (``--json``) or a readable summary:

- ``filter_ms``: rxspike streaming filter (``observations.pipe(kalman_filter(...))``, one
  reactive time slice, one batch wave per observation);
- ``smooth_ms``: rxspike batch smoother (``rts_smoother``: builds the 1000-slice chain graph and
  runs one wave, graph construction included);
- ``numpy_filter_ms``: a plain numpy Kalman filter on the same data in the same run;
- ``build_ms``: building the 1000-slice chain graph alone (part of ``smooth_ms``);
- ``free_energy_ms``: the extra time of the streaming filter (a :class:`FilterSlice` stepped
  directly) when ``graph.free_energy`` is subscribed, against the same loop without it;
  ``free_energy_overhead`` is that extra divided by ``filter_ms``;
- ``filter_ratio``, ``smooth_ratio``: ``filter_ms`` and ``smooth_ms`` over ``numpy_filter_ms``;
- ``smooth_garbage_ms``: what the smoother leaves to the cyclic garbage collector (its graph's
  nodes, interfaces, tasks and streams hold reference cycles): the full collection right after
  the smoother, less the one right after the numpy filter (the collector's walk over the live
  objects of the process); ``smooth_ratio_with_garbage`` is ``smooth_ms`` plus that, over
  ``numpy_filter_ms`` (``smooth_ms`` itself excludes it, as it excludes every variant's
  collections);
- ``max_abs_diff``: max |rxspike filter mean - numpy filter mean| over all steps;
- ``free_energy_rel_err``: |sum of the per-step free energies + log p(y_1:N)| / |log p(y_1:N)|,
  with ``log p`` from the numpy filter's innovations.

Times are medians over ``--repeats`` rounds; each round runs every variant once, one after the
other, so machine load affects them alike, each followed by a full garbage collection (timed on
its own, not in the variant's time), so that no variant pays for collecting another's cyclic
garbage (RxInfer reports 11.2 ms / 91.5 ms on an M4 Max).
"""

from __future__ import annotations

import argparse
import gc
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import reactivex

from rxspike._args import add_json_flags, emit_json
from rxspike.gaussian import Gaussian
from rxspike.models.operators import kalman_filter, rts_smoother
from rxspike.models.state_space import FilterSlice, build_chain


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


def numpy_log_evidence(ys: list[np.ndarray]) -> float:
    """``log p(y_1:N)`` from the innovations of a plain numpy Kalman filter (the oracle)."""
    A, P, B, Q, prior = model()
    m, V = prior.mean.copy(), prior.cov.copy()
    total = 0.0
    for y in ys:
        m = A @ m
        V = A @ V @ A.T + P
        S = B @ V @ B.T + Q
        r = y - B @ m
        total -= 0.5 * (r @ np.linalg.solve(S, r) + np.linalg.slogdet(2 * np.pi * S)[1])
        K = np.linalg.solve(S, B @ V).T
        m = m + K @ r
        V = V - K @ S @ K.T
    return total


def slice_filter(ys: list[np.ndarray], free_energy: bool) -> list[float]:
    """The filter slice stepped directly, with or without its free energy subscribed."""
    A, P, B, Q, prior = model()
    filt = FilterSlice(A, P, B, Q, prior)
    values: list[float] = []
    if free_energy:
        filt.graph.free_energy.subscribe(values.append)
    for y in ys:
        filt.step(y)
    filt.dispose()
    return values


def build(n: int) -> None:
    A, P, B, Q, prior = model()
    build_chain(A, P, B, Q, prior, n).graph.dispose()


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


def interleaved_ms(
    fns: dict[str, Callable[[], Any]], repeats: int
) -> tuple[dict[str, float], dict[str, float]]:
    """Median wall times (ms) of each function and of the full garbage collection right after
    it; each round calls all of them once, in turn."""
    times: dict[str, list[float]] = {name: [] for name in fns}
    collections: dict[str, list[float]] = {name: [] for name in fns}
    gc.collect()
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            stop = time.perf_counter()
            gc.collect()  # this variant's cyclic garbage, not charged to the next one
            collections[name].append((time.perf_counter() - stop) * 1e3)
            times[name].append((stop - start) * 1e3)
    median = statistics.median
    return (
        {name: median(values) for name, values in times.items()},
        {name: median(values) for name, values in collections.items()},
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000, help="number of observations")
    parser.add_argument("--repeats", type=int, default=5, help="repeats (median reported)")
    parser.add_argument("--seed", type=int, default=42, help="simulation seed")
    add_json_flags(parser, "the results")
    args = parser.parse_args()
    ys = simulate(args.n, args.seed)
    rx_filter(ys[:10])  # warm-up (imports, caches)
    slice_filter(ys[:10], True)
    filtered, smoothed = rx_filter(ys), rx_smoother(ys)
    reference = numpy_filter(ys)
    ms, collect_ms = interleaved_ms(
        {
            "numpy": lambda: numpy_filter(ys),
            "filter": lambda: rx_filter(ys),
            "smooth": lambda: rx_smoother(ys),
            "build": lambda: build(args.n),
            "slice": lambda: slice_filter(ys, False),
            "slice_fe": lambda: slice_filter(ys, True),
        },
        args.repeats,
    )
    diff = max(float(np.abs(g.mean - m).max()) for g, m in zip(filtered, reference, strict=True))
    log_evidence = numpy_log_evidence(ys)
    fe_err = abs(sum(slice_filter(ys, True)) + log_evidence) / abs(log_evidence)
    fe_ms = ms["slice_fe"] - ms["slice"]
    garbage_ms = collect_ms["smooth"] - collect_ms["numpy"]
    result = {
        "n_obs": args.n,
        "filter_ms": round(ms["filter"], 2),
        "smooth_ms": round(ms["smooth"], 2),
        "numpy_filter_ms": round(ms["numpy"], 2),
        "build_ms": round(ms["build"], 2),
        "free_energy_ms": round(fe_ms, 2),
        "filter_ratio": round(ms["filter"] / ms["numpy"], 3),
        "smooth_ratio": round(ms["smooth"] / ms["numpy"], 3),
        "free_energy_overhead": round(fe_ms / ms["filter"], 3),
        "smooth_garbage_ms": round(garbage_ms, 2),
        "smooth_ratio_with_garbage": round((ms["smooth"] + garbage_ms) / ms["numpy"], 3),
        "max_abs_diff": diff,
        "free_energy_rel_err": fe_err,
    }
    if len(smoothed) != args.n:
        raise SystemExit(f"smoother returned {len(smoothed)} marginals for {args.n} observations")
    emit_json(args, result)


if __name__ == "__main__":
    main()
