"""Benchmark: the paper's four NEF populations under constant inputs, rxspike vs nengo.

Populations (mountain car forces): F_g split at x = 0 (2 x 300 neurons), F_f (100), F_a (100),
each evaluated at a batch of 7 constant inputs (like the sigma points of an unscented
transform). A run covers 0.1 s: settle 0.05 s, then the filtered (tau_s = 5 ms) decoded output is
averaged over the last 0.05 s, for both simulators. nengo (dt = 1e-3, build excluded) holds all
28 ensembles (4 populations x 7 inputs) in one reused Simulator, with the same gains, biases,
encoders and decoders; inputs are updated in place and the simulator is reset (not timed) before
each batch. Prints one JSON object with ``--json``.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from rxspike._args import add_json_flags, emit_json
from rxspike.mountain_car import physics as mc
from rxspike.nef import Ensemble, build_connection, build_ensemble
from rxspike.sim import available_backends, simulate_constant, simulate_network

SETTLE, WINDOW, TAU_S, BATCH = 0.05, 0.05, 0.005, 7


def populations(scale: int = 1, rates: tuple[float, float] = (200.0, 400.0), seed: int = 0):
    """(name, built ensemble, function, domain) of the paper's four populations."""

    def gravity(x):
        return mc.gravity_force(x[:, 0])

    specs = [
        ("F_g x<0", 300, (-1.2, 0.0), gravity, False),
        ("F_g x>=0", 300, (0.0, 0.8), gravity, True),
        ("F_f", 100, (-0.1, 0.1), lambda x: mc.friction_force(x[:, 0]), False),
        ("F_a", 100, (-3.0, 3.0), lambda x: mc.engine_force(x[:, 0]), False),
    ]
    out = []
    for k, (name, n, dom, f, centred) in enumerate(specs):
        spec = Ensemble(n * scale, domain=dom, function=f, remove_mean=centred, max_rates=rates)
        out.append((name, build_ensemble(spec, seed=seed + k), f, dom))
    return out


def batches(pops, n_batches: int, seed: int):
    rng = np.random.default_rng(seed)
    return [[rng.uniform(*dom, size=(BATCH, 1)) for _, _, _, dom in pops] for _ in range(n_batches)]


def run_rxspike(pops, inputs, window=WINDOW, backend="auto"):
    ens = [p[1] for p in pops]
    times, decoded, events = [], [], []
    for b, x in enumerate(inputs):
        t0 = time.perf_counter()
        res = simulate_constant(
            ens, x, window=window, settle=SETTLE, tau_s=TAU_S, seed=b, backend=backend
        )
        times.append(time.perf_counter() - t0)
        decoded.append([r.decoded[:, 0] for r in res])
        events.append(sum(r.events for r in res))
    return float(np.median(times)), decoded, int(np.median(events))


def rmse_rel(pops, inputs, decoded) -> float:
    errs = []
    for k, (_, _, f, dom) in enumerate(pops):
        x = np.concatenate([inp[k] for inp in inputs])
        y = np.concatenate([d[k] for d in decoded])
        grid = np.linspace(*dom, 2001)[:, None]
        span = np.ptp(f(grid))
        errs.append(np.sqrt(np.mean((y - f(x)) ** 2)) / span)
    return float(np.mean(errs))


def run_nengo(pops, inputs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import nengo
    current = np.zeros(len(pops) * BATCH)
    probes = []
    with nengo.Network(seed=0) as net:
        stim = nengo.Node(lambda t: current, size_out=current.size)
        for k, (_, ens, _, _) in enumerate(pops):
            for b in range(BATCH):
                e = nengo.Ensemble(
                    ens.n_neurons, 1, encoders=ens.encoders, gain=ens.gain, bias=ens.bias
                )
                nengo.Connection(stim[k * BATCH + b], e, synapse=None)
                out = nengo.Node(size_in=1)
                nengo.Connection(
                    e, out, solver=nengo.solvers.NoSolver(ens.decoders.matrix), synapse=TAU_S
                )
                probes.append(nengo.Probe(out))
    sim = nengo.Simulator(net, dt=1e-3, progress_bar=False)
    times, decoded = [], []
    with sim:
        for b, x in enumerate(inputs):
            current[:] = np.concatenate(
                [ens.to_unit(xk)[:, 0] for (_, ens, _, _), xk in zip(pops, x, strict=True)]
            )
            sim.reset(seed=b)
            t0 = time.perf_counter()
            sim.run(SETTLE + WINDOW)
            times.append(time.perf_counter() - t0)
            half = sim.trange() > SETTLE
            vals = np.array([sim.data[p][half, 0].mean() for p in probes])
            decoded.append(
                [
                    vals[k * BATCH : (k + 1) * BATCH] + ens.decoders.offset[0]
                    for k, (_, ens, _, _) in enumerate(pops)
                ]
            )
    return float(np.median(times)), decoded


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    add_json_flags(ap, "the results")
    ap.add_argument("--batches", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    pops = populations(seed=args.seed)
    inputs = batches(pops, args.batches, args.seed + 100)
    backend = "numba" if "numba" in available_backends() else "numpy"
    t0 = time.perf_counter()
    simulate_constant([p[1] for p in pops], [x for x in inputs[0]], seed=0, backend=backend)
    first_call = time.perf_counter() - t0
    rx_t, rx_dec, events = run_rxspike(pops, inputs, backend=backend)
    np_t, _, _ = run_rxspike(pops, inputs[:5], backend="numpy")
    ng_t, ng_dec = run_nengo(pops, inputs)

    # scaling of the rxspike cost (and of the spike count)
    t_n2, _, ev_n2 = run_rxspike(populations(2, seed=args.seed), inputs, backend=backend)
    t_w2, _, ev_w2 = run_rxspike(pops, inputs, window=SETTLE + 2 * WINDOW, backend=backend)
    t_r2, _, ev_r2 = run_rxspike(
        populations(1, (100.0, 200.0), seed=args.seed), inputs, backend=backend
    )

    # realisation (b): F_a input population -> weights -> identity output population
    pre = pops[3][1]
    post = build_ensemble(Ensemble(100, domain=(-0.05, 0.05)), seed=args.seed + 9)
    conn = build_connection(pre, post, pops[3][2])
    simulate_network(conn, inputs[0][3], seed=0, backend=backend)  # compile
    t0 = time.perf_counter()
    net = simulate_network(conn, inputs[0][3], seed=0, backend=backend)
    net_t = time.perf_counter() - t0

    result = {
        "rxspike_ms": rx_t * 1e3,
        "nengo_ms": ng_t * 1e3,
        "speedup": ng_t / rx_t,
        "rxspike_rmse_rel": rmse_rel(pops, inputs, rx_dec),
        "nengo_rmse_rel": rmse_rel(pops, inputs, ng_dec),
        "events": events,
        "events_per_s": events / rx_t,
        "backend": backend,
        "numpy_backend_ms": np_t * 1e3,
        "first_call_s": first_call,
        "scaling": {
            "neurons_x2": {"cost": t_n2 / rx_t, "events": ev_n2 / events},
            "window_x2": {"cost": t_w2 / rx_t, "events": ev_w2 / events},
            "rates_half": {"cost": t_r2 / rx_t, "events": ev_r2 / events},
        },
        "network_F_a_to_100_ms": net_t * 1e3,
        "network_events": net.events,
        "setup": (
            f"{BATCH} inputs x 4 populations per batch, run {SETTLE + WINDOW} s "
            f"(average over last {WINDOW} s, tau_s {TAU_S}); median of {args.batches} batches; "
            "nengo: one reused Simulator with all 28 ensembles, dt=1e-3, sim.run timed only"
        ),
    }
    emit_json(args, result)


if __name__ == "__main__":
    main()
