"""Benchmark: the event-queue simulator (rxspike.sim.simulate_queue).

1. Recurrent E/I network (default 240 excitatory + 60 inhibitory LIF neurons, dense random
   weights E->E, E->I (1 ms delay), I->E, I->I, plus a rank-2 NEF-style recurrent E->E
   connection), 0.5 s: queue events (spikes + deliveries) per second and neuron updates per
   second, per backend (numba timed after a warm-up call, numpy on a shorter run).
2. The same feed-forward NEF pre -> post network (200 -> 200 neurons, squared function,
   0.2 s) through simulate_network and through the queue in the same run, with the largest
   spike-time difference between the two.

Prints one JSON object with ``--json``.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from rxspike._args import add_json_flags, emit_json
from rxspike.nef import Ensemble, build_connection, build_ensemble
from rxspike.sim import (
    Connection,
    Population,
    available_backends,
    simulate_network,
    simulate_queue,
)


def recurrent(ne: int, ni: int, seed: int) -> tuple[list[Population], list[Connection]]:
    rng = np.random.default_rng(seed)
    pops = [
        Population("E", rng.uniform(0.9, 1.6, ne)),
        Population("I", rng.uniform(0.8, 1.2, ni), tau_rc=0.01, tau_ref=0.001),
    ]
    s = 10.0 / ne
    conns = [
        Connection("E", "E", 0.005, weights=rng.uniform(0, 0.0008 * s, (ne, ne))),
        Connection("I", "E", 0.005, weights=-rng.uniform(0, 0.004 * s, (ne, ni))),
        Connection("E", "I", 0.003, weights=rng.uniform(0, 0.001 * s, (ni, ne)), delay=0.001),
        Connection("I", "I", 0.003, weights=-rng.uniform(0, 0.001 * s, (ni, ni))),
        Connection(
            "E",
            "E",
            0.005,
            encoders=rng.normal(0, 1, (ne, 2)),
            decoders=rng.normal(0, 0.0002 * s, (ne, 2)),
            name="E->E (rank 2)",
        ),
    ]
    return pops, conns


def timed(fn, repeat: int) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def bench_recurrent(ne: int, ni: int, t_end: float, backend: str, repeat: int) -> dict:
    pops, conns = recurrent(ne, ni, 0)
    secs, res = timed(
        lambda: simulate_queue(pops, conns, t_end=t_end, seed=1, backend=backend), repeat
    )
    return {
        "backend": backend,
        "neurons": ne + ni,
        "t_end_s": t_end,
        "seconds": secs,
        "spikes": res.n_spikes,
        "deliveries": res.n_deliveries,
        "neuron_updates": res.n_updates,
        "events_per_s": res.events / secs,
        "neuron_updates_per_s": res.n_updates / secs,
        "mean_rate_hz": res.n_spikes / (ne + ni) / t_end,
    }


def bench_feed_forward(backend: str, repeat: int) -> dict:
    pre = build_ensemble(Ensemble(200, domain=(-1, 1)), seed=1)
    post = build_ensemble(Ensemble(200, domain=(-0.2, 1.2)), seed=2)
    conn = build_connection(pre, post, lambda x: x[:, 0] ** 2, remove_mean=True)
    x, t_end, tau_s = np.array([0.5]), 0.2, 0.005
    rng = np.random.default_rng(0)
    vp, vq = rng.uniform(0, 1, (1, 200)), rng.uniform(0, 1, (1, 200))
    t_net, net = timed(
        lambda: simulate_network(
            conn,
            x[None],
            window=t_end,
            settle=0.0,
            tau_s=tau_s,
            backend=backend,
            pre_voltage=vp,
            post_voltage=vq,
        ),
        repeat,
    )
    pops = [
        Population.from_ensemble("pre", pre, x),
        Population.from_ensemble("post", post, conn.decoders.offset),
    ]
    cons = [Connection.from_nef(conn, "pre", "post", tau_s)]
    t_q, q = timed(
        lambda: simulate_queue(
            pops,
            cons,
            t_end=t_end,
            initial_voltage={"pre": vp[0], "post": vq[0]},
            backend=backend,
        ),
        repeat,
    )
    same = np.array_equal(q.spikes["post"].counts, net.post_spikes.counts)
    diff = float(np.max(np.abs(q.spikes["post"].times - net.post_spikes.times))) if same else None
    return {
        "backend": backend,
        "pre_spikes": net.pre.events,
        "post_spikes": net.post_spikes.n_spikes,
        "simulate_network_s": t_net,
        "simulate_queue_s": t_q,
        "queue_events_per_s": q.events / t_q,
        "network_events_per_s": net.events / t_net,
        "same_counts": bool(same),
        "max_spike_time_diff_s": diff,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    add_json_flags(ap, "the results")
    ap.add_argument("--ne", type=int, default=240)
    ap.add_argument("--ni", type=int, default=60)
    ap.add_argument("--t-end", type=float, default=0.5)
    args = ap.parse_args()
    out: dict = {"recurrent": [], "feed_forward": []}
    backends = available_backends()
    if "numba" in backends:
        t0 = time.perf_counter()
        pops, conns = recurrent(8, 4, 0)
        simulate_queue(pops, conns, t_end=0.01, seed=0, backend="numba")
        out["numba_first_call_s"] = time.perf_counter() - t0
        out["recurrent"].append(bench_recurrent(args.ne, args.ni, args.t_end, "numba", 3))
    out["recurrent"].append(bench_recurrent(args.ne, args.ni, args.t_end / 5, "numpy", 1))
    for b in backends:
        out["feed_forward"].append(bench_feed_forward(b, 3 if b == "numba" else 1))
    emit_json(args, out, json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
