"""Cost and accuracy of the spiking Mountain Car transition per unscented-transform message.

One *message* = the forward message on s_t and the backward messages on s_{t-1} and u_t of the
transition node, all from one batch of g evaluations at the 7 sigma points of the inputs
(s, u) (dimension 3; UT alpha=1, beta=2, kappa=0; u ~ N(0, 1e12) as in the agent, s near the
start state). The same message is computed with the same built populations simulated by nengo
(dt = 1e-3, simulators built once and reused, no reset between messages: the settling time
removes the previous input). Two nengo arrangements are timed and the faster is reported: the
7 points as 7 parallel copies of the populations in one simulator (copies of a population
merged into one nengo ensemble, so the per-operator cost is paid once), and one copy run 7
times.
nengo simulates both gravity populations per point (the unselected one is inhibited by a
-50 current); rxspike gates it off (no spikes simulated).

Both forms are measured: ``network_form`` (the default: P -> Q, nengo with the same sparse
block P -> Q weights and the same Q) and ``direct_form``. ``stream`` times a node wave with and
without a subscriber to ``node.spikes``; ``scaling`` shows the network form's cost against the
size of Q and the input firing rates. Every evaluation simulates its spikes (no cache).

Usage: python benchmarks/spiking_transition.py [--json] [--repeats N] [--seed S] [--no-scaling]
"""

from __future__ import annotations

import argparse
import time
import warnings
from dataclasses import replace

import numpy as np
import scipy.sparse

from rxspike._args import add_json_flags, emit_json
from rxspike.approx import Unscented
from rxspike.mountain_car import build_mountain_car, mountain_car_spec
from rxspike.mountain_car import physics as mc
from rxspike.spiking import OutputPopulation, SpikingFunction, build_spiking_function

_INHIBIT = -50.0  # current (normalised) holding a gated-off population silent in nengo


def message_inputs() -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray, np.ndarray]:
    """Input messages on s_{t-1} and u_t and the backward message on s_t (moment form)."""
    means = [np.array([-0.52, 0.01]), np.array([0.0])]
    covs = [np.diag([1e-4, 1e-5]), np.array([[1e12]])]
    return means, covs, np.array([-0.5, 0.02]), 1e-4 * np.eye(2)


def one_message(f, ut: Unscented) -> tuple[np.ndarray, ...]:
    """Forward message and backward messages from one batched evaluation of ``f``."""
    means, covs, mb, vb = message_inputs()
    stats = ut.statistics(f, means, covs)
    back = ut.backward(stats, mean=mb, cov=vb)
    return stats.mean_out, stats.cov_out, *back.xi, *back.precision


def median_ms(fn, repeats: int, clock=time.perf_counter) -> float:
    """Median time of ``fn`` in ms (``clock``: wall by default; ``time.process_time`` gives this
    process's CPU time, less sensitive to other jobs on a shared machine)."""
    fn()  # warm-up (numba compilation, caches)
    times = []
    for _ in range(repeats):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return 1e3 * float(np.median(times))


class NengoFunction:
    """``sf``'s populations in nengo (same encoders, gains, biases, decoders, initial voltages),
    ``n_slots`` copies in one reused simulator; batched like ``sf``.

    nengo's cost is mostly per operator and step, so the copies of one population are merged
    into one nengo ensemble with block-diagonal encoders (copy ``c`` reads input block ``c``);
    its neurons are exactly ``n_slots`` copies of the population.
    """

    batched = True

    def __init__(self, sf: SpikingFunction, n_slots: int, dt: float = 1e-3) -> None:
        import nengo

        self.sf, self.n_slots, self.dt = sf, n_slots, dt
        r = sf.readout
        self.n_steps = round((r.settle + r.window) / dt)
        self.n_window = round(r.window / dt)
        syn = nengo.Lowpass(r.tau_s)
        q = sf.dim_sum
        eye = np.eye(n_slots)
        # one input vector per step: per piece n_slots unit-ball inputs and n_slots gates,
        # then the network form's constant drive (decoder offsets - post centre) per slot
        self.blocks, size = {}, 0
        for t, ps in enumerate(sf.pieces):
            for k, p in enumerate(ps):
                d = p.ensemble.dimensions
                self.blocks[t, k] = (size, size + n_slots * d)
                size += n_slots * (d + 1)
        self.const_at = size
        self.vector = np.zeros(size + n_slots * q)
        with nengo.Network(seed=0) as net:
            src = nengo.Node(lambda t: self.vector)
            out = nengo.Node(size_in=n_slots * q)
            post = None
            if sf.form == "network":
                post = _nengo_ensemble(nengo, sf.output, sf.output_v0, n_slots)
                # nengo multiplies connections into .neurons by the post gains
                k_enc = sf.output.scaled_encoders / sf.output.gain[:, None]
                nengo.Connection(
                    src[self.const_at :], post.neurons, transform=np.kron(eye, k_enc), synapse=None
                )
                nengo.Connection(
                    post.neurons,
                    out,
                    transform=np.kron(eye, sf.output.decoders.matrix.T),
                    synapse=syn,
                )
            for (t, k), (lo, gate) in self.blocks.items():
                p = sf.pieces[t][k]
                ens = _nengo_ensemble(nengo, p.ensemble, p.v0, n_slots)
                nengo.Connection(src[lo:gate], ens, synapse=None)
                inhibit = np.full((p.ensemble.n_neurons, 1), _INHIBIT)
                nengo.Connection(
                    src[gate : gate + n_slots],
                    ens.neurons,
                    transform=np.kron(eye, inhibit),
                    synapse=None,
                )
                dec = p.ensemble.decoders.matrix.T
                if post is None:
                    nengo.Connection(ens.neurons, out, transform=np.kron(eye, dec), synapse=syn)
                else:  # block-diagonal weights, stored sparse
                    weights = scipy.sparse.csr_matrix(np.kron(eye, k_enc @ dec))
                    nengo.Connection(
                        ens.neurons,
                        post.neurons,
                        synapse=syn,
                        transform=nengo.transforms.Sparse(weights.shape, init=weights),
                    )
            self.probe = nengo.Probe(out, synapse=None)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self.sim = nengo.Simulator(net, dt=dt, progress_bar=False)

    def evaluate(self, points: np.ndarray) -> np.ndarray:
        sf, q = self.sf, self.sf.dim_sum
        n = points.shape[0]
        z = np.zeros((n, q))
        for start in range(0, n, self.n_slots):
            rows = np.arange(start, min(n, start + self.n_slots))
            z[rows] = self._run(points[rows])
        return points @ sf.linear.T + z @ sf.combine.T + sf.offset

    def _run(self, pts: np.ndarray) -> np.ndarray:
        sf, q, ns = self.sf, self.sf.dim_sum, self.n_slots
        _, _, jobs = sf.route(pts)
        v = self.vector
        v[:] = 0.0
        for _, gate in self.blocks.values():  # gate everything off, then open the selection
            v[gate : gate + ns] = 1.0
        const = np.zeros((ns, q))
        for t, k, rows, inputs in jobs:
            ens = sf.pieces[t][k].ensemble
            lo, gate = self.blocks[t, k]
            d = ens.dimensions
            block = v[lo:gate].reshape(ns, d)
            block[rows] = ens.to_unit(inputs)
            v[gate + rows] = 0.0
            const[rows] += ens.decoders.offset
        if sf.form == "network":
            v[self.const_at :] = (const - sf.output.center).ravel()
        self.sim.clear_probes()
        self.sim.run_steps(self.n_steps)
        z = self.sim.data[self.probe][-self.n_window :].mean(axis=0).reshape(ns, q)
        z = z + (const if sf.form == "direct" else sf.output.decoders.offset)
        return z[: pts.shape[0]]

    def __call__(self, s: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self.evaluate(np.concatenate([s, u], axis=1))


def _nengo_ensemble(nengo, ens, v0, copies: int):
    """``copies`` copies of a built population as one nengo ensemble (block encoders)."""
    lif = nengo.LIF(
        tau_rc=ens.lif.tau_rc,
        tau_ref=ens.lif.tau_ref,
        initial_state={"voltage": np.tile(v0, copies)},
    )
    return nengo.Ensemble(
        copies * ens.n_neurons,
        copies * ens.dimensions,
        encoders=np.kron(np.eye(copies), ens.encoders),
        gain=np.tile(ens.gain, copies),
        bias=np.tile(ens.bias, copies),
        neuron_type=lif,
        radius=1.0,
        normalize_encoders=False,
    )


def grid() -> np.ndarray:
    """(x, v, u) grid over the default domains: 17 x 5 x 9 points."""
    axes = np.meshgrid(
        np.linspace(-2, 1.2, 17), np.linspace(-0.4, 0.4, 5), np.linspace(-3, 3, 9), indexing="ij"
    )
    return np.stack([a.ravel() for a in axes], axis=1)


def rmse_rel(sf: SpikingFunction) -> dict[str, float]:
    """RMSE / span over the grid: each term (direct form) and dv (network form)."""
    pts = grid()
    ev = sf.with_form("direct").evaluate(pts)  # the terms on their own: the direct form
    truth = {
        "gravity": mc.gravity_force(pts[:, 0]),
        "friction": mc.friction_force(pts[:, 1]),
        "engine": mc.engine_force(pts[:, 2]),
    }
    out = {}
    for k, name in enumerate(sf.term_names):
        err = ev.terms[:, k, 0] - truth[name]
        out[name] = float(np.sqrt(np.mean(err**2)) / np.ptp(truth[name]))
    dv = mc.velocity_increment(*pts.T)
    zn = sf.with_form("network").evaluate(pts).z[:, 0]
    out["dv"] = float(np.sqrt(np.mean((zn - dv) ** 2)) / np.ptp(dv))
    return out


def measure(sf: SpikingFunction, repeats: int, ut: Unscented) -> dict:
    means, covs, _, _ = message_inputs()
    points = ut.statistics(sf, means, covs).points
    ev = sf.evaluate(points)
    rx = median_ms(lambda: one_message(sf, ut), repeats)
    rx_cpu = median_ms(lambda: one_message(sf, ut), repeats, time.process_time)
    arrangements = {}
    for label, slots in (("parallel_7_merged", points.shape[0]), ("sequential_1", 1)):
        t0 = time.perf_counter()
        nf = NengoFunction(sf, slots)
        build = time.perf_counter() - t0
        arrangements[label] = {
            "ms_per_message": median_ms(lambda nf=nf: one_message(nf, ut), max(3, repeats // 4)),
            "build_s": build,
            "max_abs_diff_g": float(np.abs(nf.evaluate(points) - ev.values).max()),
        }
    best = min(arrangements, key=lambda k: arrangements[k]["ms_per_message"])
    ng = arrangements[best]["ms_per_message"]
    return {
        "rxspike_ms_per_message": rx,
        "rxspike_cpu_ms_per_message": rx_cpu,
        "nengo_ms_per_message": ng,
        "speedup": ng / rx,
        "events_per_message": ev.events,
        "synaptic_deliveries_per_message": ev.deliveries,
        "kernel_updates_per_message": ev.updates,
        "nengo_arrangement": best,
        "nengo_arrangements": arrangements,
    }


def scaling(seed: int, ut: Unscented, repeats: int) -> dict:
    """Network-form cost per message against the size of Q and the input (P) firing rates.

    Q sizes at the default rates; P max rates ``U(lo, hi)`` with Q kept at (200, 400) Hz. Per
    row: CPU ms per message (process time: the sweep is long, and other jobs on a shared
    machine move wall times), input spikes, output spikes, deliveries (input spikes x Q
    neurons) and exact (neuron, interval) checks of the kernel."""
    means, covs, _, _ = message_inputs()
    base = mountain_car_spec()
    rows = {"q_size": [], "input_rate": []}
    cases = [("q_size", n, (200.0, 400.0)) for n in (25, 50, 100, 200, 400)]
    cases += [("input_rate", 100, r) for r in ((100.0, 200.0), (200.0, 400.0), (300.0, 480.0))]
    for kind, n_out, rates in cases:
        spec = replace(
            base, max_rates=rates, output=OutputPopulation(n_out, max_rates=(200.0, 400.0))
        )
        f = build_spiking_function(spec, seed)
        points = ut.statistics(f, means, covs).points
        ev = f.evaluate(points)
        rows[kind].append(
            {
                "n_output": n_out,
                "input_max_rates": list(rates),
                "cpu_ms_per_message": median_ms(
                    lambda f=f: one_message(f, ut), repeats, time.process_time
                ),
                "input_spikes": ev.input_spikes,
                "output_spikes": ev.output_spikes,
                "deliveries": ev.deliveries,
                "kernel_checks": ev.updates,
            }
        )
    return rows


def stream_cost(sf: SpikingFunction, repeats: int) -> dict:
    """A node wave (one evaluation: forward and backward messages) with nobody subscribed to
    ``node.spikes``, with one subscriber, and through a plain Nonlinear node on the same
    function (no stream at all): ms per wave, and the spike batches the subscriber got."""
    from rxspike.engine import Evidence, FactorGraph, GaussianNode, Prior
    from rxspike.engine.nonlinear_node import Nonlinear
    from rxspike.gaussian import Gaussian
    from rxspike.spiking import spiking_node

    def wave(make):
        g = FactorGraph()
        s0, u, sfe, s1 = g.edge("s0", 2), g.edge("u", 1), g.edge("s1.f", 2), g.edge("s1", 2)
        prior = g.add(Prior("p", s0, Gaussian([-0.52, 0.01], 1e-4 * np.eye(2))))
        g.add(Prior("u.p", u, Gaussian([0.0], [[1e12]])))
        node = g.add(make(s0, u, sfe))
        g.add(GaussianNode("n", sfe, s1, 1e-4 * np.eye(2)))
        g.add(Evidence("goal", s1, Gaussian([-0.5, 0.02], 1e-4 * np.eye(2))))
        s0.marginal.subscribe(lambda m: None)
        state = {"k": 0}

        def push():
            state["k"] += 1
            prior.push(Gaussian([-0.52 + 1e-6 * state["k"], 0.01], 1e-4 * np.eye(2)))

        return node, push

    _, plain = wave(lambda s, u, o: Nonlinear("g", [s, u], o, sf))
    _, quiet = wave(lambda s, u, o: spiking_node("g", [s, u], o, sf))
    loud_node, loud = wave(lambda s, u, o: spiking_node("g", [s, u], o, sf))
    got = []
    loud_node.spikes.subscribe(got.append)
    out = {}
    for _ in range(2):  # ABAB-style: the minimum of two rounds each
        arms = (("plain_nonlinear", plain), ("unsubscribed", quiet), ("subscribed", loud))
        for label, fn in arms:
            out[label] = min(out.get(label, np.inf), median_ms(fn, repeats))
    n0 = loud_node.evaluations
    loud()
    batches = [b for b in got if b.evaluation == got[-1].evaluation]
    return {
        "ms_per_wave": out,
        "unsubscribed_over_plain": out["unsubscribed"] / out["plain_nonlinear"],
        "subscribed_over_plain": out["subscribed"] / out["plain_nonlinear"],
        "batches_per_wave": len(batches),
        "spikes_per_wave": sum(len(b) for b in batches),
        "evaluations_per_wave": loud_node.evaluations - n0,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_json_flags(parser, "the results")
    parser.add_argument("--repeats", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-scaling", action="store_true", help="skip the scaling sweep")
    args = parser.parse_args()
    t0 = time.perf_counter()
    sf = build_mountain_car(args.seed)  # the default: the paper's P -> Q network form
    build_s = time.perf_counter() - t0
    ut = Unscented()
    result = {
        "network_form": measure(sf, args.repeats, ut),
        "direct_form": measure(sf.with_form("direct"), args.repeats, ut),
    }
    result["network_over_direct_rxspike_cpu"] = (
        result["network_form"]["rxspike_cpu_ms_per_message"]
        / result["direct_form"]["rxspike_cpu_ms_per_message"]
    )
    result["stream"] = stream_cost(sf, max(5, args.repeats // 4))
    if not args.no_scaling:
        result["scaling"] = scaling(args.seed, ut, max(5, args.repeats // 4))
    result["rmse_rel"] = rmse_rel(sf)
    r = sf.readout
    result["settings"] = {
        "seed": args.seed,
        "build_s": build_s,
        "neurons": sf.n_neurons,
        "settle_s": r.settle,
        "window_s": r.window,
        "tau_s": r.tau_s,
        "nengo_dt": 1e-3,
        "sigma_points": 7,
        "ut": repr(ut),
        "backend": sf.backend,
    }
    lines = [
        f"{form:8s} rxspike {res['rxspike_ms_per_message']:.2f} ms  nengo "
        f"{res['nengo_ms_per_message']:.2f} ms  speedup {res['speedup']:.1f}  "
        f"events {res['events_per_message']}"
        for form, res in (("network", result["network_form"]), ("direct", result["direct_form"]))
    ]
    rmse = {k: round(100 * v, 3) for k, v in result["rmse_rel"].items()}
    emit_json(args, result, "\n".join([*lines, f"rmse/span: {rmse} %"]))


if __name__ == "__main__":
    main()
