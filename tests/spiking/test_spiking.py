"""Spiking transition: the NEF realisation of g evaluated by the event simulator.

Oracles: the analytic Mountain Car forces (rxspike.mountain_car.physics), the static rate-based
decode of the same populations, the unscented transform of the analytic g, and a fresh build in
another process.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from rxspike.approx import Unscented, batched, is_batched
from rxspike.errors import BuildError, FileFormatError, SimulationError
from rxspike.mountain_car import build_mountain_car, mountain_car_spec
from rxspike.mountain_car import physics as mc
from rxspike.sim import simulate_constant
from rxspike.spiking import (
    OutputPopulation,
    Piece,
    SpikingFunctionSpec,
    Term,
    build_spiking_function,
    load_spiking_function,
    save_spiking_function,
)


@pytest.fixture(scope="module")
def g():
    """The direct form (each term decoded on its own): the oracle of the term populations."""
    return build_mountain_car(seed=0, form="direct")


def grid(nx: int, nv: int, nu: int) -> np.ndarray:
    axes = np.meshgrid(
        np.linspace(-2.0, 1.2, nx),
        np.linspace(-0.4, 0.4, nv),
        np.linspace(-3, 3, nu),
        indexing="ij",
    )
    return np.stack([a.ravel() for a in axes], axis=1)


def rel_rmse(estimate: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean((estimate - truth) ** 2)) / np.ptp(truth))


def test_paper_populations(g):
    assert build_mountain_car(seed=0).form == "network"  # the paper's construction by default
    sizes = [[p.ensemble.n_neurons for p in ps] for ps in g.pieces]
    assert g.term_names == ("gravity", "friction", "engine")
    assert sizes == [[300, 300], [100], [100]]
    assert g.output.n_neurons == 100 and g.output.dimensions == 1
    # F_lim = 0.04: the engine population decodes 0.04 tanh(u) at the domain edge
    ev = g.evaluate(np.array([[-0.5, 0.0, 3.0], [-0.5, 0.0, -3.0]]))
    np.testing.assert_allclose(
        ev.terms[:, 2, 0], [0.04 * np.tanh(3), -0.04 * np.tanh(3)], atol=4e-4
    )


def test_direct_terms_within_one_percent_of_span(g):
    pts = grid(17, 5, 9)
    ev = g.evaluate(pts)
    truth = [mc.gravity_force(pts[:, 0]), mc.friction_force(pts[:, 1]), mc.engine_force(pts[:, 2])]
    for k, name in enumerate(g.term_names):
        assert rel_rmse(ev.terms[:, k, 0], truth[k]) <= 0.01, name
    right = pts[:, 0] >= 0  # the x >= 0 gravity piece on its own (span 0.023)
    assert rel_rmse(ev.terms[right, 0, 0], truth[0][right]) <= 0.01
    # the decoded forces combine exactly as the paper's g
    dv = ev.terms.sum(axis=1)[:, 0]
    np.testing.assert_allclose(ev.values[:, 1], pts[:, 1] + dv, rtol=0, atol=1e-15)
    np.testing.assert_allclose(ev.values[:, 0], pts[:, 0] + pts[:, 1] + dv, rtol=0, atol=1e-15)
    assert ev.output_spikes == 0 and ev.deliveries == 0 and ev.input_spikes > 0


def test_network_form_velocity_increment_within_one_percent(g):
    pts = grid(9, 3, 5)
    ev = g.with_form("network").evaluate(pts)
    dv = mc.velocity_increment(*pts.T)
    assert rel_rmse(ev.z[:, 0], dv) <= 0.01
    np.testing.assert_allclose(ev.values, pts[:, :2] @ g.linear[:, :2].T + ev.z @ g.combine.T)
    assert ev.output_spikes > 0
    assert ev.deliveries == ev.input_spikes * 100
    assert 0 < ev.updates <= ev.deliveries


def test_spike_decode_close_to_rate_decode(g):
    """The event-simulated read-out matches the static (rate) decode of the same populations;
    the remaining difference is spike noise, far below the 1% budget."""
    pts = grid(9, 3, 5)
    ev = g.evaluate(pts)
    _, _, jobs = g.route(pts)
    for t, k, rows, inputs in jobs:
        ens = g.pieces[t][k].ensemble
        static = ens.decode_rates(inputs)[:, 0]
        span = np.ptp(ens.decode_rates(ens.from_unit(ens.eval_points)))
        assert np.max(np.abs(ev.terms[rows, t, 0] - static)) <= 0.01 * span


def test_selection_and_saturation(g):
    pts = np.array(
        [
            [-0.3, 0.0, 0.0],
            [0.0, 0.0, 0.0],
            [0.3, 0.0, 0.0],
            [-2.0, 0.4, 3.0],
            [-7.0, 2.0, 1.7e6],  # beyond every domain: clipped to the corner
            [1.2, -0.4, -3.0],
            [5.0, -1.0, -1.7e6],
        ]
    )
    ev = g.evaluate(pts)
    np.testing.assert_array_equal(ev.pieces[:, 0], [1, 0, 0, 1, 1, 0, 0])
    np.testing.assert_array_equal(ev.saturated[3], [False, False, False])
    np.testing.assert_array_equal(ev.saturated[4], [True, True, True])
    # flat beyond the domains (equal up to the rounding of the batched decoder product)
    np.testing.assert_allclose(ev.z[3], ev.z[4], rtol=1e-12, atol=1e-17)
    np.testing.assert_allclose(ev.z[5], ev.z[6], rtol=1e-12, atol=1e-17)
    # tanh(u) saturated: the spiking F_a at u = 1.7e6 is F_lim tanh(3), within 0.5% of F_lim
    assert abs(ev.terms[4, 2, 0] - 0.04) <= 0.005 * 0.04 + 4e-4


def test_gated_population_emits_no_spikes(g):
    """Only the selected gravity population (plus friction and engine) spikes for a point."""
    r = g.readout
    for x, active in ((-0.5, 1), (0.5, 0)):
        ev = g.evaluate(np.array([[x, 0.02, 0.7]]))
        pieces = [g.pieces[0][active], g.pieces[1][0], g.pieces[2][0]]
        alone = simulate_constant(
            [p.ensemble for p in pieces],
            [[[x]], [[0.02]], [[0.7]]],
            settle=r.settle,
            window=r.window,
            tau_s=r.tau_s,
            initial_voltage=[p.v0[None, :] for p in pieces],
        )
        assert ev.input_spikes == sum(a.events for a in alone)
        np.testing.assert_allclose(ev.terms[0, :, 0], [a.decoded[0, 0] for a in alone], rtol=1e-12)


def test_deterministic_and_independent_of_batch(g):
    pts = grid(5, 3, 3)
    a = g.evaluate(pts).values
    np.testing.assert_array_equal(a, g.evaluate(pts).values)
    # the same spikes whatever the batch: equal up to the rounding of the decoder product
    np.testing.assert_allclose(a[7], g.evaluate(pts[7:8]).values[0], rtol=1e-12, atol=1e-15)
    net = g.with_form("network")
    b = net.evaluate(pts[:4]).values
    np.testing.assert_allclose(b[2], net.evaluate(pts[2:3]).values[0], rtol=1e-12, atol=1e-15)


def test_voltage_redraw_option(g):
    pts = grid(5, 1, 3)
    fixed = g.evaluate(pts).values
    r1 = g.with_voltage_rng(np.random.default_rng(5)).evaluate(pts).values
    r2 = g.with_voltage_rng(np.random.default_rng(5)).evaluate(pts).values
    np.testing.assert_array_equal(r1, r2)
    assert not np.array_equal(r1, fixed)
    assert np.max(np.abs(r1 - fixed)) < 2e-3
    with pytest.raises(BuildError, match="Generator"):
        g.with_voltage_rng(5)


@pytest.mark.slow
def test_numpy_backend_matches_numba(g):
    pts = np.array([[-0.6, 0.02, 1.0], [0.4, -0.1, -2.0]])
    for form in ("direct", "network"):
        f = g.with_form(form)
        np.testing.assert_allclose(
            f.with_backend("numpy").evaluate(pts).values,
            f.evaluate(pts).values,
            rtol=0,
            atol=1e-9,
        )


def _ut_messages(f, ut, means, covs, back_mean):
    stats = ut.statistics(f, means, covs)
    back = ut.backward(stats, mean=back_mean, cov=1e-4 * np.eye(2))
    return stats, back


CASES = [  # (s mean, s cov, u mean, u var): the agent's start, a swing, a wide belief
    ((-0.5, 0.0), np.diag([1e-4, 1e-5]), 0.0, 1e12),
    ((-0.9, 0.05), np.diag([1e-3, 1e-4]), 0.5, 1.0),
    ((0.3, 0.1), np.diag([1e-2, 1e-3]), -1.0, 0.3),
]


@pytest.mark.parametrize("form", ["direct", "network"])
@pytest.mark.parametrize("case", range(len(CASES)))
def test_ut_messages_match_analytic(g, form, case):
    """Forward and backward UT messages through the spiking g vs through the analytic g.

    Tolerances: with alpha = 1 the mean weights are >= 0 and sum to 1, so the forward means
    differ by at most the largest pointwise error of g at the sigma points (checked), which is
    <= 1.5e-3 (0.4% of the dv span); forward covariances agree within 5% (relative Frobenius
    norm). Backward messages depend on the UT slope, a difference quotient of g over the sigma
    points, whose relative error is about 2 max|g~ - g| / |g(chi+) - g(chi-)|: they agree within
    5% (direct form) and 15% (network form, whose dv error is ~3x larger). The measured
    differences over seeds 0-2 (scripts/published.py, UT_CASES: these CASES) are in
    docs/spiking-node.md.
    """
    ms, vs, mu, vu = CASES[case]
    f = g.with_form(form)
    ut = Unscented()
    means, covs = [np.array(ms), np.array([mu])], [vs, np.array([[vu]])]
    target = np.array(ms) + np.array([0.02, 0.01])  # the backward message's mean on s_t
    ref_stats, ref_back = _ut_messages(batched(mc.transition), ut, means, covs, target)
    stats, back = _ut_messages(f, ut, means, covs, target)
    err = np.abs(
        f.evaluate(stats.points).values - mc.transition(stats.points[:, :2], stats.points[:, 2:])
    )
    assert err.max() <= 1.5e-3
    assert np.all(np.abs(stats.mean_out - ref_stats.mean_out) <= err.max(axis=0) + 1e-15)

    def rel(a, b):
        return np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300)

    assert rel(stats.cov_out, ref_stats.cov_out) <= 0.05
    tol = 0.05 if form == "direct" else 0.15
    for k in range(2):
        if np.linalg.norm(ref_back.precision[k]) == 0:  # u saturated: flat backward message
            assert np.linalg.norm(back.precision[k]) <= 1e-6
            continue
        assert rel(back.precision[k], ref_back.precision[k]) <= tol
        assert rel(back.xi[k], ref_back.xi[k]) <= tol


def test_batched_protocol_one_call(g):
    assert is_batched(g)
    calls = []

    def counting(s, u):
        calls.append(s.shape[0])
        return g(s, u)

    stats = Unscented().statistics(
        batched(counting), [np.array([-0.5, 0.0]), np.zeros(1)], [1e-4 * np.eye(2), np.eye(1)]
    )
    assert calls == [7] and stats.values.shape == (7, 2)
    np.testing.assert_array_equal(g(stats.points[:, :2], stats.points[:, 2]), stats.values)


def test_save_load_roundtrip(g, tmp_path):
    path = tmp_path / "g.npz"
    save_spiking_function(g, path)
    with np.load(path, allow_pickle=False) as f:
        assert "meta" in f.files
    h = load_spiking_function(path)
    pts = grid(5, 2, 3)
    for form in ("direct", "network"):
        np.testing.assert_array_equal(
            h.with_form(form).evaluate(pts).values, g.with_form(form).evaluate(pts).values
        )
    np.savez(tmp_path / "bad.npz", x=np.zeros(2))
    with pytest.raises(FileFormatError, match=r"bad\.npz: no 'meta' \(not a spiking function"):
        load_spiking_function(tmp_path / "bad.npz")


_CHILD = """
import sys, numpy as np
from rxspike.spiking import save_spiking_function
from rxspike.mountain_car import build_mountain_car
g = build_mountain_car(seed=11, backend="numpy")
save_spiking_function(g, sys.argv[1])
pts = np.array([[-0.5, 0.01, 0.3], [0.2, -0.05, 5.0]])
np.save(sys.argv[2], g.evaluate(pts).values)
"""


@pytest.mark.slow
def test_seeded_build_bit_identical_across_processes(tmp_path):
    path, values = tmp_path / "child.npz", tmp_path / "values.npy"
    subprocess.run([sys.executable, "-c", _CHILD, str(path), str(values)], check=True, timeout=120)
    mine = tmp_path / "mine.npz"
    g = build_mountain_car(seed=11, backend="numpy")
    save_spiking_function(g, mine)
    with np.load(path, allow_pickle=False) as a, np.load(mine, allow_pickle=False) as b:
        assert sorted(a.files) == sorted(b.files)
        for key in a.files:
            assert a[key].dtype == b[key].dtype and a[key].shape == b[key].shape, key
            assert np.array_equal(a[key], b[key]), key
    pts = np.array([[-0.5, 0.01, 0.3], [0.2, -0.05, 5.0]])
    assert np.array_equal(np.load(values), g.evaluate(pts).values)
    other = build_mountain_car(seed=12, backend="numpy")
    assert not np.array_equal(
        other.pieces[0][0].ensemble.encoders, g.pieces[0][0].ensemble.encoders
    )


@pytest.mark.slow
def test_generic_builder_pendulum_and_two_input_term():
    """Other dynamics through the same builder: a damped pendulum with a 2-input term."""
    dt, b = 0.05, 0.2

    def torque(x):  # a term of two inputs: bounded torque scaled by a gain input
        return x[:, 1] * np.tanh(x[:, 0])

    spec = SpikingFunctionSpec(
        input_sizes=(2, 2),  # (theta, omega), (u, gain)
        terms=(
            Term(
                "gravity",
                (0,),
                lambda th: -9.81 * dt * np.sin(th[:, 0]),
                (Piece((-np.pi, np.pi), 200),),
            ),
            Term(
                "torque", (2, 3), lambda x: dt * torque(x), (Piece(((-3.0, 0.0), (3.0, 2.0)), 400),)
            ),
        ),
        combine=np.array([[dt], [1.0]]),
        linear=np.array([[1.0, dt * (1 - dt * b), 0, 0], [0.0, 1 - dt * b, 0, 0]]),
        output=OutputPopulation(150),
        name="pendulum",
    )
    f = build_spiking_function(spec, seed=4)
    rng = np.random.default_rng(0)
    pts = np.c_[
        rng.uniform(-np.pi, np.pi, 200),
        rng.uniform(-2, 2, 200),
        rng.uniform(-3, 3, 200),
        rng.uniform(0, 2, 200),
    ]
    z = -9.81 * dt * np.sin(pts[:, 0]) + dt * torque(pts[:, 2:])
    truth = pts @ spec.linear.T + z[:, None] @ spec.combine.T
    ev = f.evaluate(pts)
    assert rel_rmse(ev.z[:, 0], z) <= 0.01
    np.testing.assert_allclose(ev.values, truth, atol=0.01 * np.ptp(z) * 3)
    net = f.with_form("network").evaluate(pts[:40])
    assert rel_rmse(net.z[:, 0], z[:40]) <= 0.02
    assert f(pts[:3, :2], pts[:3, 2:]).shape == (3, 2)


def test_errors_name_the_problem(g):
    with pytest.raises(SimulationError, match="point 1 has a non-finite coordinate 2"):
        g.evaluate(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, np.nan]]))
    with pytest.raises(SimulationError, match=r"shape \(n, 3\)"):
        g.evaluate(np.zeros((2, 2)))
    with pytest.raises(SimulationError, match="expected 2 inputs"):
        g(np.zeros((2, 2)))
    with pytest.raises(SimulationError, match="different numbers of points"):
        g(np.zeros((2, 2)), np.zeros((3, 1)))
    spec = mountain_car_spec()
    bad_term = Term("bad", (5,), lambda x: x[:, 0], (Piece((-1, 1), 10),))
    with pytest.raises(BuildError, match="term 'bad' inputs"):
        build_spiking_function(SpikingFunctionSpec((2, 1), (bad_term,), np.ones((2, 1))))
    flat = Term("flat", (0,), lambda x: x[:, 0], (Piece((1, 1), 10),))
    with pytest.raises(BuildError, match="term 'flat' piece 0"):
        build_spiking_function(SpikingFunctionSpec((2, 1), (flat,), np.ones((2, 1))))
    wrong_q = Term("wide", (0,), lambda x: np.c_[x, x], (Piece((0, 1), 10),))
    with pytest.raises(BuildError, match="term 'wide'"):
        build_spiking_function(SpikingFunctionSpec((1,), (wrong_q,), np.ones((1, 1))))
    no_out = SpikingFunctionSpec(
        spec.input_sizes, spec.terms, spec.combine, spec.linear, output=None
    )
    with pytest.raises(BuildError, match="needs an output population"):
        build_spiking_function(no_out, form="network")
    with pytest.raises(BuildError, match="form must be one of"):
        g.with_form("grid")


def test_metadata_is_json(g, tmp_path):
    save_spiking_function(g, tmp_path / "m.npz")
    with np.load(tmp_path / "m.npz", allow_pickle=False) as f:
        meta = json.loads(str(f["meta"]))
    assert meta["n_pieces"] == [2, 1, 1] and meta["input_sizes"] == [2, 1]


def test_save_and_load_use_exactly_the_given_path(tmp_path):
    """A path without the .npz suffix round-trips (numpy would otherwise append one)."""
    from rxspike.nef import Ensemble, build_ensemble
    from rxspike.nef.ensemble import BuiltEnsemble

    g = build_mountain_car(seed=1)
    save_spiking_function(g, tmp_path / "network")
    assert (tmp_path / "network").exists() and not (tmp_path / "network.npz").exists()
    pts = np.array([[-0.5, 0.0, 1.0], [0.3, 0.02, -2.0]])
    np.testing.assert_array_equal(
        load_spiking_function(tmp_path / "network").evaluate(pts).values, g.evaluate(pts).values
    )
    ens = build_ensemble(Ensemble(n_neurons=20, dimensions=1), seed=2)
    ens.to_npz(tmp_path / "ensemble")
    np.testing.assert_array_equal(BuiltEnsemble.from_npz(tmp_path / "ensemble").gain, ens.gain)
