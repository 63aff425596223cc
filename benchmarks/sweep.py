"""Benchmark sweeps: 20 reference Mountain Car episodes serially against a 2-worker LocalCluster.

Every run goes through :func:`rxspike.sweep.run_sweep` into a fresh folder (nothing is
skipped): serially in this process, or on a new ``distributed.LocalCluster(n_workers=2,
threads_per_worker=1)`` with the sweep's Dask settings
(:data:`rxspike.sweep.execute.QUIET_CONFIG`), as ``rxspike sweep`` starts it. With
``--rounds 2`` the order is serial, cluster, cluster, serial (ABBA) and the means are reported.

Per-process start-up is outside the timed runs and reported on its own, for both sides alike:
this process and each worker first import the application and run one 1-step episode (which
loads numba's kernels from the disk cache, about 1 s of CPU per process): ``serial_warmup_s``,
and ``cluster_startup_s`` (cluster start, worker imports and that warm-up). In a real sweep the
first episode on each worker pays it instead (its row says so).

Keys: ``serial_s`` and ``cluster_s`` (first submission to last row written; the cluster's
shutdown is excluded), ``speedup = serial_s / cluster_s``, ``speedup_with_startup`` (both
sides' start-up included), ``overhead_per_task_ms = (workers * cluster_s - sum of the tasks'
own times) / episodes`` (worker time not spent in episodes: scheduling, transfer, idle tail),
the CPU seconds the episodes took in each mode (equal work; wall time above CPU time means the
processes waited for a core), ``cpu_bound_speedup_estimate`` (serial CPU seconds over the
busiest worker's CPU seconds: what idle cores would give, scheduling aside),
``identical_actions`` (every episode's action hash equal in every run), the 1-minute load
average before and after, and ``other_processes_cpu_s`` (per timed run, the CPU seconds that
processes other than this one and its workers used meanwhile, from psutil, which comes with
distributed; near 0 on an idle machine): the measured speedup needs idle cores.

    python benchmarks/sweep.py --json
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import distributed
import psutil

from rxspike._args import add_json_flags, emit_json
from rxspike.mountain_car.sweep import APPLICATION
from rxspike.sweep import Grid, episode_row, run_sweep
from rxspike.sweep.execute import local_cluster
from rxspike.sweep.plugin import EpisodeImports


def warm_up() -> None:
    """Import the application and load numba's kernels in this process (one short episode)."""
    row = episode_row(APPLICATION, {"controller": "reference", "steps": 1, "horizon": 2})
    assert row["status"] == "ok", row["error"]


def others_cpu_s() -> float:
    """CPU seconds the machine has used since boot minus those of this process and its
    children (the workers): a difference over a run is the other processes' load."""
    t = psutil.cpu_times()
    busy = t.user + t.nice + t.system + getattr(t, "irq", 0.0) + getattr(t, "softirq", 0.0)
    me = psutil.Process()
    own = 0.0
    for proc in [me, *me.children(recursive=True)]:
        try:
            c = proc.cpu_times()
        except psutil.NoSuchProcess:
            continue
        own += c.user + c.system
    return busy - own


def cluster_run(grid: Grid, folder: str, workers: int) -> tuple:
    """(outcome, start-up s, total s, other processes' CPU s) of one run on a new LocalCluster."""
    t0 = time.perf_counter()
    with (
        local_cluster(workers) as cluster,
        distributed.Client(cluster) as client,
    ):
        client.register_plugin(EpisodeImports(APPLICATION))
        client.run(warm_up)
        startup_s = time.perf_counter() - t0
        others = others_cpu_s()
        outcome = run_sweep(grid, folder, application=APPLICATION, client=client, progress=False)
        others = others_cpu_s() - others
    return outcome, startup_s + outcome.startup_s, time.perf_counter() - t0, others


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_json_flags(parser, "the results")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--rounds", type=int, choices=(1, 2), default=1, help="2: ABBA")
    args = parser.parse_args()
    grid = Grid(
        {"seed": list(range(args.episodes))},
        {"controller": "reference", "steps": args.steps, "horizon": 20, "obs_noise": 1e-4},
    )
    order = (
        ["serial", "cluster"] if args.rounds == 1 else ["serial", "cluster", "cluster", "serial"]
    )
    load_before = os.getloadavg()[0]
    runs: dict[str, list] = {"serial": [], "cluster": []}
    others: dict[str, list] = {"serial": [], "cluster": []}
    totals, startups, warmups = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i, mode in enumerate(order):
            folder = os.path.join(tmp, f"{i}-{mode}")
            if mode == "serial":
                t0 = time.perf_counter()
                warm_up()
                warmups.append(time.perf_counter() - t0)
                before = others_cpu_s()
                quiet = {"serial": True, "progress": False}
                runs[mode].append(run_sweep(grid, folder, application=APPLICATION, **quiet))
                others[mode].append(others_cpu_s() - before)
            else:
                outcome, startup_s, total_s, other_s = cluster_run(grid, folder, args.workers)
                runs[mode].append(outcome)
                others[mode].append(other_s)
                startups.append(startup_s)
                totals.append(total_s)

    def mean(values: list[float]) -> float:
        return sum(values) / len(values)

    serial_s = mean([o.run_s for o in runs["serial"]])
    cluster_s = mean([o.run_s for o in runs["cluster"]])
    startup_s = mean(startups)
    warmup_s = warmups[0]  # the first one: later ones find the process warm
    busy_s = mean([sum(r["task_s"] for r in o.rows) for o in runs["cluster"]])
    # CPU-bound estimate of the speedup on idle cores: serial CPU over the busiest worker's CPU
    per_worker: dict[str, float] = {}
    for row in runs["cluster"][0].rows:
        per_worker[row["worker"]] = per_worker.get(row["worker"], 0.0) + row["cpu_s"]
    serial_cpu = mean([sum(r["cpu_s"] for r in o.rows) for o in runs["serial"]])
    hashes = [[r["actions_sha256"] for r in o.rows] for o in runs["serial"] + runs["cluster"]]
    results = {
        "episodes": args.episodes,
        "steps": args.steps,
        "workers": args.workers,
        "order": order,
        "serial_s": round(serial_s, 3),
        "cluster_s": round(cluster_s, 3),
        "speedup": round(serial_s / cluster_s, 3),
        "overhead_per_task_ms": round(1e3 * (args.workers * cluster_s - busy_s) / args.episodes, 1),
        "serial_warmup_s": round(warmup_s, 3),
        "cluster_startup_s": round(startup_s, 3),
        "cluster_total_s": round(mean(totals), 3),
        "speedup_with_startup": round((warmup_s + serial_s) / (startup_s + cluster_s), 3),
        "serial_runs_s": [round(o.run_s, 3) for o in runs["serial"]],
        "cluster_runs_s": [round(o.run_s, 3) for o in runs["cluster"]],
        "serial_cpu_s": round(serial_cpu, 3),
        "cluster_cpu_s": round(mean([sum(r["cpu_s"] for r in o.rows) for o in runs["cluster"]]), 3),
        "cluster_busiest_worker_cpu_s": round(max(per_worker.values()), 3),
        "cpu_bound_speedup_estimate": round(serial_cpu / max(per_worker.values()), 3),
        "cluster_task_sum_s": round(busy_s, 3),
        "failed": sum(o.failed for o in runs["serial"] + runs["cluster"]),
        "identical_actions": all(h == hashes[0] for h in hashes),
        "workers_used": len({r["worker"] for r in runs["cluster"][0].rows}),
        "cpu_count": os.cpu_count(),
        "load_avg_1min_before": round(load_before, 2),
        "load_avg_1min_after": round(os.getloadavg()[0], 2),
        "other_processes_cpu_s": {m: [round(v, 2) for v in others[m]] for m in others},
        "goal": {"speedup_min": 1.6, "on": "2 idle cores"},
    }
    emit_json(args, results)


if __name__ == "__main__":
    main()
