"""NEF build: LIF algebra, distributions, LstsqL2, ensembles, decoders, weights (no nengo)."""

from __future__ import annotations

import numpy as np
import pytest

from rxspike.errors import BuildError
from rxspike.mountain_car import physics as mc
from rxspike.nef import (
    BuiltEnsemble,
    Ensemble,
    LIFParams,
    LstsqL2,
    build_connection,
    build_ensemble,
    default_n_eval_points,
    function_decoders,
    gain_bias,
    isi,
    max_rates_intercepts,
    rates,
    sample_ball,
    sample_sphere,
)


def test_gain_bias_golden_values_and_inverse():
    # golden values computed with nengo 4.1.0 (reference notes, section 1.1)
    g, b = gain_bias(np.array([200.0, 400.0, 300.0]), np.array([-0.5, 0.5, 0.0]))
    np.testing.assert_allclose(g, [4.11944132, 79.00416662, 14.50555514], rtol=1e-8)
    np.testing.assert_allclose(b, [3.05972066, -38.50208331, 1.0], rtol=1e-8)
    np.testing.assert_allclose(rates(g + b), [200, 400, 300], rtol=1e-12)
    np.testing.assert_allclose(
        rates(0.75 * g + b), [180.19484321, 334.69394527, 266.04727654], rtol=1e-8
    )
    mr, ic = max_rates_intercepts(g, b)
    np.testing.assert_allclose(mr, [200, 400, 300], rtol=1e-12)
    np.testing.assert_allclose(ic, [-0.5, 0.5, 0.0], atol=1e-12)


def test_rates_match_closed_form_isi_and_threshold():
    j = np.array([-1.0, 0.5, 1.0, 1.0 + 1e-9, 2.0, 10.0])
    r = rates(j)
    assert np.all(r[:3] == 0)
    expected = 1.0 / (0.002 + 0.02 * np.log(j[3:] / (j[3:] - 1.0)))
    np.testing.assert_allclose(r[3:], expected, rtol=1e-12)
    np.testing.assert_allclose(isi(j[3:]), 1.0 / expected, rtol=1e-12)
    assert np.all(np.isinf(isi(j[:3])))


def test_general_threshold_and_reset_scale_currents():
    p = LIFParams(threshold=-50.0, reset=-70.0)  # span 20: currents are 20x the normalised ones
    np.testing.assert_allclose(rates(np.array([40.0]), p), rates(np.array([2.0])), rtol=1e-14)
    g, b = gain_bias(np.array([150.0]), np.array([0.2]), p)
    np.testing.assert_allclose(rates(g * 0.2 + b, p), [0.0], atol=0)
    np.testing.assert_allclose(rates(g + b, p), [150.0], rtol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"tau_rc": 0.0}, "tau_rc"),
        ({"tau_ref": -1.0}, "tau_ref"),
        ({"threshold": 0.0, "reset": 0.0}, "threshold"),
    ],
)
def test_lif_params_validation(kwargs, match):
    with pytest.raises(BuildError, match=match):
        LIFParams(**kwargs)


def test_gain_bias_rejects_bad_rates_and_intercepts():
    with pytest.raises(BuildError, match="1/tau_ref"):
        gain_bias(np.array([500.0]), np.array([0.0]))
    with pytest.raises(BuildError, match="intercepts"):
        gain_bias(np.array([200.0]), np.array([1.0]))


def test_sphere_and_ball_samples():
    rng = np.random.default_rng(0)
    s = sample_sphere(4000, 3, rng)
    np.testing.assert_allclose(np.linalg.norm(s, axis=1), 1.0, rtol=1e-12)
    assert np.abs(s.mean(axis=0)).max() < 0.05  # isotropic
    b = sample_ball(20000, 3, rng)
    radius = np.linalg.norm(b, axis=1)
    assert radius.max() <= 1.0
    # uniform in the ball: P(|x| < r) = r^d
    for r in (0.3, 0.6, 0.9):
        assert abs(np.mean(radius < r) - r**3) < 0.01
    assert set(np.unique(sample_sphere(100, 1, rng))) == {-1.0, 1.0}
    np.testing.assert_array_equal(
        sample_ball(10, 2, np.random.default_rng(5)), sample_ball(10, 2, np.random.default_rng(5))
    )


def test_default_n_eval_points():
    cases = {(100, 1): 750, (100, 2): 1000, (500, 1): 1000, (1000, 3): 2000, (2000, 6): 4000}
    for (n, d), m in cases.items():
        assert default_n_eval_points(n, d) == m


def test_lstsq_l2_solves_ridge_normal_equations_both_forms():
    rng = np.random.default_rng(1)
    for m, n in ((200, 30), (20, 50)):
        a = rng.uniform(0, 300, size=(m, n))
        y = rng.standard_normal((m, 2))
        d, info = LstsqL2(reg=0.1)(a, y)
        lam = m * (0.1 * a.max()) ** 2
        # independent oracle: ridge regression as an augmented ordinary least-squares problem
        aug_a = np.vstack([a, np.sqrt(lam) * np.eye(n)])
        aug_y = np.vstack([y, np.zeros((n, 2))])
        ref = np.linalg.lstsq(aug_a, aug_y, rcond=None)[0]
        np.testing.assert_allclose(d, ref, rtol=1e-7, atol=1e-12)
        np.testing.assert_allclose(info["rmses"], np.sqrt(np.mean((a @ d - y) ** 2, axis=0)))
    with pytest.raises(BuildError, match="silent"):
        LstsqL2()(np.zeros((5, 3)), np.ones((5, 1)))
    with pytest.raises(BuildError, match="activities"):
        LstsqL2()(np.ones((3, 2)), np.ones((4, 1)))


def test_build_is_seeded_and_follows_distributions():
    spec = Ensemble(400, domain=(-2.0, 4.0))
    a, b = build_ensemble(spec, seed=3), build_ensemble(spec, seed=3)
    np.testing.assert_array_equal(a.gain, b.gain)
    np.testing.assert_array_equal(a.encoders, b.encoders)
    c = build_ensemble(spec, seed=4)
    assert not np.array_equal(a.gain, c.gain)
    assert a.eval_points.shape == (800, 1)
    assert np.all((a.max_rates >= 200) & (a.max_rates <= 400))
    assert np.all((a.intercepts >= -1) & (a.intercepts <= 0.9))
    # the neurons fire at max_rate at their preferred edge of the domain, and start at intercept
    edge = a.from_unit(a.encoders)  # x at z = e_i (the preferred direction)
    r = np.diag(a.rates(edge))
    np.testing.assert_allclose(r, a.max_rates, rtol=1e-10)
    np.testing.assert_allclose(a.center, [1.0])
    np.testing.assert_allclose(a.scale, [3.0])


def test_identity_and_function_decoding_with_domain_scaling():
    ens = build_ensemble(Ensemble(200, domain=(-3.0, 3.0), function=mc.engine_force), seed=0)
    x = np.linspace(-3, 3, 501)[:, None]
    y = mc.engine_force(x)
    err = np.sqrt(np.mean((ens.decode_rates(x) - y) ** 2)) / np.ptp(y)
    assert err < 0.01
    ident = ens.with_decoders(function_decoders(ens))
    assert np.sqrt(np.mean((ident.decode_rates(x) - x) ** 2)) < 0.02 * 6


def test_mean_removed_decoding_helps_offset_function():
    def fg(x):
        return mc.gravity_force(x[:, 0])

    x = np.linspace(0.0, 0.8, 801)[:, None]
    y = fg(x)
    ratios = []
    for seed in range(3):
        plain = build_ensemble(Ensemble(300, domain=(0, 0.8), function=fg), seed=seed)
        centred = build_ensemble(
            Ensemble(300, domain=(0, 0.8), function=fg, remove_mean=True), seed=seed
        )
        e_plain = np.sqrt(np.mean((plain.decode_rates(x)[:, 0] - y) ** 2))
        e_centred = np.sqrt(np.mean((centred.decode_rates(x)[:, 0] - y) ** 2))
        np.testing.assert_allclose(
            centred.decoders.offset, [fg(centred.from_unit(centred.eval_points)).mean()]
        )
        ratios.append(e_plain / e_centred)
    assert min(ratios) > 2.0


def test_weights_equal_gain_encoder_dot_decoder_and_drive_current():
    pre = build_ensemble(Ensemble(30, 2, domain=(-1.0, 1.0)), seed=1)
    post = build_ensemble(Ensemble(20, 2, domain=([0.0, -2.0], [1.0, 2.0])), seed=2)

    def f(x):
        return np.stack([x[:, 0] * x[:, 1], x[:, 0]], axis=1)

    conn = build_connection(pre, post, f, remove_mean=True)
    w = conn.weights()
    d = conn.decoders.matrix
    loop = np.array(
        [
            [post.gain[j] * (post.encoders[j] / post.scale) @ d[i] for i in range(30)]
            for j in range(20)
        ]
    )
    np.testing.assert_allclose(w, loop, rtol=1e-12)
    # post current from pre activities equals post.currents at the decoded value
    x = np.array([[0.3, -0.5]])
    a = pre.rates(x)
    y_hat = a @ d + conn.decoders.offset
    np.testing.assert_allclose(a @ w.T + conn.post_bias, post.currents(y_hat), rtol=1e-10)
    with pytest.raises(BuildError, match="dimensions"):
        build_connection(pre, post, lambda x: x[:, 0])


def test_fixed_parameters_and_validation():
    gain, bias = gain_bias(np.array([250.0, 300.0]), np.array([0.1, -0.3]))
    ens = build_ensemble(
        Ensemble(2, encoders=np.array([[2.0], [-1.0]]), gain=gain, bias=bias, n_eval_points=50),
        seed=0,
    )
    np.testing.assert_array_equal(ens.encoders, [[1.0], [-1.0]])
    np.testing.assert_allclose(ens.intercepts, [0.1, -0.3])
    np.testing.assert_allclose(ens.max_rates, [250.0, 300.0])
    with pytest.raises(BuildError, match="together"):
        build_ensemble(Ensemble(2, gain=gain), seed=0)
    with pytest.raises(BuildError, match="domain"):
        build_ensemble(Ensemble(2, domain=(1.0, 1.0)), seed=0)
    with pytest.raises(BuildError, match="function"):
        build_ensemble(Ensemble(5, function=lambda x: np.ones((3, 3))), seed=0)
    with pytest.raises(BuildError, match="shape"):
        ens.currents(np.ones((3, 2)))


def test_npz_roundtrip(tmp_path):
    ens = build_ensemble(Ensemble(50, domain=(-0.1, 0.1), function=mc.friction_force), seed=9)
    path = tmp_path / "ens.npz"
    ens.to_npz(path)
    back = BuiltEnsemble.from_npz(path)
    x = np.linspace(-0.1, 0.1, 11)[:, None]
    np.testing.assert_array_equal(back.decode_rates(x), ens.decode_rates(x))
    assert back.lif == ens.lif
