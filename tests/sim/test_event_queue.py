"""The queue implementation of rxspike.sim.simulate against the feed-forward implementation
(same network description), simulate_constant, closed forms and a fine fixed-step integration of
recurrent networks."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from rxspike.errors import SimulationError
from rxspike.nef import Ensemble, LIFParams, build_connection, build_ensemble
from rxspike.sim import (
    Connection,
    Network,
    Population,
    available_backends,
    simulate,
    simulate_constant,
)

BACKENDS = available_backends()
TAU_RC, TAU_REF = 0.02, 0.002


def simulate_queue(pops, conns=(), **kwargs):
    """The queue implementation through the one interface."""
    return simulate(Network(pops, conns), method="queue", **kwargs)


def _dense(con: Connection) -> np.ndarray:
    return con.weights if con.weights is not None else con.encoders @ con.decoders.T


def _stepped(pops, conns, v0, t_end, dt=1e-6):
    """Oracle: fixed steps of dt; within a step the drive decays and the voltage relaxes by
    their exact exponential solutions (refractory end inside a step honoured), a crossing time
    is interpolated linearly within the step; a spike's kick is applied at the first step
    boundary at or after its arrival time (spike time + delay)."""
    names = {p.name: k for k, p in enumerate(pops)}
    v = [np.array(x, dtype=float) for x in v0]
    u = [np.zeros(p.n) for p in pops]
    ref = [np.zeros(p.n) for p in pops]
    tau_s = [2 * p.tau_rc for p in pops]
    for con in conns:
        tau_s[names[con.post]] = con.tau_s
    dense = [_dense(con) for con in conns]
    pending: dict[int, list[tuple[int, int]]] = {}
    spikes = [[[] for _ in range(p.n)] for p in pops]
    steps = round(t_end / dt)
    for k in range(steps):
        t0, t1 = k * dt, (k + 1) * dt
        for c, i in pending.pop(k, []):
            con = conns[c]
            u[names[con.post]] += dense[c][:, i] / con.tau_s
        emitted = []
        for p, pop in enumerate(pops):
            ts_, trc = tau_s[p], pop.tau_rc
            run = np.clip(t1 - ref[p], 0.0, dt)
            start = t1 - run
            u_start = u[p] * np.exp(-(start - t0) / ts_)
            v_start = np.where(ref[p] > t0, 0.0, v[p])
            cc = u_start * ts_ / (ts_ - trc)
            v_new = (
                pop.bias + cc * np.exp(-run / ts_) + (v_start - pop.bias - cc) * np.exp(-run / trc)
            )
            u[p] = u[p] * np.exp(-dt / ts_)
            for i in np.flatnonzero(v_new >= 1.0):
                frac = (1.0 - v_start[i]) / (v_new[i] - v_start[i])
                t_spk = start[i] + frac * run[i]
                spikes[p][i].append(t_spk)
                v_new[i] = 0.0
                ref[p][i] = t_spk + pop.tau_ref
                emitted.append((p, i, t_spk))
            v[p] = np.where(run > 0, v_new, 0.0)
        for p, i, t_spk in emitted:
            for c, con in enumerate(conns):
                if names[con.pre] == p:
                    m = int(np.ceil((t_spk + con.delay) / dt - 1e-9))
                    pending.setdefault(max(m, k + 1), []).append((c, i))
    return [[np.array(s) for s in sp] for sp in spikes]


# --- (1) feed-forward: the two implementations give the same spikes ---------------------


@pytest.mark.slow
@pytest.mark.parametrize("backend", BACKENDS)
def test_queue_matches_the_feed_forward_implementation(backend):
    pre = build_ensemble(Ensemble(40, domain=(-1, 1)), seed=3)
    post = build_ensemble(Ensemble(30, domain=(-0.2, 1.2)), seed=4)
    conn = build_connection(pre, post, lambda x: x[:, 0] ** 2, remove_mean=True)
    assert conn.decoders.offset[0] != 0  # exercises the offset -> post bias path
    x, t_end, tau_s = np.array([0.6]), 0.08, 0.005
    rng = np.random.default_rng(0)
    v_pre, v_post = rng.uniform(0, 1, 40), rng.uniform(0, 1, 30)
    pops = [
        Population.from_ensemble("pre", pre, x),
        Population.from_ensemble("post", post, conn.decoders.offset),
    ]
    np.testing.assert_allclose(pops[1].bias, conn.post_bias, rtol=1e-12, atol=1e-12)
    net = Network(pops, [Connection.from_nef(conn, "pre", "post", tau_s)])
    assert net.feedforward
    v0 = {"pre": v_pre, "post": v_post}
    ref = simulate(net, t_end=t_end, method="feedforward", initial_voltage=v0, backend=backend)
    res = simulate(net, t_end=t_end, method="queue", initial_voltage=v0, backend=backend)
    auto = simulate(net, t_end=t_end, initial_voltage=v0, backend=backend)
    assert (ref.method, res.method, auto.method) == ("feedforward", "queue", "feedforward")
    for name in ("pre", "post"):
        got, want = res.spikes[name], ref.spikes[name]
        np.testing.assert_array_equal(got.counts, want.counts)
        assert np.max(np.abs(got.times - want.times)) < 1e-9
    assert ref.spikes["post"].n_spikes > 50
    assert res.n_deliveries == ref.n_deliveries == ref.spikes["pre"].n_spikes
    assert res.n_spikes == ref.n_spikes
    # the NEF shortcut builds the same description
    nef = simulate(
        Network.nef(conn, x[None], tau_s), t_end=t_end, initial_voltage=v0, backend=backend
    )
    np.testing.assert_array_equal(nef.spikes["post"].counts, ref.spikes["post"].counts)


@pytest.mark.slow
def test_feed_forward_merges_delayed_dense_and_low_rank_inputs():
    """Two sources into one post population, one low-rank and one dense with a delay that
    pushes late arrivals past t_end, batched: the merge of all pre spikes (numba counting sort
    by batch element and time) gives the spikes of the numpy reference and of the queue."""
    pre = build_ensemble(Ensemble(25, domain=(-1, 1)), seed=7)
    post = build_ensemble(Ensemble(20, domain=(-1, 1)), seed=8)
    conn = build_connection(pre, post, lambda x: -x[:, 0])
    rng = np.random.default_rng(4)
    xs = np.array([[-0.6], [0.1], [0.8]])
    base = Network.nef(conn, xs, 0.005)
    dense = Population("dense", 1.0 + rng.uniform(0.1, 2.0, (3, 6)), 0.02, 0.002)
    weights = rng.normal(0.0, 0.02, (post.n_neurons, 6))
    net = Network(
        [*base.populations, dense],
        [*base.connections, Connection("dense", "post", 0.005, weights=weights, delay=0.004)],
    )
    assert net.feedforward and net.batch == 3
    runs = [
        simulate(net, t_end=0.06, method=method, seed=5, backend=backend)
        for method, backend in [("feedforward", b) for b in BACKENDS] + [("queue", "numpy")]
    ]
    ref = runs[-1]
    late = int(np.count_nonzero(ref.spikes["dense"].times + 0.004 >= 0.06))
    assert late > 0  # some delayed spikes arrive after t_end and are dropped
    for res in runs[:-1]:
        np.testing.assert_array_equal(res.spikes["post"].counts, ref.spikes["post"].counts)
        assert np.max(np.abs(res.spikes["post"].times - ref.spikes["post"].times)) < 1e-9
        assert res.n_deliveries == ref.n_deliveries
    assert ref.spikes["post"].n_spikes > 30


@pytest.mark.slow
@pytest.mark.parametrize("backend", BACKENDS)
def test_batched_network_runs_each_row_alike(backend):
    pre = build_ensemble(Ensemble(20, domain=(-1, 1)), seed=5)
    post = build_ensemble(Ensemble(15, domain=(-1, 1)), seed=6)
    conn = build_connection(pre, post, lambda x: -x[:, 0])
    xs = np.array([[-0.7], [0.2], [0.9]])
    batch = Network.nef(conn, xs, 0.005)
    assert batch.batch == 3 and batch.feedforward
    for method in ("feedforward", "queue"):
        whole = simulate(batch, t_end=0.05, method=method, seed=2, backend=backend)
        for r, x in enumerate(xs):
            v0 = {name: v[r] for name, v in whole.initial_voltage.items()}
            one = simulate(
                Network.nef(conn, x[None], 0.005),
                t_end=0.05,
                method=method,
                initial_voltage=v0,
                backend=backend,
            )
            for name in ("pre", "post"):
                np.testing.assert_array_equal(
                    whole.spikes[name].counts[r], one.spikes[name].counts[0]
                )
    with pytest.raises(SimulationError, match="batch size"):
        Network([Population("a", np.ones((2, 3))), Population("b", np.ones((3, 3)))])
    recurrent = Network(
        [Population("r", np.ones(3))], [Connection("r", "r", 0.005, weights=np.zeros((3, 3)))]
    )
    with pytest.raises(SimulationError, match="method='queue'"):
        simulate(recurrent, t_end=0.01, method="feedforward")


# --- (2) recurrent network against fine fixed-step integration --------------------------------


def _recurrent_net(seed: int = 0):
    rng = np.random.default_rng(seed)
    ne, ni = 10, 6
    pops = [
        Population("E", rng.uniform(1.2, 2.5, ne)),
        Population("I", rng.uniform(0.6, 1.0, ni), tau_rc=0.01, tau_ref=0.001),
    ]
    conns = [
        Connection("E", "E", 0.005, weights=rng.uniform(0, 0.0015, (ne, ne))),
        Connection("I", "E", 0.005, weights=-rng.uniform(0, 0.003, (ne, ni))),
        Connection(
            "E",
            "I",
            0.003,
            encoders=rng.uniform(0.5, 1.5, (ni, 2)),
            decoders=rng.uniform(0, 0.002, (ne, 2)),
            delay=0.001,
        ),
    ]
    return pops, conns


RECURRENT_T_END = 0.05


@pytest.fixture(scope="module")
def recurrent_oracle():
    pops, conns = _recurrent_net()
    rng = np.random.default_rng(5)  # the simulator's draw: U(0, 1) per population in order
    return _stepped(pops, conns, [rng.uniform(0, 1, p.n) for p in pops], RECURRENT_T_END)


@pytest.mark.slow
@pytest.mark.parametrize("backend", BACKENDS)
def test_recurrent_spikes_match_fine_stepping(backend, recurrent_oracle):
    pops, conns = _recurrent_net()
    res = simulate_queue(pops, conns, t_end=RECURRENT_T_END, seed=5, backend=backend)
    oracle = recurrent_oracle
    n_checked = 0
    for p, pop in enumerate(pops):
        for i in range(pop.n):
            got, want = res.spikes[pop.name].neuron(0, i), oracle[p][i]
            assert got.size == want.size, (pop.name, i, got, want)
            if got.size:
                assert np.max(np.abs(got - want)) < 1e-5
            n_checked += got.size
    assert res.spikes["I"].n_spikes >= 5  # the inhibitory neurons are driven by E only
    assert n_checked > 30
    assert res.n_deliveries == res.spikes["E"].n_spikes * 2 + res.spikes["I"].n_spikes


# --- (3) rise above threshold and fall back between two events --------------------------------


def _kick_net(kick: float):
    """One pre neuron (j = 1.05, ISI 63 ms) onto one post neuron resting at 0.95; a pre spike
    raises the post drive by ``kick`` (then decaying with tau_s = 5 ms)."""
    pops = [Population("pre", np.array([1.05])), Population("post", np.array([0.95]))]
    return pops, [Connection("pre", "post", 0.005, weights=np.array([[kick * 0.005]]))]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("kick", "expect"), [(0.385, 1), (0.31, 0)])
def test_crossing_between_events_found_and_near_miss_not(backend, kick, expect):
    pops, conns = _kick_net(kick)
    v0 = {"pre": np.array([0.99]), "post": np.array([0.95])}
    t_end = 0.1
    res = simulate_queue(pops, conns, t_end=t_end, initial_voltage=v0, backend=backend)
    pre_t = res.spikes["pre"].neuron(0, 0)
    assert pre_t.size == 2  # events at ~3.6 ms and ~67 ms: the crossing lies between them
    got = res.spikes["post"].neuron(0, 0)
    got = got[got < pre_t[1]]
    assert got.size == expect
    # closed-form oracle: after the first kick (no spike) V = 0.95 + c (e^-t/ts - e^-t/trc)
    c = kick * 0.005 / (0.005 - TAU_RC)

    def volt(t):
        lag = t - pre_t[0]
        return 0.95 + c * (np.exp(-lag / 0.005) - np.exp(-lag / TAU_RC))

    t_peak = pre_t[0] + np.log(TAU_RC / 0.005) / (1 / 0.005 - 1 / TAU_RC)
    assert volt(pre_t[1]) < 1.0  # back below threshold when the next event arrives
    if expect:
        assert volt(t_peak) > 1.0
        root = brentq(lambda t: volt(t) - 1.0, pre_t[0], t_peak, xtol=1e-15)
        assert abs(got[0] - root) < 1e-9
    else:
        assert 0.99 < volt(t_peak) < 1.0  # a near miss


# --- (4) no connections: the closed form -----------------------------------------------------


@pytest.mark.parametrize("backend", BACKENDS)
def test_unconnected_populations_match_closed_form(backend):
    a = build_ensemble(Ensemble(50, domain=(-1, 1)), seed=1)
    slow = LIFParams(0.03, 0.004)
    b = build_ensemble(Ensemble(20, domain=(0, 2), lif=slow, max_rates=(100, 200)), seed=2)
    xa, xb = np.array([0.4]), np.array([1.7])
    res = simulate_queue(
        [Population.from_ensemble("a", a, xa), Population.from_ensemble("b", b, xb)],
        t_end=0.3,
        seed=11,
        backend=backend,
    )
    for name, ens, x in (("a", a, xa), ("b", b, xb)):
        want = simulate_constant(
            ens, x[None], window=0.3, settle=0.0, initial_voltage=res.initial_voltage[name]
        )
        got = res.spikes[name]
        np.testing.assert_array_equal(got.counts, want.counts)
        assert np.max(np.abs(got.times - want.spikes.times)) < 1e-9
        j = ens.lif.normalize_current(ens.currents(x[None]))[0]
        for i in np.flatnonzero(j > 1)[:5]:  # t1 = tau_rc ln((j - v0)/(j - 1)), then periodic
            t = got.neuron(0, i)
            v0 = res.initial_voltage[name][0, i]
            tau_rc, tau_ref = ens.lif.tau_rc, ens.lif.tau_ref
            t1 = tau_rc * np.log((j[i] - v0) / (j[i] - 1))
            period = tau_ref + tau_rc * np.log(j[i] / (j[i] - 1))
            np.testing.assert_allclose(t, t1 + period * np.arange(t.size), rtol=0, atol=1e-9)
    assert res.n_deliveries == 0 and res.n_updates == 70 + res.n_spikes


# --- (5) seeding and backends -----------------------------------------------------------------


def test_seed_reproducible_and_backends_agree():
    pops, conns = _recurrent_net(1)
    runs = [simulate_queue(pops, conns, t_end=0.1, seed=3, backend=b) for b in BACKENDS]
    again = simulate_queue(pops, conns, t_end=0.1, seed=3, backend=BACKENDS[0])
    other = simulate_queue(pops, conns, t_end=0.1, seed=4, backend=BACKENDS[0])
    for name in ("E", "I"):
        np.testing.assert_array_equal(again.spikes[name].times, runs[0].spikes[name].times)
        for r in runs[1:]:
            np.testing.assert_array_equal(r.spikes[name].counts, runs[0].spikes[name].counts)
            np.testing.assert_allclose(
                r.spikes[name].times, runs[0].spikes[name].times, rtol=0, atol=1e-9
            )
    assert not np.array_equal(other.initial_voltage["E"], runs[0].initial_voltage["E"])
    assert runs[0].n_updates == runs[-1].n_updates and runs[0].events > 100


# --- (6) bad input ---------------------------------------------------------------------------


def test_bad_input_raises_naming_the_culprit():
    pops, conns = _recurrent_net()
    w = np.zeros((10, 10))
    cases = [
        (lambda: Population("P", np.array([1.0, np.nan])), "'P'.*non-finite"),
        (lambda: Population("P", np.ones(3), tau_rc=0.0), "'P': tau_rc"),
        (lambda: Population("P", np.ones(3), tau_ref=-1.0), "'P': tau_ref"),
        (lambda: Connection("E", "E", 0.005), "weights or both"),
        (lambda: Connection("E", "E", -1.0, weights=w), "'E->E': tau_s"),
        (lambda: Connection("E", "E", 0.005, weights=w, delay=-0.1), "delay"),
        (
            lambda: Connection(
                "E", "I", 0.005, encoders=np.ones((6, 2)), decoders=np.ones((10, 3))
            ),
            "same number k",
        ),
        (
            lambda: simulate_queue(pops, [Connection("E", "X", 0.005, weights=w)], t_end=0.1),
            "unknown post population 'X'",
        ),
        (
            lambda: simulate_queue(pops, [Connection("E", "I", 0.003, weights=w)], t_end=0.1),
            "shape",
        ),
        (
            lambda: simulate_queue(
                pops, [*conns, Connection("I", "I", 0.007, weights=np.zeros((6, 6)))], t_end=0.1
            ),
            "population 'I' receives tau_s",
        ),
        (
            lambda: simulate_queue(pops, [Connection("E", "E", 0.02, weights=w)], t_end=0.1),
            "differ from the tau_rc of population 'E'",
        ),
        (lambda: simulate_queue([pops[0], pops[0]], t_end=0.1), "duplicate"),
        (lambda: simulate_queue(pops, conns, t_end=0.0), "t_end"),
        (lambda: simulate_queue(pops, conns, t_end=0.1, tol=0.0), "tol"),
        (lambda: simulate_queue(pops, conns, t_end=0.1, backend="gpu"), "backend"),
        (
            lambda: simulate_queue(pops, conns, t_end=0.1, initial_voltage={"E": np.ones(10)}),
            "initial_voltage for population 'E'",
        ),
        (
            lambda: simulate_queue(pops, conns, t_end=0.1, initial_voltage={"Z": np.ones(1)}),
            "unknown population 'Z'",
        ),
    ]
    for make, match in cases:
        with pytest.raises(SimulationError, match=match):
            make()


@pytest.mark.parametrize("backend", BACKENDS)
def test_runaway_excitation_stops_with_error(backend):
    pop = Population("R", np.full(5, 1.5), tau_ref=0.0)
    con = Connection("R", "R", 0.005, weights=np.full((5, 5), 0.05))
    with pytest.raises(SimulationError, match="max_events"):
        simulate_queue([pop], [con], t_end=1.0, seed=0, max_events=2000, backend=backend)
