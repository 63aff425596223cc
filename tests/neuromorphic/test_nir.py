"""NIR export and import (rxspike.neuromorphic): round trips, edited files, refusals."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

nir = pytest.importorskip("nir", reason="the nir extra is not installed")
h5py = pytest.importorskip("h5py", reason="h5py (the nir extra) is not installed")

from rxspike.cli import main  # noqa: E402
from rxspike.errors import BuildError  # noqa: E402
from rxspike.mountain_car import build_mountain_car  # noqa: E402
from rxspike.mountain_car.physics import transition  # noqa: E402
from rxspike.nef import Decoders, LIFParams  # noqa: E402
from rxspike.neuromorphic import (  # noqa: E402
    from_nir,
    load_nir_function,
    read_nir,
    to_nir,
    without_refractory,
    write_nir,
)


@pytest.fixture(scope="module")
def g():
    return build_mountain_car(seed=0, tau_ref=0.0)


def round_trip_points() -> np.ndarray:
    """24 points (x, v, u) over a box wider than every population's domain (docs/neuromorphic.md
    publishes the round trip's differences on them)."""
    rng = np.random.default_rng(5)
    n = 24
    return np.column_stack(
        [rng.uniform(-2.2, 1.4, n), rng.uniform(-0.45, 0.45, n), rng.uniform(-5, 5, n)]
    )


@pytest.fixture(scope="module")
def points():
    return round_trip_points()


def _same_spikes(a, b) -> float:
    """Largest spike-time difference of two evaluations (counts must be equal)."""
    worst = 0.0
    assert [p.population for p in a.spikes] == [p.population for p in b.spikes]
    for pa, pb in zip(a.spikes, b.spikes, strict=True):
        assert np.array_equal(pa.trains.counts, pb.trains.counts), pa.population
        if pa.trains.times.size:
            worst = max(worst, float(np.abs(pa.trains.times - pb.trains.times).max()))
    return worst


@pytest.mark.slow
@pytest.mark.parametrize("form", ["network", "direct"])
def test_round_trip_through_a_file_reproduces_spikes_and_values(g, points, form, tmp_path):
    sf = g.with_form(form)
    path = tmp_path / "g.nir"
    write_nir(to_nir(sf), path)
    back = load_nir_function(path)
    assert back.form == form and back.population_names() == sf.population_names()
    a, b = sf.evaluate(points), back.evaluate(points)
    assert _same_spikes(a, b) <= 1e-9
    assert np.abs(a.values - b.values).max() <= 1e-12
    assert a.input_spikes > 10_000  # the points exercise every population
    assert a.clipped == b.clipped and np.array_equal(a.pieces, b.pieces)


def test_the_graph_holds_the_weights_and_the_metadata_only_what_nir_cannot(g):
    graph = to_nir(g)
    post = g.output
    p = g.pieces[0][0]
    w = graph.nodes["gravity_0.weights"].weight
    # the paper's w_ji = alpha_j e_j . d_i, from the populations' own arrays
    expected = (post.gain[:, None] * post.encoders / post.scale) @ p.ensemble.decoders.matrix.T
    np.testing.assert_allclose(w, expected, rtol=1e-12)
    lif = graph.nodes["gravity_0"]
    assert np.all(lif.tau == 0.02) and np.all(lif.v_threshold == 1) and np.all(lif.r == 1)
    q = graph.nodes["output"]
    assert np.all(q.tau_syn == g.readout.tau_s) and np.all(q.tau_mem == 0.02)
    meta = json.loads(graph.metadata["rxspike"])
    assert set(meta) == {"format", "name", "form", "input_sizes", "terms", "readout",
                         "protocol", "decoders", "units"}
    flat = json.dumps(meta)
    assert "encoders" not in meta and len(flat) < 4000  # no copy of the arrays


def test_import_follows_edited_weights_and_time_constants(g, points, tmp_path):
    path = tmp_path / "g.nir"
    write_nir(to_nir(g), path)
    with h5py.File(path, "r+") as f:
        nodes = f["node"]["nodes"]
        nodes["gravity_0.weights"]["weight"][...] *= 1.1
        nodes["friction_0"]["tau"][...] = 0.03
    edited = load_nir_function(path)
    # the oracle: the same edits made to the function's own populations, run by rxspike
    p0 = g.pieces[0][0]
    dec = p0.ensemble.decoders
    p0 = replace(p0, ensemble=p0.ensemble.with_decoders(
        Decoders(dec.matrix * 1.1, dec.offset, dec.rmse)))
    f0 = g.pieces[1][0]
    f0 = replace(f0, ensemble=replace(f0.ensemble, lif=LIFParams(tau_rc=0.03, tau_ref=0.0)))
    oracle = replace(g, pieces=((p0, g.pieces[0][1]), (f0,), g.pieces[2]))
    a, b = oracle.evaluate(points), edited.evaluate(points)
    assert _same_spikes(a, b) <= 1e-9
    assert np.abs(a.values - b.values).max() <= 1e-12
    assert np.abs(a.values - g.evaluate(points).values).max() > 1e-3  # the edits matter


def test_full_rank_edit_still_imports_and_evaluates(g, points):
    graph = to_nir(g)
    rng = np.random.default_rng(0)
    w = graph.nodes["engine_0.weights"].weight
    graph.nodes["engine_0.weights"] = nir.Linear(w + 1e-3 * np.abs(w).max() * rng.standard_normal(
        w.shape))
    sf = from_nir(graph)
    assert sf.dim_sum > 3  # the factor space grew with the rank
    v = sf.evaluate(points[:4]).values
    assert np.all(np.isfinite(v))


def _graph_with(g, **changes):
    graph = to_nir(g)
    nodes, edges = dict(graph.nodes), list(graph.edges)
    for name, node in changes.get("nodes", {}).items():
        nodes[name] = node
    edges += changes.get("edges", [])
    meta = json.loads(graph.metadata["rxspike"])
    meta.update(changes.get("meta", {}))
    return nir.NIRGraph(nodes, edges, metadata={"rxspike": json.dumps(meta)}, type_check=False)


@pytest.mark.parametrize(
    "changes, named",
    [
        ({"nodes": {"conv": nir.Conv2d(None, np.ones((1, 1, 2, 2)), 1, 0, 1, 1, np.zeros(1))},
          "edges": [("output", "conv")]}, "'conv'"),
        ({"nodes": {"delay": nir.Delay(np.ones(100))}, "edges": [("output", "delay")]},
         "'delay'"),
        ({"edges": [("output", "gravity_0.weights")]}, "cycle"),
        ({"meta": {"colour": "red"}}, "'colour'"),
        ({"nodes": {"gravity_0.weights": nir.Linear(np.ones((100, 7)))}}, "'gravity_0.weights'"),
        ({"nodes": {"gravity_0": nir.IF(np.ones(300), np.ones(300))}}, "'gravity_0'"),
        ({"edges": [("x", "output.decode")]}, "('x', 'output.decode')"),
        ({"meta": {"readout": {"settle": 0.02, "window": -1.0}}}, "window"),
        ({"meta": {"input_sizes": [2, 0]}}, "input_sizes"),
        ({"meta": {"terms": []}}, "no term"),
        ({"nodes": {"engine_0.in": nir.Input(np.array([5]))}}, "'engine_0.in'"),
    ],
)
def test_shapes_rxspike_cannot_evaluate_are_refused_naming_the_node(g, changes, named):
    with pytest.raises(BuildError, match="NIR graph") as info:
        from_nir(_graph_with(g, **changes))
    assert named in str(info.value)


def test_non_finite_and_non_uniform_fields_are_refused(g):
    graph = to_nir(g)
    bad = graph.nodes["gravity_1.encode"]
    graph.nodes["gravity_1.encode"] = nir.Affine(np.where(bad.weight > 0, np.nan, bad.weight),
                                                 bad.bias)
    with pytest.raises(BuildError, match=r"'gravity_1\.encode' field 'weight' is not finite"):
        from_nir(graph)
    graph = to_nir(g)
    lif = graph.nodes["engine_0"]
    tau = lif.tau.copy()
    tau[3] = 0.05
    graph.nodes["engine_0"] = nir.LIF(tau, lif.r, lif.v_leak, lif.v_threshold, lif.v_reset)
    with pytest.raises(BuildError, match="'engine_0' field 'tau' varies"):
        from_nir(graph)


def test_hostile_files_are_refused_naming_the_file(g, tmp_path):
    junk = tmp_path / "junk.nir"
    junk.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(range(256)) * 4)
    with pytest.raises(BuildError, match=r"junk\.nir"):
        load_nir_function(junk)
    other = tmp_path / "other.nir"
    with h5py.File(other, "w") as f:
        f["node"] = np.arange(3)
    with pytest.raises(BuildError, match=r"other\.nir"):
        load_nir_function(other)
    with pytest.raises(BuildError, match=r"missing\.nir"):
        read_nir(tmp_path / "missing.nir")
    plain = tmp_path / "plain.nir"  # a valid NIR graph that is not rxspike's
    write_nir(nir.NIRGraph.from_list(nir.Input(np.array([2])), nir.Linear(np.ones((3, 2))),
                                     nir.Output(np.array([3]))), plain)
    with pytest.raises(BuildError, match=r"plain\.nir: no valid 'rxspike' metadata"):
        load_nir_function(plain)
    before = sorted(p.name for p in tmp_path.iterdir())
    with pytest.raises(BuildError):  # a refused export leaves no file behind
        write_nir(to_nir(build_mountain_car(seed=0)), tmp_path / "refractory.nir")
    assert sorted(p.name for p in tmp_path.iterdir()) == before


@pytest.mark.slow
def test_refractory_functions_are_refused_and_resolved(points):
    g2 = build_mountain_car(seed=1)  # the paper's tau_ref = 2 ms
    with pytest.raises(BuildError, match="tau_ref"):
        to_nir(g2)
    g0 = without_refractory(g2)
    assert all(p.ensemble.lif.tau_ref == 0 for ps in g0.pieces for p in ps)
    # the re-solved function still computes the Mountain Car transition (analytic oracle)
    s, u = points[:, :2], points[:, 2:]
    inside = (np.abs(points[:, 1]) < 0.4) & (points[:, 0] > -2) & (points[:, 0] < 1.2)
    err = np.abs(g0(s, u) - transition(s, np.clip(u, -3, 3)))[inside]
    assert err.max() < 0.01 * 0.4  # within 1% of the span of dv (~0.4)
    assert from_nir(to_nir(g0)).n_neurons == g0.n_neurons


def test_tau_ref_zero_builder_is_accurate():
    g0 = build_mountain_car(seed=2, tau_ref=0.0)
    x, v, u = np.meshgrid(np.linspace(-2, 1.2, 9), np.linspace(-0.4, 0.4, 5),
                          np.linspace(-3, 3, 5), indexing="ij")
    s = np.column_stack([x.ravel(), v.ravel()])
    u = u.ravel()[:, None]
    dv = (g0(s, u) - transition(s, u))[:, 1]
    assert np.sqrt(np.mean(dv**2)) < 0.005 * 0.396  # RMSE within 0.5% of dv's span


@pytest.mark.slow
def test_cli_exports_built_saved_and_learned_functions(tmp_path, capsys):
    out, saved = tmp_path / "g.nir", tmp_path / "g.npz"
    assert main(["nir", "export", str(out), "--save", str(saved)]) == 0
    assert "network form" in capsys.readouterr().out
    again = tmp_path / "again.nir"
    assert main(["nir", "export", str(again), "--model", str(saved)]) == 0
    p = np.array([[-0.5, 0.01, 1.0], [0.3, -0.02, -2.0]])
    np.testing.assert_array_equal(load_nir_function(out).evaluate(p).values,
                                  load_nir_function(again).evaluate(p).values)
    model = tmp_path / "m.npz"
    assert main(["learn", "--env", "rxspike/MountainCarParking-v0", "--transitions", "600",
                 "--seed", "0", "--out", str(model)]) == 0
    capsys.readouterr()
    learned = tmp_path / "learned.nir"
    assert main(["nir", "export", str(learned), "--model", str(model)]) == 2
    assert "tau_ref" in capsys.readouterr().err
    assert main(["nir", "export", str(learned), "--model", str(model), "--zero-tau-ref"]) == 0
    capsys.readouterr()
    assert main(["nir", "info", str(learned), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["form"] == "network" and info["output_neurons"] == 100
    junk = tmp_path / "junk.nir"
    junk.write_text("not hdf5")
    assert main(["nir", "info", str(junk)]) == 2
    assert "junk.nir" in capsys.readouterr().err
    assert main(["mountain-car", "--transition", str(junk), "--steps", "1"]) == 2
    assert "junk.nir" in capsys.readouterr().err


@pytest.mark.slow
def test_mountain_car_plans_with_an_imported_graph(tmp_path, capsys):
    graph, ref, got = tmp_path / "g.nir", tmp_path / "ref.json", tmp_path / "nir.json"
    assert main(["nir", "export", str(graph)]) == 0
    steps = ["--steps", "22", "--no-progress"]
    assert main(["mountain-car", "--controller", "reference", *steps, "--json-out", str(ref)]) == 0
    assert main(["mountain-car", "--transition", str(graph), *steps, "--json-out", str(got)]) == 0
    capsys.readouterr()
    a, b = json.loads(ref.read_text()), json.loads(got.read_text())
    assert b["transition"] == {"kind": "nir", "form": "network", "seed": None}
    assert b["first_step_at"]["0.5"] is not None
    assert abs(b["first_step_at"]["0.5"] - a["first_step_at"]["0.5"]) <= 3
    assert b["operations"]["episode"]["evaluations"] > 22
