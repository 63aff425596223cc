"""Tests of the tracer, its sinks (memory, JSON lines, Chrome trace) and the trace readers."""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from rxspike.engine import Data, FactorGraph, Linear, Prior
from rxspike.gaussian import Gaussian
from rxspike.sim.spikes import SpikeTrains
from rxspike.tracing import (
    SCHEMA_VERSION,
    ChromeTraceSink,
    JsonlSink,
    MemorySink,
    MessageEvent,
    SpikeEvent,
    Tracer,
    read_trace,
    summarize,
)

CHROME_KEYS = {"name", "ph", "ts", "pid", "tid"}


def record_small(tracer: Tracer) -> dict:
    """Record a fixed set of events; return what was recorded, independently of the tracer."""
    cov = np.array([[2.0, 0.5], [0.5, 1.0]])
    tracer.step = 1
    tracer.message("x_1", "forward", "transition_1", Gaussian([0.25, -1.0], cov), wave=3)
    tracer.message("u_1", "backward", "goal", Gaussian(1.5, 1e-12))
    tracer.message("x_1", "marginal", "", Gaussian.point([1.0, 2.0]))
    tracer.message("y_1", "backward", "data", Gaussian.flat(1), step=7)
    ev = tracer.next_evaluation()
    tracer.spikes("ens_x", [3, 0, 3], [0.001, 0.0025, 0.0401], evaluation=ev)
    tracer.spikes("ens_u", np.array([1], dtype=np.int32), np.array([0.02]), batch=1, evaluation=ev)
    tracer.spikes("ens_x", [2, 5], [0.0, 0.013], evaluation=tracer.next_evaluation())
    messages = [
        # (edge, direction, node, dim, form, mean, var, logdet, step, wave)
        (
            "x_1",
            "forward",
            "transition_1",
            2,
            "moments",
            (0.25, -1.0),
            (2.0, 1.0),
            math.log(2.0 * 1.0 - 0.25),
            1,
            3,
        ),
        ("u_1", "backward", "goal", 1, "moments", (1.5,), (1e-12,), math.log(1e-12), 1, None),
        ("x_1", "marginal", "", 2, "moments", (1.0, 2.0), (0.0, 0.0), None, 1, None),
        ("y_1", "backward", "data", 1, "flat", None, None, None, 7, None),
    ]
    spikes = [  # (seq, population, neuron, t, batch, evaluation)
        (4, "ens_x", 3, 0.001, 0, 0),
        (4, "ens_x", 0, 0.0025, 0, 0),
        (4, "ens_x", 3, 0.0401, 0, 0),
        (5, "ens_u", 1, 0.02, 1, 0),
        (6, "ens_x", 2, 0.0, 0, 1),
        (6, "ens_x", 5, 0.013, 0, 1),
    ]
    return {"messages": messages, "spikes": spikes}


def check_messages(events: list[MessageEvent], expected: list[tuple]) -> None:
    assert [e.seq for e in events] == list(range(len(expected)))
    for event, (edge, direction, node, dim, form, mean, var, logdet, step, wave) in zip(
        events, expected, strict=True
    ):
        assert (event.edge, event.direction, event.node, event.dim, event.form) == (
            edge,
            direction,
            node,
            dim,
            form,
        )
        assert (event.step, event.wave) == (step, wave)
        if mean is None:
            assert event.mean is None and event.var is None
        else:
            np.testing.assert_allclose(event.mean, mean, rtol=1e-12)
            np.testing.assert_allclose(event.var, var, rtol=1e-12)
        if logdet is None:
            assert event.logdet is None
        else:
            assert event.logdet == pytest.approx(logdet, rel=1e-12)
    walls = [e.wall for e in events]
    assert walls == sorted(walls) and walls[0] >= 0.0


def check_spikes(events: list[SpikeEvent], expected: list[tuple]) -> None:
    got = [(e.seq, e.population, e.neuron, e.t, e.batch, e.evaluation) for e in events]
    assert got == expected
    assert all(e.step == 1 for e in events)


def test_memory_sink_holds_exactly_the_recorded_events() -> None:
    with Tracer() as tracer:
        expected = record_small(tracer)
    memory = tracer.memory
    check_messages(memory.messages, expected["messages"])
    spikes = [e for e in memory.events() if isinstance(e, SpikeEvent)]
    check_spikes(spikes, expected["spikes"])
    assert [len(b) for b in memory.spike_batches] == [3, 1, 2]
    assert len(list(memory.events())) == 4 + 6


@pytest.mark.parametrize("suffix", [".jsonl", ".json"])
def test_file_trace_holds_exactly_the_recorded_events(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"run{suffix}"
    with Tracer.to_file(path, MemorySink()) as tracer:
        expected = record_small(tracer)
    messages, spikes = read_trace(path)
    check_messages(messages, expected["messages"])
    check_spikes(spikes, expected["spikes"])
    # lossless: the file gives back the very same events as the memory sink
    assert messages == tracer.memory.messages
    assert spikes == [e for e in tracer.memory.events() if isinstance(e, SpikeEvent)]
    summary = summarize(path)
    assert summary.messages_per_edge == {"x_1": 2, "u_1": 1, "y_1": 1}
    assert summary.messages_per_direction == {"forward": 1, "backward": 2, "marginal": 1}
    assert summary.spikes_per_population == {"ens_x": 5, "ens_u": 1}
    assert summary.evaluations == 2
    text = summary.to_text()
    assert "4 messages on 3 edges" in text and "6 spikes in 2 populations" in text


def test_chrome_trace_is_valid_trace_event_json(tmp_path: Path) -> None:
    path = tmp_path / "run.json"
    with Tracer(ChromeTraceSink(path)) as tracer:
        record_small(tracer)
    data = json.loads(path.read_text())
    assert isinstance(data, dict) and isinstance(data["traceEvents"], list)
    events = data["traceEvents"]
    for event in events:
        assert CHROME_KEYS <= set(event), event
        assert isinstance(event["name"], str) and event["ph"] in {"M", "i"}
        assert isinstance(event["ts"], (int, float)) and event["ts"] >= 0
        assert isinstance(event["pid"], int) and isinstance(event["tid"], int)
    meta = [e for e in events if e["ph"] == "M"]
    threads = {(e["pid"], e["tid"]): e["args"]["name"] for e in meta if e["name"] == "thread_name"}
    processes = {e["pid"] for e in meta if e["name"] == "process_name"}
    messages = [e for e in events if e.get("cat") == "message"]
    spikes = [e for e in events if e.get("cat") == "spike"]
    assert len(messages) == 4 and len(spikes) == 6
    # one thread per edge and one per population, named by metadata events
    for e in messages:
        assert threads[(e["pid"], e["tid"])] == e["args"]["edge"]
        assert e["name"] == f"{e['args']['edge']}.{e['args']['direction']}"
        assert e["ts"] == pytest.approx(e["args"]["wall"] * 1e6)
    for e in spikes:
        assert threads[(e["pid"], e["tid"])] == e["args"]["population"]
    assert {e["pid"] for e in messages + spikes} <= processes
    assert len({e["pid"] for e in messages}) == 1 and len({e["pid"] for e in spikes}) == 1
    assert {e["pid"] for e in messages} != {e["pid"] for e in spikes}
    # evaluations laid end to end: evaluation 1 starts at the last spike of evaluation 0
    ts = {(e["args"]["evaluation"], e["args"]["t"]): e["ts"] for e in spikes}
    assert ts[(0, 0.001)] == pytest.approx(1e3)
    assert ts[(1, 0.0)] == pytest.approx(0.0401 * 1e6)
    assert ts[(1, 0.013)] == pytest.approx((0.0401 + 0.013) * 1e6)


def test_unterminated_chrome_trace_is_still_readable(tmp_path: Path) -> None:
    path = tmp_path / "run.json"
    with Tracer(ChromeTraceSink(path)) as tracer:
        expected = record_small(tracer)
    text = path.read_text()
    cut = tmp_path / "cut.json"
    cut.write_text(text[: text.rindex("]")])  # as left by a run killed before close()
    messages, spikes = read_trace(cut)
    check_messages(messages, expected["messages"])
    check_spikes(spikes, expected["spikes"])


def test_jsonl_has_header_and_one_record_per_call(tmp_path: Path) -> None:
    path = tmp_path / "run.jsonl"
    with Tracer(JsonlSink(path)) as tracer:
        record_small(tracer)
    records = [json.loads(line) for line in path.read_text().splitlines()]
    assert records[0]["type"] == "header" and records[0]["schema"] == SCHEMA_VERSION
    assert [r["type"] for r in records[1:]] == ["message"] * 4 + ["spikes"] * 3


def small_chain() -> tuple[FactorGraph, Prior, Data]:
    graph = FactorGraph()
    x, y = graph.edge("x", 1), graph.edge("y", 1)
    prior = graph.add(Prior("prior", x))
    graph.add(Linear("scale", x, y, 2.0, 1.0))
    data = graph.add(Data("obs", y))
    return graph, prior, data


def test_attach_to_graph_records_each_emission_with_its_sender() -> None:
    graph, prior, data = small_chain()
    tracer = Tracer()
    tracer.attach(graph)
    # a user listens to both marginals, so every message of the chain is computed
    graph.edges["x"].marginal.subscribe(lambda _m: None)
    graph.edges["y"].marginal.subscribe(lambda _m: None)
    prior.push(Gaussian(0.5, 2.0))
    new = tracer.memory.messages
    assert [(e.edge, e.direction, e.node) for e in new] == [
        ("x", "forward", "prior"),
        ("y", "forward", "scale"),
    ]
    # closed form of y = 2 x + 1 with x ~ N(0.5, 2)
    assert new[1].mean == pytest.approx((2.0,)) and new[1].var == pytest.approx((8.0,))
    before = len(tracer.memory.messages)
    data.push(3.0)
    new = tracer.memory.messages[before:]
    assert [(e.edge, e.direction, e.node) for e in new] == [
        ("y", "backward", "obs"),
        ("x", "backward", "scale"),
        ("y", "marginal", ""),
        ("x", "marginal", ""),
    ]
    # backward through y = 2 x + 1 from the point mass y = 3: x = 1 exactly
    assert new[1].mean == pytest.approx((1.0,)) and new[1].var == (0.0,)
    assert new[1].logdet is None
    assert new[3].mean == pytest.approx((1.0,))  # the point mass fixes the marginal of x
    assert len({e.wave for e in new}) == 1  # one push, one wave
    tracer.close()
    count = len(tracer.memory.messages)
    prior.push(Gaussian(0.0, 1.0))  # detached on close: nothing recorded, nothing raised
    assert len(tracer.memory.messages) == count


def test_attach_to_node_records_only_its_outbound_messages() -> None:
    graph, prior, data = small_chain()
    graph.edges["x"].marginal.subscribe(lambda _m: None)
    graph.edges["y"].marginal.subscribe(lambda _m: None)
    scale = graph.nodes["scale"]
    with Tracer() as tracer:
        tracer.attach(scale)
        # attaching subscribes to nothing: no message is computed or recorded by it
        assert tracer.memory.messages == []
        prior.push(Gaussian(0.0, 1.0))
        data.push(1.0)
    recorded = tracer.memory.messages
    assert {e.node for e in recorded} == {"scale"}
    assert Counter((e.edge, e.direction) for e in recorded) == {
        ("y", "forward"): 1,
        ("x", "backward"): 1,
    }


def test_attach_uses_set_tracer_hook_and_detaches_on_close() -> None:
    class Producer:
        tracer = None

        def set_tracer(self, tracer: Tracer | None) -> None:
            self.tracer = tracer

        def emit(self) -> None:
            if self.tracer is not None:
                self.tracer.spikes("p", [0], [0.5])

    producer = Producer()
    producer.emit()  # off by default
    with Tracer() as tracer:
        tracer.attach(producer)
        assert producer.tracer is tracer
        producer.emit()
    assert producer.tracer is None
    assert [len(b) for b in tracer.memory.spike_batches] == [1]
    with pytest.raises(TypeError, match="cannot trace a int"):
        Tracer().attach(3)


def test_spike_trains_are_recorded_per_batch_element() -> None:
    counts = np.array([[2, 0, 1], [0, 1, 0]])
    times = np.array([0.1, 0.3, 0.2, 0.05])  # sorted by (batch, neuron, time)
    trains = SpikeTrains.from_counts(times, counts)
    with Tracer() as tracer:
        tracer.spike_trains("ens", trains, evaluation=4)
    got = [(e.batch, e.neuron, e.t, e.evaluation) for e in tracer.memory.events()]
    assert got == [(0, 0, 0.1, 4), (0, 0, 0.3, 4), (0, 2, 0.2, 4), (1, 1, 0.05, 4)]


def test_bad_input_gives_clear_errors(tmp_path: Path) -> None:
    tracer = Tracer()
    with pytest.raises(ValueError, match=r"edge 'x'.*direction"):
        tracer.message("x", "sideways", "n", Gaussian(0.0, 1.0))
    with pytest.raises(ValueError, match=r"'ens'.*different lengths"):
        tracer.spikes("ens", [0, 1], [0.1])
    with pytest.raises(ValueError, match=r"'ens'.*integers >= 0"):
        tracer.spikes("ens", [0.5], [0.1])
    with pytest.raises(ValueError, match=r"'ens'.*integers >= 0"):
        tracer.spikes("ens", [-1], [0.1])
    with pytest.raises(ValueError, match=r"'ens'.*finite"):
        tracer.spikes("ens", [1], [np.nan])
    with pytest.raises(ValueError, match=r"'ens'.*1-D"):
        tracer.spikes("ens", [[1]], [[0.1]])
    assert tracer.memory.records == []
    tracer.close()
    with pytest.raises(RuntimeError, match="closed"):
        tracer.spikes("ens", [1], [0.1])
    with pytest.raises(ValueError, match=r"\.jsonl.*\.json"):
        Tracer.to_file(tmp_path / "run.txt")
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"type": "header", "schema": 1}\n{"type": "message", "seq": 0}\n')
    with pytest.raises(ValueError, match="line 2"):
        read_trace(bad)
    with pytest.raises(ValueError, match="traceEvents"):
        (tmp_path / "bad.json").write_text("[1, 2]")
        read_trace(tmp_path / "bad.json")


def test_plot_trace_writes_a_png(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    from rxspike.tracing import plot_trace

    path = tmp_path / "run.jsonl"
    with Tracer.to_file(path) as tracer:
        record_small(tracer)
    out = tmp_path / "trace.png"
    plot_trace(path, out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_trace_labels_each_population_at_the_middle_of_its_band(tmp_path: Path) -> None:
    """The raster stacks the populations; each y label sits in the middle of its own band
    (between the lowest and the highest neuron slot of that population), in its colour."""
    pytest.importorskip("matplotlib")
    from rxspike.tracing import read_trace
    from rxspike.tracing.summary import _trace_figure

    path = tmp_path / "run.jsonl"
    spiking = {"low": [3, 5, 9], "high": [2, 7]}  # neurons that spike; slot 0 is silent
    with Tracer.to_file(path) as tracer:
        tracer.next_evaluation()
        for pop, neurons in spiking.items():
            tracer.spikes(pop, neurons, [0.01 * (k + 1) for k in range(len(neurons))])
    fig = _trace_figure(*read_trace(path))
    raster = fig.axes[0]
    bands = {c.get_label(): c for c in raster.collections if c.get_label() in spiking}
    ticks = dict(zip([t.get_text() for t in raster.get_yticklabels()], raster.get_yticks(),
                     strict=True))
    # the bands: "low" holds slots 0..9, a gap of one, "high" holds slots 11..18
    assert ticks == pytest.approx({"low": 4.5, "high": 11 + 3.5})
    for label in raster.get_yticklabels():
        ys = bands[label.get_text()].get_offsets()[:, 1]
        others = [b.get_offsets()[:, 1] for n, b in bands.items() if n != label.get_text()]
        assert ys.min() <= ticks[label.get_text()] <= ys.max()
        assert all(not (o.min() <= ticks[label.get_text()] <= o.max()) for o in others)
        np.testing.assert_allclose(label.get_color(),
                                   bands[label.get_text()].get_facecolor()[0])
    assert raster.get_ylabel()
