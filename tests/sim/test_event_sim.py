"""Event-driven simulator against analytic LIF results and fine time-stepped integration."""

from __future__ import annotations

import numpy as np
import pytest

from rxspike.errors import SimulationError
from rxspike.mountain_car import physics as mc
from rxspike.nef import (
    BuiltConnection,
    Decoders,
    Ensemble,
    build_connection,
    build_ensemble,
    isi,
    rates,
)
from rxspike.sim import (
    ConstantResult,
    Network,
    SpikeTrains,
    available_backends,
    filtered_mean,
    simulate,
    simulate_constant,
)
from rxspike.sim.feedforward import decoded_state

BACKENDS = available_backends()
TAU_RC, TAU_REF = 0.02, 0.002


def _nef_run(
    conn,
    x,
    *,
    window,
    settle,
    tau_s=0.005,
    backend="auto",
    seed=None,
    pre_voltage=None,
    post_voltage=None,
):
    """pre (constant input x) -> post through the one simulator interface (feed-forward)."""
    given = {}
    if pre_voltage is not None:
        given["pre"] = pre_voltage
    if post_voltage is not None:
        given["post"] = post_voltage
    return simulate(
        Network.nef(conn, x, tau_s),
        t_end=settle + window,
        method="feedforward",
        seed=seed,
        initial_voltage=given,
        backend=backend,
    )


@pytest.fixture(scope="module")
def ens():
    return build_ensemble(
        Ensemble(120, domain=(-1.2, 0.0), function=lambda x: mc.gravity_force(x[:, 0])), seed=7
    )


@pytest.mark.parametrize("backend", BACKENDS)
def test_isi_and_first_spike_are_analytic(ens, backend):
    x = np.array([[-1.1], [-0.6], [-0.05]])
    res = simulate_constant(ens, x, window=0.3, settle=0.0, seed=1, backend=backend)
    j = ens.currents(x)
    expected_isi = isi(j)
    checked = 0
    for b in range(3):
        for i in range(ens.n_neurons):
            t = res.spikes.neuron(b, i)
            if j[b, i] <= 1:
                assert t.size == 0
                continue
            v0 = res.initial_voltage[b, i]
            t1 = TAU_RC * np.log((j[b, i] - v0) / (j[b, i] - 1.0))
            if t.size:
                assert abs(t[0] - t1) < 1e-9
            if t.size > 1:
                assert np.max(np.abs(np.diff(t) - expected_isi[b, i])) < 1e-9
                checked += 1
    assert checked > 100


@pytest.mark.parametrize("backend", BACKENDS)
def test_spike_counts_track_rate_times_time(ens, backend):
    # nengo's acceptance criterion: the cumulative count is within 1 of rate * t at all times
    x = np.linspace(-1.2, 0.0, 5)
    res = simulate_constant(ens, x, window=0.5, settle=0.0, seed=2, backend=backend)
    r = rates(ens.currents(x))
    for t in (0.013, 0.1, 0.37, 0.5):
        count = res.spikes.count_between(0.0, t)
        assert np.max(np.abs(count - r * t)) <= 1.0


def test_seeding_and_backends_agree(ens):
    x = np.linspace(-1.0, -0.1, 7)
    a = simulate_constant(ens, x, seed=5, backend="numpy")
    b = simulate_constant(ens, x, seed=5, backend="numpy")
    np.testing.assert_array_equal(a.spikes.times, b.spikes.times)
    c = simulate_constant(ens, x, seed=6, backend="numpy")
    assert not np.array_equal(a.initial_voltage, c.initial_voltage)
    for other in BACKENDS:
        d = simulate_constant(ens, x, seed=5, backend=other)
        np.testing.assert_array_equal(d.counts, a.counts)
        np.testing.assert_allclose(d.spikes.times, a.spikes.times, rtol=0, atol=1e-15)
        np.testing.assert_allclose(d.activity, a.activity, rtol=1e-10)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("tau_s", [0.0, 0.005])
def test_filtered_activity_matches_numerical_integration(ens, backend, tau_s):
    x = np.array([[-0.8], [-0.3]])
    res = simulate_constant(ens, x, window=0.03, settle=0.02, tau_s=tau_s, seed=3, backend=backend)
    np.testing.assert_allclose(
        filtered_mean(res.spikes, 0.02, 0.05, tau_s), res.activity, rtol=1e-10, atol=1e-9
    )
    if tau_s == 0:
        np.testing.assert_allclose(res.activity, res.window_counts / 0.03, rtol=1e-12)
        return
    # oracle: trapezoid integration of the filtered trace on a 1 us grid
    grid = np.linspace(0.02, 0.05, 30001)
    for b, i in ((0, 3), (1, 10), (1, 50)):
        s = res.spikes.neuron(b, i)
        lag = grid[:, None] - s[None, :]
        trace = np.where(lag >= 0, np.exp(-np.maximum(lag, 0) / tau_s) / tau_s, 0).sum(axis=1)
        ref = np.trapezoid(trace, grid) / 0.03
        assert abs(ref - res.activity[b, i]) < 1e-3 * max(ref, 1.0)


def test_spiking_decode_close_to_rate_decode(ens):
    x = np.linspace(-1.15, -0.05, 7)
    res = simulate_constant(ens, x, window=0.2, settle=0.05, seed=4)
    span = 0.12
    assert np.max(np.abs(res.decoded - ens.decode_rates(x))) < 0.01 * span
    assert np.max(np.abs(res.decoded[:, 0] - mc.gravity_force(x))) < 0.02 * span


def test_multi_population_call_and_npz(tmp_path, ens):
    other = build_ensemble(Ensemble(40, domain=(-3, 3), function=mc.engine_force), seed=1)
    rs = simulate_constant([ens, other], [np.zeros(3) - 0.5, np.ones((2, 1))], seed=0)
    assert isinstance(rs, list) and rs[0].decoded.shape == (3, 1) and rs[1].counts.shape == (2, 40)
    again = simulate_constant(
        [ens, other],
        [np.zeros(3) - 0.5, np.ones((2, 1))],
        initial_voltage=[rs[0].initial_voltage, rs[1].initial_voltage],
    )
    np.testing.assert_array_equal(again[1].spikes.times, rs[1].spikes.times)
    rs[0].to_npz(tmp_path / "r.npz")
    back = ConstantResult.from_npz(tmp_path / "r.npz")
    np.testing.assert_array_equal(back.spikes.times, rs[0].spikes.times)
    np.testing.assert_array_equal(back.decoded, rs[0].decoded)
    rs[0].spikes.to_npz(tmp_path / "s.npz")
    np.testing.assert_array_equal(SpikeTrains.from_npz(tmp_path / "s.npz").counts, rs[0].counts)
    t, _ = rs[0].spikes.in_time_order(1)
    assert np.all(np.diff(t) >= 0) and t.size == rs[0].counts[1].sum()


def test_bad_arguments_raise(ens):
    with pytest.raises(SimulationError, match="window"):
        simulate_constant(ens, np.zeros(2), window=0.0)
    with pytest.raises(SimulationError, match="shape"):
        simulate_constant(ens, np.zeros((2, 2)))
    with pytest.raises(SimulationError, match="non-finite"):
        simulate_constant(ens, np.array([np.nan]))
    with pytest.raises(SimulationError, match="backend"):
        simulate_constant(ens, np.zeros(2), backend="gpu")
    with pytest.raises(SimulationError, match="initial_voltage"):
        simulate_constant(ens, np.zeros(2), initial_voltage=np.ones((2, 120)))


def test_decoded_state_matches_direct_sum():
    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(0, 1.0, 400))  # spans 200 tau_s: several exponent blocks
    vec = rng.standard_normal((400, 2))
    s = decoded_state(t, vec, 0.005)
    lag = t[:, None] - t[None, :]
    kern = np.where(lag >= 0, np.exp(-np.maximum(lag, 0) / 0.005), 0.0) / 0.005
    np.testing.assert_allclose(s, kern @ vec, rtol=1e-9, atol=1e-9)


# --- exponential-synapse network against a fine time-stepped oracle -------------------------


def _stepped_post(pre_t, pre_i, dec, k_enc, beta, v0, t_end, tau_s, dt=1e-6):
    """Oracle: nengo-style exact-exponential steps of dt with the drive at the step midpoint,
    crossing times interpolated within the step, refractoriness counted from the crossing."""
    steps = round(t_end / dt)
    mid = (np.arange(steps) + 0.5) * dt
    lag = mid[:, None] - pre_t[None, :]
    kern = np.where(lag >= 0, np.exp(-np.maximum(lag, 0) / tau_s) / tau_s, 0.0)
    current = beta + (kern @ dec[pre_i]) @ k_enc.T  # (steps, n_post)
    n = beta.size
    v, ref = v0.copy(), np.zeros(n)
    spikes = [[] for _ in range(n)]
    decay = -np.expm1(-dt / TAU_RC)
    for k in range(steps):
        t0 = k * dt
        j = current[k]
        run = np.clip(t0 + dt - ref, 0.0, dt)
        v_new = v + (j - v) * -np.expm1(-run / TAU_RC)
        v_new = np.where(run == dt, v + (j - v) * decay, v_new)
        for i in np.flatnonzero(v_new >= 1.0):
            frac = (1.0 - v[i]) / (v_new[i] - v[i])
            ts = t0 + dt - run[i] + frac * run[i]
            spikes[i].append(ts)
            v_new[i] = 0.0
            ref[i] = ts + TAU_REF
        v = np.where(run > 0, v_new, 0.0)
    return [np.array(s) for s in spikes]


@pytest.mark.slow
@pytest.mark.parametrize("backend", BACKENDS)
def test_network_spike_times_match_fine_stepping(backend):
    pre = build_ensemble(Ensemble(6, domain=(-1, 1)), seed=11)
    post = build_ensemble(Ensemble(5, domain=(-1, 1)), seed=12)
    conn = build_connection(pre, post, lambda x: x[:, 0] ** 2)
    res = _nef_run(conn, np.array([[0.6]]), window=0.02, settle=0.01, seed=3, backend=backend)
    assert res.method == "feedforward"
    pre_t, pre_i = res.spikes["pre"].in_time_order(0)
    assert pre_t.size > 5
    oracle = _stepped_post(
        pre_t,
        pre_i,
        conn.decoders.matrix,
        conn.drive_encoders,
        conn.post_bias,
        res.initial_voltage["post"][0],
        0.03,
        0.005,
    )
    total = 0
    for i in range(5):
        got = res.spikes["post"].neuron(0, i)
        assert got.size == oracle[i].size
        if got.size:
            assert np.max(np.abs(got - oracle[i])) < 1e-5
        total += got.size
    assert total > 5


def _single_neuron_connection(kick: float) -> BuiltConnection:
    """One pre neuron (slow: j = 1.05, ISI 63 ms) onto one post neuron resting at 0.95."""
    pre = build_ensemble(
        Ensemble(
            1, encoders=np.ones((1, 1)), gain=np.ones(1), bias=np.array([0.05]), n_eval_points=400
        ),
        seed=0,
    )
    post = build_ensemble(
        Ensemble(
            1, encoders=np.ones((1, 1)), gain=np.ones(1), bias=np.array([0.95]), n_eval_points=400
        ),
        seed=0,
    )
    dec = Decoders(np.array([[kick * 0.005]]), np.zeros(1), np.zeros(1))
    return BuiltConnection(pre=pre, post=post, decoders=dec)


@pytest.mark.slow
@pytest.mark.parametrize("backend", BACKENDS)
def test_crossing_between_events_is_not_missed(backend):
    # The pre spike at ~3.6 ms kicks the post drive by 0.385 (decaying with tau_s); V rises from
    # 0.95 to a peak ~1.0105 about 9 ms later and would fall back long before the next pre
    # event (63 ms later): only the extremum check sees the crossing.
    x, pv = np.array([[1.0]]), np.array([[0.99]])
    for kick, expect in ((0.385, 1), (0.31, 0)):
        conn = _single_neuron_connection(kick)
        res = _nef_run(
            conn,
            x,
            window=0.05,
            settle=0.0,
            backend=backend,
            pre_voltage=pv,
            post_voltage=np.array([[0.95]]),
        )
        pre_t, pre_i = res.spikes["pre"].in_time_order(0)
        assert pre_t.size == 1  # one input event in the run: a single interval after it
        got = res.spikes["post"].neuron(0, 0)
        assert got.size == expect
        oracle = _stepped_post(
            pre_t,
            pre_i,
            conn.decoders.matrix,
            conn.drive_encoders,
            conn.post_bias,
            np.array([0.95]),
            0.05,
            0.005,
        )[0]
        assert oracle.size == expect
        if expect:
            assert abs(got[0] - oracle[0]) < 1e-5
            # the voltage at the end of the interval, had the neuron not fired, is below 1
            c = kick * 0.005 / (0.005 - TAU_RC)
            lag = 0.05 - pre_t[0]
            v_end = 0.95 + c * (np.exp(-lag / 0.005) - np.exp(-lag / TAU_RC))
            assert v_end < 1.0


@pytest.mark.slow
def test_network_backends_agree_and_decode_function():
    pre = build_ensemble(Ensemble(60, domain=(-1, 1)), seed=1)
    post = build_ensemble(Ensemble(60, domain=(-0.2, 1.2)), seed=2)
    conn = build_connection(pre, post, lambda x: x[:, 0] ** 2)
    x = np.array([-0.8, 0.0, 0.5])
    results = [_nef_run(conn, x, window=0.05, settle=0.05, seed=9, backend=b) for b in BACKENDS]
    for r in results[1:]:
        np.testing.assert_array_equal(r.spikes["post"].counts, results[0].spikes["post"].counts)
        np.testing.assert_allclose(
            r.spikes["post"].times, results[0].spikes["post"].times, atol=1e-9
        )
    act = filtered_mean(results[-1].spikes["post"], 0.05, 0.1, 0.005)
    decoded = conn.post.decode(act)
    assert np.max(np.abs(decoded[:, 0] - x**2)) < 0.08
    with pytest.raises(SimulationError, match="tau_s"):
        _nef_run(conn, x, window=0.05, settle=0.05, tau_s=0.02)
