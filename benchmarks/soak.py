"""Soak: long streams through the filters and a long agent run keep memory flat and the
per-observation time free of a tail.

Three runs (defaults; ``--quick`` divides them for the test suite):

- 1,000,000 observations of the RxInfer README LGSSM (:mod:`benchmarks.lgssm`) through
  ``observations.pipe(kalman_filter(...))``, one ``Subject.on_next`` per observation;
- 200,000 observations of a pendulum (``f(x) = (x0 + dt x1, x1 - dt sin x0)``, position
  observed) through ``nonlinear_filter`` (unscented, the default);
- 10,000 steps of the reference Mountain Car agent (``act``, ``env.step``, ``observe``; the
  parking environment never ends an episode).

Each run streams twice, from the same seeded data: a *timed* pass (``perf_counter_ns`` around
every observation, into a preallocated array; also the thread's CPU time, ``cpu_*``) and a
*traced* pass under ``tracemalloc`` (which slows the program several times, hence the separate
pass). Reported per run: the median, p99 and max time per observation (us),
``p99_over_median`` (target <= 3; ``tail_ok`` judges the CPU-time ratio, since on a shared
machine the wall-clock tail also holds the waits for a core), the traced memory at
every tenth of the traced pass, ``growth_bytes`` = traced memory at the end less at the 10 %
mark (target <= 1 MB: ``flat``), and the ``top_growth`` of a ``tracemalloc`` snapshot diff
between those two points (file:line, bytes and blocks allocated in between and still alive),
so that a growth names the object that grows. Baseline measured in the same run: a plain
numpy Kalman filter step on the same data (``numpy_kalman_*``, timed the same way: its median
and its tail, which on a shared machine shows what the machine alone adds to the tail of a
step of that cost), and ``kalman_over_numpy``.

    python benchmarks/soak.py --json            # the full soak (tens of minutes)
    python benchmarks/soak.py --quick --json    # a few seconds (tests/test_soak.py)
    python benchmarks/soak.py --runs agent --passes traced --json   # one part of it
"""

from __future__ import annotations

import argparse
import gc
import time
import tracemalloc
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from reactivex.subject import Subject

import rxspike.mountain_car  # noqa: F401  (registers the environment)
from rxspike._args import add_json_flags, emit_json
from rxspike.gaussian import Gaussian
from rxspike.models.operators import kalman_filter, nonlinear_filter
from rxspike.mountain_car import ENV_ID, mountain_car_agent

FULL = {"kalman_filter": 1_000_000, "nonlinear_filter": 200_000, "agent": 10_000}
QUICK_DIVISOR = {"kalman_filter": 1000, "nonlinear_filter": 1000, "agent": 500}
MARKS = 10
"""Traced memory is read at every tenth of a traced pass."""
FLAT_BYTES = 1_000_000
TAIL_RATIO = 3.0


def lgssm() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, Gaussian]:
    """The RxInfer README LGSSM (as in ``benchmarks/lgssm.py``): A, process noise, C, R, prior."""
    theta = np.pi / 15
    A = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    return (
        A,
        0.05 * np.eye(2),
        np.diag([1.3, 0.7]),
        10.0 * np.eye(2),
        Gaussian(np.zeros(2), 100.0 * np.eye(2)),
    )


def lgssm_observations(n: int, seed: int) -> np.ndarray:
    """``n`` observations ``(n, 2)`` of :func:`lgssm` from ``x_0 = (10, -10)``."""
    A, P, C, R, _ = lgssm()
    rng = np.random.default_rng(seed)
    w = rng.multivariate_normal(np.zeros(2), P, size=n)
    v = rng.multivariate_normal(np.zeros(2), R, size=n)
    ys = np.empty((n, 2))
    x = np.array([10.0, -10.0])
    for t in range(n):
        x = A @ x + w[t]
        ys[t] = C @ x + v[t]
    return ys


DT = 0.05


def pendulum(x: np.ndarray) -> np.ndarray:
    """One Euler step of a pendulum, state ``(angle, angular velocity)``, ``dt = 0.05``."""
    return np.array([x[0] + DT * x[1], x[1] - DT * 9.81 * np.sin(x[0])])


def pendulum_observations(n: int, seed: int) -> np.ndarray:
    """``n`` noisy angle observations ``(n, 1)`` of the pendulum from ``(1, 0)``."""
    rng = np.random.default_rng(seed)
    ys = np.empty((n, 1))
    x = np.array([1.0, 0.0])
    for t in range(n):
        x = pendulum(x) + rng.normal(0.0, 1e-2, 2)
        ys[t, 0] = x[0] + rng.normal(0.0, 0.1)
    return ys


@dataclass
class Stream:
    """A run: ``open()`` returns a per-item step function (and a closer); ``n`` items."""

    name: str
    n: int
    open: Callable[[], tuple[Callable[[int], Any], Callable[[], None]]]


def filter_stream(name: str, operator: Callable[[], Any], ys: np.ndarray) -> Stream:
    """Observations ``ys`` pushed one by one through ``Subject().pipe(operator())``; the
    subscriber keeps the latest posterior only."""

    def open_() -> tuple[Callable[[int], Any], Callable[[], None]]:
        subject: Subject = Subject()
        latest: list[Gaussian] = []
        errors: list[BaseException] = []

        def keep(posterior: Gaussian) -> None:
            latest[:] = [posterior]

        subject.pipe(operator()).subscribe(keep, errors.append)

        def step(t: int) -> None:
            subject.on_next(ys[t])
            if errors:
                raise RuntimeError(f"{name}: the stream failed at observation {t}: {errors[0]}")

        return step, subject.on_completed

    return Stream(name, len(ys), open_)


def agent_stream(steps: int) -> Stream:
    """The reference Mountain Car agent (horizon 20, goal 0.5, seed 0) for ``steps`` steps."""

    def open_() -> tuple[Callable[[int], Any], Callable[[], None]]:
        agent = mountain_car_agent("reference", horizon=20, goal=0.5, seed=0)
        env = gym.make(ENV_ID, goal=0.5, max_episode_steps=steps + 1)
        obs, _ = env.reset(seed=0)
        agent.reset(obs)

        def step(_t: int) -> None:
            obs, *_ = env.step(agent.act())
            agent.observe(obs)

        def close() -> None:
            agent.dispose()
            env.close()

        return step, close

    return Stream("agent", steps, open_)


def _percentiles(ns: np.ndarray, prefix: str) -> dict[str, float]:
    us = ns / 1e3
    median, p99 = float(np.median(us)), float(np.percentile(us, 99))
    return {
        f"{prefix}median_us": round(median, 2),
        f"{prefix}p99_us": round(p99, 2),
        f"{prefix}max_us": round(float(us.max()), 1),
        f"{prefix}p99_over_median": round(p99 / median, 3),
    }


def timed_pass(stream: Stream) -> dict[str, float]:
    """Time every item, in wall-clock time and in this thread's CPU time (ns, preallocated
    arrays): median, p99, max (us) and p99 / median of each. On a shared machine the wall
    clock's tail also holds the time the process waited for a core; the CPU-time tail is
    the program's own (a garbage collection, a growing structure)."""
    step, close = stream.open()
    wall_ns = np.empty(stream.n, dtype=np.int64)
    cpu_ns = np.empty(stream.n, dtype=np.int64)
    clock, cpu = time.perf_counter_ns, time.thread_time_ns
    start = time.perf_counter()
    for t in range(stream.n):
        t0, c0 = clock(), cpu()
        step(t)
        cpu_ns[t] = cpu() - c0
        wall_ns[t] = clock() - t0
    wall = time.perf_counter() - start
    close()
    out = {"wall_s": round(wall, 2), **_percentiles(wall_ns, ""), **_percentiles(cpu_ns, "cpu_")}
    out["tail_ok"] = out["cpu_p99_over_median"] <= TAIL_RATIO
    return out


def _top(after: tracemalloc.Snapshot, before: tracemalloc.Snapshot, k: int) -> list[dict]:
    stats = after.compare_to(before, "lineno")
    stats.sort(key=lambda s: s.size_diff, reverse=True)
    return [
        {
            "where": f"{s.traceback[0].filename}:{s.traceback[0].lineno}",
            "size_diff": s.size_diff,
            "count_diff": s.count_diff,
        }
        for s in stats[:k]
        if s.size_diff > 0
    ]


def traced_pass(stream: Stream, top: int = 5) -> dict[str, Any]:
    """Traced memory at every tenth of the stream; growth from the 10 % mark to the end and
    the snapshot diff of those two points. The 10 % snapshot is taken before the 10 % reading
    (the snapshot object is itself traced), the end reading before the end snapshot."""
    gc.collect()
    tracemalloc.start()
    try:
        step, close = stream.open()
        marks: list[int] = []
        cuts = {max(1, (stream.n * j) // MARKS) for j in range(1, MARKS + 1)}
        first = min(cuts)
        before = None
        for t in range(stream.n):
            step(t)
            if t + 1 in cuts:
                if t + 1 == first:
                    before = tracemalloc.take_snapshot()
                marks.append(tracemalloc.get_traced_memory()[0])
        end = tracemalloc.get_traced_memory()[0]
        after = tracemalloc.take_snapshot()
        close()
    finally:
        tracemalloc.stop()
    growth = end - marks[0]
    return {
        "marks_bytes": marks,
        "growth_bytes": growth,
        "flat": growth <= FLAT_BYTES,
        "top_growth": _top(after, before, top) if before is not None else [],
    }


def numpy_kalman(ys: np.ndarray) -> dict[str, float]:
    """A plain numpy Kalman step (predict, update) over ``ys``, timed as :func:`timed_pass`
    times an item: the baseline of the Kalman run's median and of its tail (what the machine
    alone adds to a step of the same cost)."""
    A, P, C, R, prior = lgssm()
    m, V = prior.mean.copy(), prior.cov.copy()
    wall_ns = np.empty(len(ys), dtype=np.int64)
    cpu_ns = np.empty(len(ys), dtype=np.int64)
    clock, cpu = time.perf_counter_ns, time.thread_time_ns
    for t, y in enumerate(ys):
        t0, c0 = clock(), cpu()
        m = A @ m
        V = A @ V @ A.T + P
        S = C @ V @ C.T + R
        K = np.linalg.solve(S, C @ V).T
        m = m + K @ (y - C @ m)
        V = V - K @ S @ K.T
        cpu_ns[t] = cpu() - c0
        wall_ns[t] = clock() - t0
    return {**_percentiles(wall_ns, "numpy_kalman_"), **_percentiles(cpu_ns, "numpy_kalman_cpu_")}


def streams(sizes: dict[str, int], seed: int) -> Iterator[Stream]:
    """The runs named in ``sizes`` (keys of :data:`FULL`), each of its size."""
    if "kalman_filter" in sizes:
        A, P, C, R, prior = lgssm()
        yield filter_stream(
            "kalman_filter",
            lambda: kalman_filter(A, P, C, R, prior),
            lgssm_observations(sizes["kalman_filter"], seed),
        )
    if "nonlinear_filter" in sizes:
        yield filter_stream(
            "nonlinear_filter",
            lambda: nonlinear_filter(
                pendulum,
                1e-4 * np.eye(2),
                np.array([[1.0, 0.0]]),
                np.array([[0.01]]),
                Gaussian(np.array([1.0, 0.0]), 0.1 * np.eye(2)),
            ),
            pendulum_observations(sizes["nonlinear_filter"], seed),
        )
    if "agent" in sizes:
        yield agent_stream(sizes["agent"])


def soak(
    sizes: dict[str, int], seed: int = 0, passes: tuple[str, ...] = ("timed", "traced")
) -> dict[str, Any]:
    """Run every stream of ``sizes`` (the timed pass, then the traced pass, or only those in
    ``passes``); the JSON-ready record."""
    record: dict[str, Any] = {"sizes": dict(sizes), "passes": list(passes)}
    for stream in streams(sizes, seed):
        result: dict[str, Any] = {"items": stream.n}
        if "timed" in passes:
            result.update(timed_pass(stream))
        if "traced" in passes:
            result.update(traced_pass(stream))
        record[stream.name] = result
        if stream.name == "kalman_filter" and "timed" in passes:
            baseline = numpy_kalman(lgssm_observations(min(stream.n, 100_000), seed))
            record.update(baseline)
            record["kalman_over_numpy"] = round(
                result["median_us"] / baseline["numpy_kalman_median_us"], 2
            )
    if "traced" in passes:
        record["all_flat"] = all(record[s]["flat"] for s in sizes)
    if "timed" in passes:
        record["all_tails_ok"] = all(record[s]["tail_ok"] for s in sizes)
    return record


def text(record: dict[str, Any]) -> str:
    lines = []
    for name in record["sizes"]:
        r = record[name]
        line = f"{name:17} {r['items']:>8} items"
        if "median_us" in r:
            line += (
                f"  median {r['median_us']:9.1f} us  p99 {r['p99_us']:9.1f} us "
                f"({r['p99_over_median']:.2f}x; CPU time {r['cpu_p99_over_median']:.2f}x)"
            )
        if "growth_bytes" in r:
            line += (
                f"  growth {r['growth_bytes'] / 1e3:8.1f} kB  {'flat' if r['flat'] else 'GROWS'}"
            )
        lines.append(line)
    if "numpy_kalman_median_us" in record:
        lines.append(
            f"numpy Kalman step {record['numpy_kalman_median_us']} us (CPU-time p99 "
            f"{record['numpy_kalman_cpu_p99_over_median']:.2f}x its median)"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_json_flags(parser, "the soak results")
    parser.add_argument("--quick", action="store_true", help="short runs (a few seconds)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--runs",
        default=",".join(FULL),
        help="comma-separated runs among %(default)s (separate processes can share the work)",
    )
    parser.add_argument(
        "--passes", default="timed,traced", help="comma-separated passes among %(default)s"
    )
    args = parser.parse_args()
    runs = [r for r in args.runs.split(",") if r]
    passes = tuple(p for p in args.passes.split(",") if p)
    if not runs or set(runs) - set(FULL) or not passes or set(passes) - {"timed", "traced"}:
        parser.error(f"--runs takes names among {list(FULL)}, --passes among timed, traced")
    sizes = {k: (FULL[k] // QUICK_DIVISOR[k] if args.quick else FULL[k]) for k in runs}
    record = soak(sizes, args.seed, passes)
    record["quick"] = args.quick
    emit_json(args, record, text(record))


if __name__ == "__main__":
    main()
