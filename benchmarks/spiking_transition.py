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

Usage: python benchmarks/spiking_transition.py [--json] [--repeats N] [--seed S]
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
import scipy.sparse

from rxspike._args import add_json_flags, emit_json
from rxspike.approx import Unscented
from rxspike.mountain_car import build_mountain_car
from rxspike.mountain_car import physics as mc
from rxspike.spiking import SpikingFunction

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


def median_ms(fn, repeats: int) -> float:
    fn()  # warm-up (numba compilation, caches)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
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
    ev = sf.with_form("direct").evaluate(pts)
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
        "nengo_ms_per_message": ng,
        "speedup": ng / rx,
        "events_per_message": ev.events,
        "synaptic_deliveries_per_message": ev.deliveries,
        "kernel_updates_per_message": ev.updates,
        "nengo_arrangement": best,
        "nengo_arrangements": arrangements,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_json_flags(parser, "the results")
    parser.add_argument("--repeats", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    t0 = time.perf_counter()
    sf = build_mountain_car(args.seed)
    build_s = time.perf_counter() - t0
    ut = Unscented()
    result = measure(sf, args.repeats, ut)
    result["network_form"] = measure(sf.with_form("network"), max(5, args.repeats // 4), ut)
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
        for form, res in (("direct", result), ("network", result["network_form"]))
    ]
    rmse = {k: round(100 * v, 3) for k, v in result["rmse_rel"].items()}
    emit_json(args, result, "\n".join([*lines, f"rmse/span: {rmse} %"]))


if __name__ == "__main__":
    main()
