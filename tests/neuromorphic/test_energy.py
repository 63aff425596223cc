"""Operation counts per message, step and episode, and the energy estimates made from them."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rxspike.cli import main
from rxspike.mountain_car import build_mountain_car, mountain_car_agent
from rxspike.mountain_car.experiment import run_mountain_car
from rxspike.neuromorphic import ENERGY_MODELS, analytic_flops, energy_estimate
from rxspike.spiking.counts import OperationCounts


@pytest.fixture(scope="module")
def g():
    return build_mountain_car(seed=0)


def test_counts_of_one_evaluation_follow_its_spikes_and_routing(g):
    points = np.array([[-0.5, 0.01, 2.0], [0.3, -0.02, -1e6], [-1.5, 0.3, 0.0], [0.0, 0.0, 0.5]])
    ev = g.evaluate(points)
    c = OperationCounts.of(g, ev)
    trains = {p.population: p.trains for p in ev.spikes}
    n_in = sum(t.n_spikes for name, t in trains.items() if name != "output")
    n_out = trains["output"].n_spikes
    assert (c.input_spikes, c.output_spikes) == (n_in, n_out)
    assert c.synaptic_events == n_in * 100 + n_out * 2  # fan-out: N_Q, then the 2 outputs
    # active neurons: every population that got a point (routing), plus Q for every point
    _, _, jobs = g.route(points)
    sizes = {(t, k): p.ensemble.n_neurons for t, ps in enumerate(g.pieces)
             for k, p in enumerate(ps)}
    active = sum(sizes[(t, k)] * len(rows) for t, k, rows, _ in jobs) + 100 * len(points)
    duration = 0.07
    assert c.active_neuron_seconds == pytest.approx(active * duration)
    assert c.active_neuron_seconds + c.inactive_neuron_seconds == pytest.approx(
        len(points) * g.n_neurons * duration)
    # a chip stepping every neuron every 0.1 ms: neurons x steps x points
    assert sum(c.chip_updates(1e-4)) == g.n_neurons * 700 * len(points)
    direct = OperationCounts.of(g.with_form("direct"), g.with_form("direct").evaluate(points))
    assert direct.output_spikes == 0 and direct.synaptic_events == direct.input_spikes * 2


@pytest.mark.slow
def test_episode_json_reports_counts_per_message_step_and_episode(tmp_path, capsys):
    out = tmp_path / "ep.json"
    assert main(["mountain-car", "--steps", "3", "--no-progress", "--json-out", str(out)]) == 0
    capsys.readouterr()
    ops = json.loads(out.read_text())["operations"]
    total = ops["episode"]
    n = total["evaluations"]
    assert n > 3 and total["points"] == 7 * n
    for key, value in total.items():
        assert ops["per_message"][key] == pytest.approx(value / n)
        assert ops["per_step"][key] == pytest.approx(value / 3)
    assert total["cpu_s"] > 0
    # the estimate command reads the record
    assert main(["energy", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    per = report["per_message"]
    assert per["spiking"]["estimate"] and per["spiking"]["total_j"] > 0
    assert per["analytic"]["macs"] == 7 * 42
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"steps": 3}))
    assert main(["energy", str(bad)]) == 2
    assert "bad.json" in capsys.readouterr().err


def test_agent_counts_equal_the_nodes_own_spike_counters(g):
    agent = mountain_car_agent("spiking", transition=g, horizon=5)
    result = run_mountain_car(agent, 2, progress=False)
    nodes = [*agent.planner.transitions, agent.filter.transition]
    spikes = sum(node.spike_count for node in nodes)
    total = result.fields["operations"]["episode"]
    assert total["input_spikes"] + total["output_spikes"] == spikes
    assert total["evaluations"] == agent.evaluations
    # a second episode with the same agent reports its own share only
    again = run_mountain_car(agent, 1, progress=False).fields["operations"]["episode"]
    assert again["evaluations"] == agent.evaluations - total["evaluations"]


def test_energy_estimate_is_the_published_figures_times_the_counts():
    c = OperationCounts(evaluations=2, points=14, input_spikes=1000, output_spikes=200,
                        synaptic_events=100_000, active_neuron_seconds=0.5,
                        inactive_neuron_seconds=0.25)
    e = energy_estimate(c, "loihi", chip_dt=1e-3, per=2)
    loihi = ENERGY_MODELS["loihi"]
    assert loihi.synaptic_op_pj == 23.6 and loihi.active_update_pj == 81.0
    assert e["synaptic_j"] == pytest.approx(100_000 * 23.6e-12 / 2)
    assert e["active_updates_j"] == pytest.approx(500 * 81e-12 / 2)
    assert e["inactive_updates_j"] == pytest.approx(250 * 52e-12 / 2)
    assert e["spikes_j"] == pytest.approx(1200 * 1.7e-12 / 2)
    assert e["total_j"] == pytest.approx(sum(e[k] for k in (
        "synaptic_j", "active_updates_j", "inactive_updates_j", "spikes_j")))
    t = energy_estimate(c, "truenorth")
    assert t["active_updates_j"] is None and t["total_j"] == pytest.approx(100_000 * 26e-12)
    assert analytic_flops(7)["energy_j"] == pytest.approx(7 * 42 * 4.6e-12)
