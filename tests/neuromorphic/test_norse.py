"""Norse (an external NIR simulator) in the loop: driven with rxspike's inputs, it agrees with
rxspike's event-driven simulator up to its time discretisation."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip(
    "torch",
    reason="torch is not installed: the Norse tests need it (pip install torch==2.13.0, then "
    "pip install --no-deps norse==1.1.0 nirtorch==2.6)",
)
pytest.importorskip("norse", reason="norse is not installed (pip install --no-deps norse==1.1.0)")
pytest.importorskip("nir", reason="the nir extra is not installed")

from rxspike.errors import BuildError
from rxspike.mountain_car import build_mountain_car
from rxspike.neuromorphic import from_nir, to_nir
from rxspike.neuromorphic.norse_sim import NorseFunction

DV_SPAN = 0.396  # the output population's domain of dv


@pytest.fixture(scope="module", autouse=True)
def _one_torch_thread():
    """The graph's tensors are small: more threads only add overhead on a shared machine."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def g():
    return build_mountain_car(seed=0, tau_ref=0.0)


@pytest.fixture(scope="module")
def points():
    rng = np.random.default_rng(3)
    return np.column_stack(
        [rng.uniform(-2.0, 1.2, 14), rng.uniform(-0.4, 0.4, 14), rng.uniform(-3.5, 3.5, 14)]
    )


def test_norse_is_driven_by_rxspikes_own_currents(g, points):
    nf = NorseFunction(g, dt=1e-3)
    _, _, jobs = g.route(points)
    names = g.population_names()
    index = {(t, k): i for i, (t, k) in enumerate((t, k) for t, ps in enumerate(g.pieces)
                                                   for k in range(len(ps)))}
    job_names = [names[index[(t, k)]] for t, k, _, _ in jobs]
    net = g.network(jobs, job_names, len(points))
    by_name = {p.name: p.bias for p in net.populations}
    expected = np.concatenate([by_name[name] for name in names], axis=1)
    got = nf.currents(points)
    assert np.abs(got - expected).max() <= 1e-5 * np.abs(expected).max()  # float32
    assert np.count_nonzero(expected == 0) > 0 and np.all(got[expected == 0] == 0)  # gated off


def test_the_stepped_loop_equals_nirtorchs_executor(g, points):
    nf = NorseFunction(g, dt=2e-3)
    a, b = nf.evaluate(points[:7]), nf.evaluate(points[:7], executor=True)
    assert a["input_spikes"] == b["input_spikes"] > 0
    np.testing.assert_array_equal(a["output_times"], b["output_times"])


def test_norse_agrees_with_the_event_driven_result_and_converges_in_dt(g, points):
    points = points[:7]
    ref = g.evaluate(points)
    errors, deficit = {}, {}
    for dt in (5e-4, 1e-4):
        run = NorseFunction(g, dt).evaluate(points)
        errors[dt] = np.sqrt(np.mean((run["values"] - ref.values) ** 2, axis=0))
        # spikes: the grid delays each crossing to the end of its step, so fewer fire
        deficit[dt] = (1 - run["input_spikes"] / ref.input_spikes,
                       1 - run["output_spikes"] / ref.output_spikes)
    assert all(0 < d < 0.01 for d in deficit[1e-4])
    assert all(a < 0.5 * b for a, b in zip(deficit[1e-4], deficit[5e-4], strict=True))
    assert errors[1e-4][1] < 0.006 * DV_SPAN  # within 0.6% of dv's span at dt = 0.1 ms
    assert errors[1e-4][1] < 0.5 * errors[5e-4][1]  # first order in dt
    np.testing.assert_allclose(errors[1e-4][0], errors[1e-4][1], rtol=1e-6)  # x' = x + v'


def test_norse_runs_an_imported_graph_and_refuses_refractory_populations(g, points):
    imported = from_nir(to_nir(g))
    a = NorseFunction(imported, dt=1e-3).evaluate(points[:7])["values"]
    b = NorseFunction(g, dt=1e-3).evaluate(points[:7])["values"]
    assert np.abs(a - b).max() < 1e-4  # float32 drives of the same graph
    with pytest.raises(BuildError, match="refractory"):
        NorseFunction(build_mountain_car(seed=0))
    with pytest.raises(BuildError, match="network form"):
        NorseFunction(g.with_form("direct"))
    with pytest.raises(BuildError, match="divide"):
        NorseFunction(g, dt=3e-3)
