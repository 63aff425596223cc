"""Trace schema 2 (step and run records) and the replay's frames; schema-1 traces still read.

The oracles are the files themselves parsed line by line here, the episode's own record
(``EpisodeResult``), and the schema-1 fixtures in ``tests/data`` written by the demo of commit
154e681 (``tests/data/make_v1_traces.py``)."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from rxspike.errors import FileFormatError
from rxspike.mountain_car.demo import run_demo
from rxspike.tracing import SCHEMA_VERSION, Tracer, load_trace, read_trace
from rxspike.web.replay import parse_edge, trace_frames

DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A 4-step spiking demo run written both ways, and its record."""
    folder = tmp_path_factory.mktemp("traces")
    out = {}
    for suffix in (".jsonl", ".json"):
        path = folder / f"run{suffix}"
        result = run_demo(4, "spiking", path, io.StringIO(), horizon=2, seed=0, live=False)
        out[suffix] = (path, result)
    return out


def _lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_step_records_carry_the_car_of_each_step(recorded: dict) -> None:
    path, result = recorded[".jsonl"]
    lines = _lines(path)
    assert lines[0] == {**lines[0], "type": "header", "schema": SCHEMA_VERSION}
    steps = [r for r in lines if r["type"] == "step"]
    assert [r["step"] for r in steps] == [0, 1, 2, 3, 4]
    assert [r["fields"]["position"] for r in steps[1:]] == result.series["positions"]
    assert [r["fields"]["force"] for r in steps[1:]] == result.series["forces"]
    assert [r["fields"]["free_energy"] for r in steps[1:]] == result.free_energy
    assert all(len(r["fields"]["plan"]) == 2 for r in steps[1:])
    runs = [r for r in lines if r["type"] == "run"]
    assert [r["phase"] for r in runs] == ["begin", "end"]
    assert runs[0]["fields"]["transition"]["form"] == "network"
    assert runs[1]["fields"]["arrival_step"] == result.fields["arrival_step"]
    # every step's raster evaluation has its centre point's spikes in the file
    kept = {r["evaluation"] for r in lines if r["type"] == "spikes" and r["batch"] == 0}
    assert {r["fields"]["evaluation"] for r in steps[1:]} <= kept


@pytest.mark.parametrize("suffix", [".jsonl", ".json"])
def test_load_trace_reads_every_record_of_both_formats(recorded: dict, suffix: str) -> None:
    path, result = recorded[suffix]
    trace = load_trace(path)
    assert trace.schema == SCHEMA_VERSION
    assert [s.fields["position"] for s in trace.steps][1:] == result.series["positions"]
    assert trace.run_fields("end")["steps"] == 4
    messages, spikes = read_trace(path)  # the older reader still reads a schema-2 file
    assert len(messages) == len(trace.messages)
    assert len(spikes) == sum(len(b) for b in trace.spikes)


def test_replay_frames_match_the_recorded_run(recorded: dict) -> None:
    path, result = recorded[".jsonl"]
    frames, dim, note = trace_frames(load_trace(path), "s1.marginal")
    assert note == "" and dim == 2 and [f.step for f in frames] == [0, 1, 2, 3, 4]
    lines = _lines(path)
    for frame in frames[1:]:
        assert frame.fields["position"] == result.series["positions"][frame.step - 1]
        ev = frame.fields["evaluation"]
        expected = sum(len(r["neuron"]) for r in lines if r["type"] == "spikes"
                       and r["evaluation"] == ev and r["batch"] == 0)
        assert sum(len(n) for n, _ in frame.spikes.values()) == expected > 0
        # the edge's value is its latest message before the step record
        seq = next(r["seq"] for r in lines if r["type"] == "step" and r["step"] == frame.step)
        last = [r for r in lines if r["type"] == "message" and r["edge"] == "s1"
                and r["direction"] == "marginal" and r["seq"] < seq][-1]
        assert frame.edge == (last["mean"], last["var"])


@pytest.mark.parametrize("name", ["v1_spiking.jsonl", "v1_reference.json"])
def test_schema_1_traces_still_read(name: str) -> None:
    path = DATA / name
    trace = load_trace(path)
    assert trace.schema == 1 and trace.steps == [] and trace.runs == []
    if path.suffix == ".jsonl":
        lines = _lines(path)
        assert len(trace.messages) == sum(r["type"] == "message" for r in lines)
        assert sum(len(b) for b in trace.spikes) == sum(
            len(r["neuron"]) for r in lines if r["type"] == "spikes")
    else:
        events = json.loads(path.read_text())["traceEvents"]
        assert len(trace.messages) == sum(e.get("cat") == "message" for e in events)
    frames, _, note = trace_frames(trace)
    assert "schema-1" in note and [f.step for f in frames] == [0, 1]
    assert all(f.fields == {} for f in frames)
    if path.suffix == ".jsonl":
        assert all(sum(len(n) for n, _ in f.spikes.values()) > 0 for f in frames)


def test_bad_step_and_run_records_are_refused(tmp_path: Path) -> None:
    with Tracer() as tracer:
        with pytest.raises(ValueError, match="step must be an integer"):
            tracer.step_record(-1, {})
        with pytest.raises(ValueError, match="'plan' holds a object"):
            tracer.step_record(1, {"plan": object()})
        with pytest.raises(ValueError, match="phase must be one of"):
            tracer.run_record("middle", {})
        record = tracer.step_record(2, {"plan": np.array([0.5, 0.25]), "x": np.float64(1.5)})
        assert record.fields == {"plan": [0.5, 0.25], "x": 1.5}
    newer = tmp_path / "new.jsonl"
    newer.write_text(json.dumps({"type": "header", "schema": SCHEMA_VERSION + 1}) + "\n")
    newest = f"new.jsonl: trace schema version {SCHEMA_VERSION + 1}"
    with pytest.raises(FileFormatError, match=newest):
        load_trace(newer)
    with pytest.raises(ValueError, match=r"NAME\.DIRECTION"):
        parse_edge("s1")
