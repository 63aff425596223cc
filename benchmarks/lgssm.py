"""Benchmark: Kalman filtering and RTS smoothing of linear Gaussian state-space models.

Model ``x_t ~ N(A x_{t-1}, Q)``, ``y_t ~ N(C x_t, R)``, ``x_0 ~ prior``; every time is measured
against plain numpy recursions on the same data in the same run.

Without ``--dims`` it runs RxInfer's README 2-D LGSSM and prints one flat JSON object (the
``rxinfer_2d`` keys below). With ``--dims 1,2,3,4,6,8`` it prints
``{"dims": {"1": {...}, ...}, "rxinfer_2d": {...}}``.

RxInfer's model (``rxinfer_2d``): rotation ``A`` (theta = pi/15), observation matrix
``C = diag(1.3, 0.7)``, process noise ``Q = 0.05 I``, observation noise ``R = 10 I``, prior
``x_0 ~ N(0, 100 I)``; ``--n`` (default 1000) observations from a seeded simulation starting at
``x_0 = (10, -10)``. Keys:

- ``filter_ms``: rxspike streaming filter (``observations.pipe(kalman_filter(...))``, one
  reactive time slice, one batch wave per observation);
- ``smooth_ms``: rxspike batch smoother (``rts_smoother``: builds the chain graph of one slice
  per observation and runs one wave, graph construction included);
- ``numpy_filter_ms``: a plain numpy Kalman filter on the same data in the same run;
- ``build_ms``: building the chain graph alone (part of ``smooth_ms``), with its disposal;
- ``free_energy_ms``: the extra time of the streaming filter (a ``FilterSlice`` stepped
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

Random systems (``dims``, one per state dimension ``d``, seeded by ``--seed`` and ``d``):
``A = rho U`` with ``U`` a random orthogonal matrix (QR of a standard normal matrix, signs fixed)
and spectral radius ``rho`` uniform in [0.95, 0.99]; ``C`` standard normal, ``m x d`` with
``m = max(1, d // 2)`` observed components (so that the observation is never square for
``d > 1`` and the unobserved components are seen only through the dynamics);
``Q = 0.1 (I + W W^T / d)`` and ``R = 0.5 (I + V V^T / m)`` with standard normal ``W``
``(d, d)`` and ``V`` ``(m, m)`` (condition numbers a few units); prior ``N(0, 10 I)``;
``--n`` observations simulated from ``x_0 = 0``. Keys per ``d`` (times in ms):

- ``obs_dim``: ``m``;
- ``filter_ms``, ``smooth_ms``, ``build_ms``, ``free_energy_ms`` as above;
- ``numpy_filter_ms``: a plain numpy Kalman filter (means only, as in ``rxinfer_2d``);
- ``numpy_smoother_ms``: a plain numpy Kalman filter followed by the RTS backward pass;
- ``filter_ratio``, ``smooth_ratio``: ``filter_ms`` and ``smooth_ms`` over ``numpy_filter_ms``;
- ``smooth_vs_rts``: ``smooth_ms`` (graph build included) over ``numpy_smoother_ms``;
- ``free_energy_overhead``: ``free_energy_ms`` over ``filter_ms``;
- ``filter_max_abs_diff``, ``smooth_max_abs_diff``: max |rxspike mean - numpy mean| over all
  steps and components (a correctness guard, not a timing);
- ``free_energy_rel_err`` as above.

Times are medians over ``--repeats`` (default 5) interleaved rounds: each round runs every
variant of one system once, starting one variant later than the round before (so the order
rotates and machine load affects all variants alike), each variant followed by a full garbage
collection (timed on its own, not in the variant's time), so that no variant pays for
collecting another's cyclic garbage (RxInfer reports 11.2 ms / 91.5 ms for its model on an
M4 Max).
"""

from __future__ import annotations

import argparse
import gc
import statistics
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
import reactivex

from rxspike import Gaussian, kalman_filter, rts_smoother
from rxspike._args import add_json_flags, emit_json, positive_int
from rxspike.models.state_space import FilterSlice, build_chain


class System(NamedTuple):
    """``x_t ~ N(A x_{t-1}, Q)``, ``y_t ~ N(C x_t, R)``, ``x_0 ~ prior``."""

    A: np.ndarray
    Q: np.ndarray
    C: np.ndarray
    R: np.ndarray
    prior: Gaussian


def model() -> System:
    """The RxInfer README LGSSM."""
    theta = np.pi / 15
    A = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    C = np.diag([1.3, 0.7])
    prior = Gaussian(np.zeros(2), 100.0 * np.eye(2))
    return System(A, 0.05 * np.eye(2), C, 10.0 * np.eye(2), prior)


def _spd(rng: np.random.Generator, n: int, scale: float) -> np.ndarray:
    W = rng.standard_normal((n, n))
    return scale * (np.eye(n) + W @ W.T / n)


def random_system(d: int, seed: int) -> System:
    """A seeded random stable ``d``-D system (see the module docstring)."""
    rng = np.random.default_rng([seed, d])
    U, T = np.linalg.qr(rng.standard_normal((d, d)))
    U = U * np.sign(np.diag(T))  # Haar-distributed orthogonal
    A = rng.uniform(0.95, 0.99) * U
    m = max(1, d // 2)
    C = rng.standard_normal((m, d))
    return System(A, _spd(rng, d, 0.1), C, _spd(rng, m, 0.5), Gaussian(np.zeros(d), 10 * np.eye(d)))


def simulate(system: System, n: int, seed: int, x0: np.ndarray) -> list[np.ndarray]:
    """``n`` observations of ``system`` from the state ``x0``."""
    A, Q, C, R, _ = system
    rng = np.random.default_rng(seed)
    x = x0
    ys = []
    for _ in range(n):
        x = rng.multivariate_normal(A @ x, Q)
        ys.append(rng.multivariate_normal(C @ x, R))
    return ys


def numpy_filter(system: System, ys: list[np.ndarray]) -> list[np.ndarray]:
    """Plain numpy Kalman filter (predict, update) returning the filtered means."""
    A, Q, C, R, prior = system
    m, V = prior.mean.copy(), prior.cov.copy()
    means = []
    for y in ys:
        m = A @ m
        V = A @ V @ A.T + Q
        S = C @ V @ C.T + R
        K = np.linalg.solve(S, C @ V).T
        m = m + K @ (y - C @ m)
        V = V - K @ S @ K.T
        means.append(m)
    return means


def numpy_smoother(system: System, ys: list[np.ndarray]) -> list[np.ndarray]:
    """Plain numpy Kalman filter then RTS backward pass, returning the smoothed means."""
    A, Q, C, R, prior = system
    m, V = prior.mean.copy(), prior.cov.copy()
    filtered, predicted = [], []
    for y in ys:
        m = A @ m
        V = A @ V @ A.T + Q
        predicted.append((m, V))
        S = C @ V @ C.T + R
        K = np.linalg.solve(S, C @ V).T
        m = m + K @ (y - C @ m)
        V = V - K @ S @ K.T
        filtered.append((m, V))
    means = [m]
    for t in range(len(ys) - 2, -1, -1):
        mf, Vf = filtered[t]
        mp, Vp = predicted[t + 1]
        J = np.linalg.solve(Vp, A @ Vf).T  # Vf A^T Vp^-1 (Vp symmetric)
        m = mf + J @ (m - mp)
        V = Vf + J @ (V - Vp) @ J.T
        means.append(m)
    return means[::-1]


def numpy_log_evidence(system: System, ys: list[np.ndarray]) -> float:
    """``log p(y_1:N)`` from the innovations of a plain numpy Kalman filter (the oracle)."""
    A, Q, C, R, prior = system
    m, V = prior.mean.copy(), prior.cov.copy()
    total = 0.0
    for y in ys:
        m = A @ m
        V = A @ V @ A.T + Q
        S = C @ V @ C.T + R
        r = y - C @ m
        total -= 0.5 * (r @ np.linalg.solve(S, r) + np.linalg.slogdet(2 * np.pi * S)[1])
        K = np.linalg.solve(S, C @ V).T
        m = m + K @ r
        V = V - K @ S @ K.T
    return total


def slice_filter(system: System, ys: list[np.ndarray], free_energy: bool) -> list[float]:
    """The filter slice stepped directly, with or without its free energy subscribed."""
    filt = FilterSlice(*system)
    values: list[float] = []
    if free_energy:
        filt.graph.free_energy.subscribe(values.append)
    for y in ys:
        filt.step(y)
    filt.dispose()
    return values


def build(system: System, n: int) -> None:
    build_chain(*system, n).graph.dispose()


def rx_filter(system: System, ys: list[np.ndarray]) -> list[Gaussian]:
    out: list[Gaussian] = []
    reactivex.from_iterable(ys).pipe(kalman_filter(*system)).subscribe(out.append)
    return out


def rx_smoother(system: System, ys: list[np.ndarray]) -> list[Gaussian]:
    out: list[list[Gaussian]] = []
    reactivex.from_iterable(ys).pipe(rts_smoother(*system)).subscribe(out.append)
    return out[0]


def interleaved_ms(
    fns: dict[str, Callable[[], Any]], repeats: int
) -> tuple[dict[str, float], dict[str, float]]:
    """Median wall times (ms) of each function and of the full garbage collection right after
    it; each round calls all of them once, round ``r`` starting with the ``r``-th (rotated)."""
    names = list(fns)
    times: dict[str, list[float]] = {name: [] for name in names}
    collections: dict[str, list[float]] = {name: [] for name in names}
    gc.collect()
    for r in range(repeats):
        for i in range(len(names)):
            name = names[(r + i) % len(names)]
            start = time.perf_counter()
            fns[name]()
            stop = time.perf_counter()
            gc.collect()  # this variant's cyclic garbage, not charged to the next one
            collections[name].append((time.perf_counter() - stop) * 1e3)
            times[name].append((stop - start) * 1e3)
    median = statistics.median
    return (
        {name: median(values) for name, values in times.items()},
        {name: median(values) for name, values in collections.items()},
    )


def _max_abs_diff(got: list[Gaussian], want: list[np.ndarray], what: str) -> float:
    if len(got) != len(want):
        raise SystemExit(f"{what} returned {len(got)} marginals for {len(want)} observations")
    return max(float(np.abs(g.mean - m).max()) for g, m in zip(got, want, strict=True))


def _variants(system: System, ys: list[np.ndarray]) -> dict[str, Callable[[], Any]]:
    return {
        "numpy": lambda: numpy_filter(system, ys),
        "numpy_rts": lambda: numpy_smoother(system, ys),
        "filter": lambda: rx_filter(system, ys),
        "smooth": lambda: rx_smoother(system, ys),
        "build": lambda: build(system, len(ys)),
        "slice": lambda: slice_filter(system, ys, False),
        "slice_fe": lambda: slice_filter(system, ys, True),
    }


def _warm_up(system: System, ys: list[np.ndarray]) -> None:
    """Imports, caches and compiled kernels of this shape, before any timing."""
    for fn in _variants(system, ys[:10]).values():
        fn()


def _fe_rel_err(system: System, ys: list[np.ndarray]) -> float:
    log_evidence = numpy_log_evidence(system, ys)
    return abs(sum(slice_filter(system, ys, True)) + log_evidence) / abs(log_evidence)


def rxinfer_2d(n: int, seed: int, repeats: int) -> dict[str, Any]:
    """The ``rxinfer_2d`` keys (see the module docstring)."""
    system = model()
    ys = simulate(system, n, seed, np.array([10.0, -10.0]))
    _warm_up(system, ys)
    variants = _variants(system, ys)
    del variants["numpy_rts"]
    ms, collect_ms = interleaved_ms(variants, repeats)
    diff = _max_abs_diff(rx_filter(system, ys), numpy_filter(system, ys), "filter")
    if len(rx_smoother(system, ys)) != n:
        raise SystemExit(f"smoother did not return {n} marginals")
    fe_ms = ms["slice_fe"] - ms["slice"]
    garbage_ms = collect_ms["smooth"] - collect_ms["numpy"]
    return {
        "n_obs": n,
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
        "free_energy_rel_err": _fe_rel_err(system, ys),
    }


def random_dim(d: int, n: int, seed: int, repeats: int) -> dict[str, Any]:
    """The keys of one random ``d``-D system (see the module docstring)."""
    system = random_system(d, seed)
    ys = simulate(system, n, seed + d, np.zeros(d))
    _warm_up(system, ys)
    ms, _ = interleaved_ms(_variants(system, ys), repeats)
    fe_ms = ms["slice_fe"] - ms["slice"]
    return {
        "n_obs": n,
        "obs_dim": system.C.shape[0],
        "filter_ms": round(ms["filter"], 2),
        "smooth_ms": round(ms["smooth"], 2),
        "numpy_filter_ms": round(ms["numpy"], 2),
        "numpy_smoother_ms": round(ms["numpy_rts"], 2),
        "build_ms": round(ms["build"], 2),
        "free_energy_ms": round(fe_ms, 2),
        "filter_ratio": round(ms["filter"] / ms["numpy"], 3),
        "smooth_ratio": round(ms["smooth"] / ms["numpy"], 3),
        "smooth_vs_rts": round(ms["smooth"] / ms["numpy_rts"], 3),
        "free_energy_overhead": round(fe_ms / ms["filter"], 3),
        "filter_max_abs_diff": _max_abs_diff(
            rx_filter(system, ys), numpy_filter(system, ys), "filter"
        ),
        "smooth_max_abs_diff": _max_abs_diff(
            rx_smoother(system, ys), numpy_smoother(system, ys), "smoother"
        ),
        "free_energy_rel_err": _fe_rel_err(system, ys),
    }


def _dims(text: str) -> list[int]:
    try:
        dims = [int(part) for part in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers >= 1, got {text!r}"
        ) from None
    if not dims or min(dims) < 1 or len(set(dims)) != len(dims):
        raise argparse.ArgumentTypeError(
            f"expected distinct comma-separated integers >= 1, got {text!r}"
        )
    return dims


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000, help="number of observations")
    parser.add_argument(
        "--repeats", type=positive_int, default=5,
        help="interleaved rounds (median reported; the issue's measurements use at least 5)",
    )
    parser.add_argument("--seed", type=int, default=42, help="simulation (and system) seed")
    parser.add_argument(
        "--dims", type=_dims, default=None, metavar="D,D,...",
        help="also run a seeded random stable system of each state dimension (e.g. 1,2,3,4,6,8)",
    )
    add_json_flags(parser, "the results")
    args = parser.parse_args()
    reference = rxinfer_2d(args.n, args.seed, args.repeats)
    if args.dims is None:
        emit_json(args, reference)
        return
    per_dim = {str(d): random_dim(d, args.n, args.seed, args.repeats) for d in args.dims}
    text = "\n".join(
        f"d={d}: " + ", ".join(f"{key} {value}" for key, value in record.items())
        for d, record in [*per_dim.items(), ("2 (rxinfer)", reference)]
    )
    emit_json(args, {"dims": per_dim, "rxinfer_2d": reference}, text)


if __name__ == "__main__":
    main()
