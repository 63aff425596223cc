"""Cross-checks against nengo (skipped when nengo is not installed)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)  # nengo 4.1.0 imports numpy.core
    nengo = pytest.importorskip("nengo")

from rxspike.mountain_car import physics as mc
from rxspike.nef import Ensemble, LstsqL2, build_ensemble, gain_bias, max_rates_intercepts, rates
from rxspike.sim import simulate_constant

pytestmark = pytest.mark.filterwarnings("ignore:.*numpy.core.*:DeprecationWarning")


def test_gain_bias_and_rates_equal_nengo():
    rng = np.random.default_rng(0)
    mr, ic = rng.uniform(200, 400, 200), rng.uniform(-1, 0.9, 200)
    ng, nb = nengo.LIF().gain_bias(mr, ic)
    g, b = gain_bias(mr, ic)
    np.testing.assert_allclose(g, ng, rtol=1e-9)
    np.testing.assert_allclose(b, nb, rtol=1e-9, atol=1e-12)
    x = np.linspace(-1.5, 1.5, 301)
    ours = rates(x[:, None] * g + b)
    theirs = nengo.LIF().rates(x, g, b)
    on = theirs > 0
    np.testing.assert_array_equal(ours > 0, on)
    np.testing.assert_allclose(ours[on], theirs[on], rtol=1e-9)
    nmr, nic = nengo.LIF().max_rates_intercepts(g, b)
    omr, oic = max_rates_intercepts(g, b)
    np.testing.assert_allclose(omr, nmr, rtol=1e-9)
    np.testing.assert_allclose(oic, nic, rtol=1e-9, atol=1e-12)


def test_lstsq_l2_equals_nengo_solver():
    rng = np.random.default_rng(1)
    a = rng.uniform(0, 300, size=(300, 40)) * (rng.uniform(size=(300, 40)) > 0.4)
    y = rng.standard_normal((300, 2))
    d, info = LstsqL2()(a, y)
    nd, ninfo = nengo.solvers.LstsqL2()(a, y)
    np.testing.assert_allclose(d, nd, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(info["rmses"], ninfo["rmses"], rtol=1e-7)


def _nengo_twin(ens, z, dt):
    """A nengo network holding one copy of ``ens`` per input row (same gains, biases, encoders)."""
    with nengo.Network(seed=0) as net:
        probes, members = [], []
        for row in z:
            e = nengo.Ensemble(
                ens.n_neurons,
                ens.dimensions,
                encoders=ens.encoders,
                gain=ens.gain,
                bias=ens.bias,
                neuron_type=nengo.LIF(),
            )
            nengo.Connection(nengo.Node(row), e, synapse=None)
            probes.append(nengo.Probe(e.neurons, "output"))
            members.append(e)
    sim = nengo.Simulator(net, dt=dt, progress_bar=False)
    v0 = np.stack([sim.signals[sim.model.sig[e.neurons]["voltage"]].copy() for e in members])
    return sim, probes, v0


def test_spike_counts_equal_nengo_simulator():
    ens = build_ensemble(Ensemble(60, domain=(-3, 3), function=mc.engine_force), seed=4)
    x = np.array([[-2.5], [0.3], [2.9]])
    sim, probes, v0 = _nengo_twin(ens, ens.to_unit(x), dt=1e-4)
    with sim:
        sim.run(0.1)
        n_counts = np.stack([np.round(sim.data[p].sum(axis=0) * sim.dt) for p in probes])
    res = simulate_constant(ens, x, window=0.1, settle=0.0, initial_voltage=v0)
    assert n_counts.sum() > 1000
    assert np.max(np.abs(res.counts - n_counts)) <= 1


def _rmse(ens, decoders, f, grid):
    return np.sqrt(np.mean((ens.rates(grid) @ decoders - f(grid)) ** 2))


@pytest.mark.slow
@pytest.mark.parametrize(
    ("n", "domain", "f"),
    [
        (300, (-1.2, 0.0), lambda x: mc.gravity_force(x[:, 0])),
        (100, (-0.1, 0.1), lambda x: mc.friction_force(x[:, 0])),
        (100, (-3.0, 3.0), lambda x: mc.engine_force(x[:, 0])),
    ],
)
def test_decoder_rmse_close_to_nengo(n, domain, f):
    ours, theirs = [], []
    for seed in range(3):
        ens = build_ensemble(Ensemble(n, domain=domain, function=f), seed=seed)
        with nengo.Network(seed=seed) as net:
            e = nengo.Ensemble(n, 1, encoders=ens.encoders, gain=ens.gain, bias=ens.bias)
            out = nengo.Node(size_in=1)
            conn = nengo.Connection(
                e, out, function=lambda z, ens=ens: f(ens.from_unit(z[None, :]))[0]
            )
        with nengo.Simulator(net, progress_bar=False) as sim:
            nd = sim.data[conn].weights.T
        grid = np.linspace(*domain, 2001)[:, None]
        ours.append(_rmse(ens, ens.decoders.matrix[:, 0], f, grid))
        theirs.append(_rmse(ens, nd[:, 0], f, grid))
    assert np.median(ours) <= 1.1 * np.median(theirs)
