"""Tests of the live terminal demo: frame rendering, the TTY and non-TTY paths, subcommands."""

from __future__ import annotations

import io
import json
import os
import re
import select
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console

from rxspike.mountain_car import mountain_car_agent
from rxspike.mountain_car.demo import (
    CAR,
    PLAN,
    DemoFrame,
    live_layout,
    render_text,
    run_demo,
)
from rxspike.tracing import Tracer, read_trace, summarize
from rxspike.tracing.live import SPIKE, LiveSink

ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")

# Synthetic activity recorded at every step (known spikes for the raster checks): neuron i
# of "ens_x" spikes once at t = 0.01 i (i = 0..9) and edge "x_k" gets k messages at step k.
HOOK = """
import numpy as np
from rxspike.gaussian import Gaussian

def hook(step, tracer):
    ev = tracer.next_evaluation()
    tracer.spikes("ens_x", np.arange(10), 0.01 * np.arange(10), evaluation=ev)
    for _ in range(step):
        tracer.message(f"x_{step}", "forward", "transition", Gaussian([0.0, 1.0], np.eye(2)))
"""


def hook_namespace() -> dict:
    namespace: dict = {}
    exec(HOOK, namespace)
    return namespace


def naive_positions(steps: int) -> np.ndarray:
    """The paper's Mountain Car equations from (-0.5, 0) with full throttle (oracle)."""
    x, v, xs = -0.5, 0.0, []
    for _ in range(steps):
        if x < 0:
            fg = -0.05 * (2 * x + 1)
        else:
            fg = -0.05 * ((1 + 5 * x**2) ** -0.5 + x**2 * (1 + 5 * x**2) ** -1.5 + x**4 / 16)
        v = v + fg - 0.1 * v + 0.04 * np.tanh(100.0)
        x = x + v
        xs.append(x)
    return np.array(xs)


def expected_column(x: float, width: int) -> int:
    """Column of position x when [-2, 2] spans columns 0 .. width - 1."""
    return round((x + 2.0) / 4.0 * (width - 1))


def hill_lines(screen: list[str]) -> list[str]:
    """The lines between the status line and the force line."""
    end = next(i for i, line in enumerate(screen) if line.startswith("action u"))
    return screen[1:end]


def last_frame(raw: str) -> list[str]:
    """The screen after the last redraw of a ``rich`` Live: what follows its last erase."""
    return [line.rstrip() for line in
            ANSI.sub("", raw.split("\x1b[2K")[-1]).replace("\r", "").splitlines()]


def raster_rows(screen: list[str], population: str) -> dict[int, str]:
    start = next(i for i, line in enumerate(screen) if line.startswith(f"{population}:"))
    rows = {}
    for line in screen[start + 1 :]:
        m = re.match(r"^\s*(\d+)  ([.|]+)$", line)
        if not m:
            break
        rows[int(m.group(1))] = m.group(2)
    return rows


def check_raster(rows: dict[int, str]) -> None:
    """Neuron i spiked once at 0.01 i, on an axis 0 .. 0.09 s: one mark in its bin."""
    assert rows, "no raster rows on screen"
    for neuron, row in rows.items():
        bins = len(row)
        marks = [i for i, ch in enumerate(row) if ch == SPIKE]
        assert marks == [min(int(0.01 * neuron / 0.09 * bins), bins - 1)], (neuron, row)


def frame(position: float, **kw) -> DemoFrame:
    base = dict(step=1, steps=5, controller="test", position=position, velocity=0.0,
                action=1.0, force=0.04 * np.tanh(1.0))
    base.update(kw)
    return DemoFrame(**base)


@pytest.mark.parametrize("x", [-1.9, -0.5, 0.0, 0.5, 1.3])
def test_car_is_drawn_above_the_surface_at_its_column(x: float) -> None:
    screen = render_text(frame(x, goal=None), width=81).splitlines()
    hill = hill_lines(screen)
    cars = [(r, c) for r, line in enumerate(hill) for c, ch in enumerate(line) if ch == CAR]
    assert len(cars) == 1
    row, col = cars[0]
    assert col == expected_column(x, 81)
    below = hill[row + 1][col] if col < len(hill[row + 1]) else " "
    assert below in "_/\\", f"no surface under the car: {below!r}"
    assert all(len(line) <= 81 for line in screen)


def test_plan_counts_and_raster_are_drawn() -> None:
    plan = [-1.0, 1.0, 1.5]
    spikes = {"ens_x": (np.arange(10), 0.01 * np.arange(10)), "ens_u": (np.array([4]),
                                                                         np.array([0.0]))}
    counts = {"a": 3, "b": 10, "c": 1, "d": 7}
    screen = render_text(frame(-0.5, plan=plan, message_counts=counts, spikes=spikes),
                         width=80, top=3, raster_rows=20).splitlines()
    hill = hill_lines(screen)
    for x in plan:
        col = expected_column(x, 80)
        assert any(col < len(line) and line[col] == PLAN for line in hill), x
    table = screen[screen.index("messages per edge (top 3 of 4, 21 in all)") + 1 :][:3]
    assert [line.split()[:2] for line in table] == [["b", "10"], ["d", "7"], ["a", "3"]]
    rows = raster_rows(screen, "ens_x")
    assert sorted(rows) == list(range(10))  # 20 rows allowed: every active neuron shown
    check_raster(rows)
    assert raster_rows(screen, "ens_u")[4][0] == SPIKE
    small = render_text(frame(-0.5, spikes=spikes), width=80, max_lines=30).splitlines()
    assert len(small) <= 30 and 0 < len(raster_rows(small, "ens_x")) < 10


def test_live_layout_holds_the_frame_in_the_terminal_size() -> None:
    spikes = {"ens_x": (np.arange(10), 0.01 * np.arange(10))}
    counts = {"a": 3, "b": 10}
    layout = live_layout(frame(0.5, message_counts=counts, spikes=spikes), width=70, height=40)
    console = Console(file=io.StringIO(), width=70, height=40, record=True)
    console.print(layout)
    screen = [line.rstrip() for line in console.export_text().splitlines()]
    assert len(screen) == 40 and all(len(line) <= 70 for line in screen)
    assert screen[0].startswith("rxspike demo | test | step 1/5")
    cars = [c for line in hill_lines(screen) for c, ch in enumerate(line) if ch == CAR]
    assert cars == [expected_column(0.5, 70)]
    assert "messages per edge (top 2 of 2, 13 in all)" in screen
    check_raster(raster_rows(screen, "ens_x"))
    short = Console(file=io.StringIO(), width=70, height=24, record=True)
    short.print(live_layout(frame(0.5, spikes=spikes), width=70, height=24))
    assert len(short.export_text().splitlines()) == 24  # the raster shrinks to fit


def test_render_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="width"):
        render_text(frame(0.0), width=10)
    with pytest.raises(ValueError, match="position"):
        render_text(frame(float("nan")))


def test_non_terminal_prints_one_line_per_step_and_writes_trace(tmp_path: Path) -> None:
    path = tmp_path / "demo.jsonl"
    out = io.StringIO()
    result = run_demo(3, "naive", path, out, on_step=hook_namespace()["hook"])
    header, *lines = out.getvalue().splitlines()
    assert header == (
        "rxspike demo: naive, 3 steps; u = 100, full throttle; F = 0.04 tanh(u), the engine force"
    )
    assert len(lines) == 3 and "\x1b" not in out.getvalue()
    expected = naive_positions(3)
    for k, (line, x) in enumerate(zip(lines, expected, strict=True), start=1):
        assert line.startswith(f"step {k}/3 ")
        assert float(re.search(r"x=(\S+)", line).group(1)) == pytest.approx(x, abs=1e-4)
    np.testing.assert_allclose(result.series["positions"], expected, rtol=1e-12)
    summary = summarize(path)
    assert summary.messages_per_edge == {"x_1": 1, "x_2": 2, "x_3": 3}
    assert summary.spikes_per_population == {"ens_x": 30}
    messages, _ = read_trace(path)
    assert [e.step for e in messages] == [1, 2, 2, 3, 3, 3]  # stamped by the run loop


@pytest.mark.slow
def test_the_header_says_what_the_agents_control_numbers_are() -> None:
    """The agent's action is the posterior mean of its next control, under the control prior
    it was built with (here 1e10 instead of the paper's 1e12): the header says so, and the
    printed u is the executed action."""
    agent = mountain_car_agent("reference", horizon=4, control_variance=1e10)
    out = io.StringIO()
    result = run_demo(2, agent, stream=out, live=False)
    header, *lines = out.getvalue().splitlines()
    assert header.startswith("rxspike demo: reference, 2 steps; u = posterior mean of the next "
                             "control, prior N(0, 1e+10)")
    assert "only its sign matters" in header
    printed = [float(re.search(r" u=(\S+)", line).group(1)) for line in lines]
    np.testing.assert_allclose(printed, np.asarray(result.actions)[:, 0], rtol=1e-3)
    assert agent.control_prior.cov[0, 0] == 1e10


def run_in_pty(code: str, pty, rows: int = 50, cols: int = 90) -> str:
    """Run ``python -c code`` with a pseudo-terminal of ``rows`` x ``cols`` as its stdout and
    return everything it wrote to the terminal."""
    import fcntl
    import struct
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", rows, cols, 0, 0))
    proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.DEVNULL,
                            stdout=slave, stderr=subprocess.PIPE)
    os.close(slave)
    chunks = []
    try:
        while True:
            ready, _, _ = select.select([master], [], [], 120)
            if not ready:
                break
            try:
                data = os.read(master, 65536)
            except OSError:  # EIO: the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
    finally:
        os.close(master)
        stderr = proc.communicate(timeout=120)[1]
    assert proc.returncode == 0, stderr.decode()
    return b"".join(chunks).decode()


@pytest.mark.slow
def test_demo_under_a_pseudo_terminal_shows_car_and_raster(tmp_path: Path) -> None:
    pty = pytest.importorskip("pty")
    trace = tmp_path / "demo.json"
    code = HOOK + (
        "from rxspike.mountain_car.demo import run_demo\n"
        f"run_demo(3, 'naive', {str(trace)!r}, on_step=hook)\n"
    )
    raw = run_in_pty(code, pty)
    drawn = re.findall(r"rxspike demo \| naive \| step (\d)/3", raw)
    assert sorted(set(drawn)) == ["1", "2", "3"]  # one redraw per step (rich adds a last one)
    screen = last_frame(raw)
    assert screen[0].startswith("rxspike demo | naive | step 3/3")
    assert all(len(line) <= 90 for line in screen) and len(screen) <= 50
    cars = [c for line in hill_lines(screen) for c, ch in enumerate(line) if ch == CAR]
    assert cars == [expected_column(naive_positions(3)[-1], 90)]
    check_raster(raster_rows(screen, "ens_x"))
    assert "x_3" in "\n".join(screen)
    assert summarize(trace).spikes_per_population == {"ens_x": 30}


def test_subcommands(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from rxspike.cli import build_parser
    from rxspike.errors import CommandError

    parser = build_parser()
    path = tmp_path / "t.json"
    args = parser.parse_args(["demo", "--steps", "2", "--controller", "naive",
                              "--trace", str(path)])
    assert args._run(args) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("rxspike demo: naive, 2 steps; u = 100")
    assert [line.split()[:2] for line in out[1:3]] == [["step", "1/2"], ["step", "2/2"]]
    assert out[3] == f"trace written to {path}"
    args = parser.parse_args(["trace", "summarize", str(path)])
    assert args._run(args) == 0
    assert capsys.readouterr().out.startswith("0 messages on 0 edges, 0 spikes")
    for bad_args in (["--steps", "0"], ["--delay", "-1"], ["--trace", str(tmp_path / "x.txt")]):
        with pytest.raises(SystemExit):
            parser.parse_args(["demo", "--controller", "naive", *bad_args])
        assert bad_args[0] in capsys.readouterr().err
    with pytest.raises(CommandError, match="--horizon"):
        bad = parser.parse_args(["demo", "--horizon", "3", "--controller", "naive"])
        bad._run(bad)
    with pytest.raises(CommandError, match="missing"):
        bad = parser.parse_args(["trace", "summarize", str(tmp_path / "missing.json")])
        bad._run(bad)


@pytest.mark.slow
def test_spiking_agent_demo_under_a_pseudo_terminal(tmp_path: Path) -> None:
    """The real thing: the spiking agent drives the car; the raster shows its populations."""
    pty = pytest.importorskip("pty")
    code = "from rxspike.mountain_car.demo import run_demo\nrun_demo(3, 'spiking', seed=0)\n"
    raw = run_in_pty(code, pty, rows=60, cols=100)
    drawn = re.findall(r"rxspike demo \| spiking \| step (\d)/3", raw)
    assert sorted(set(drawn)) == ["1", "2", "3"]
    screen = last_frame(raw)
    assert screen[0].startswith("rxspike demo | spiking | step 3/3")
    cars = [c for line in hill_lines(screen) for c, ch in enumerate(line) if ch == CAR]
    assert len(cars) == 1
    text = "\n".join(screen)
    populations = [p for p in ("gravity[0]", "gravity[1]", "friction[0]", "engine[0]")
                   if f"{p}:" in text]
    assert populations, "no population raster on screen"
    rows = raster_rows(screen, populations[0])
    assert rows and any("|" in row for row in rows.values())


@pytest.mark.slow
def test_spiking_demo_without_terminal_writes_chrome_trace(tmp_path: Path) -> None:
    """`rxspike demo --steps 3 --trace out.json` with stdout redirected (the issue's check)."""
    trace = tmp_path / "out.json"
    proc = subprocess.run(
        [sys.executable, "-m", "rxspike.cli", "demo", "--steps", "3", "--trace", str(trace)],
        capture_output=True, text=True, timeout=300, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert [line.split()[1] for line in lines if line.startswith("step")] == \
        ["1/3", "2/3", "3/3"]
    doc = json.loads(trace.read_text())
    events = doc["traceEvents"]
    assert all({"name", "ph", "ts", "pid", "tid"} <= set(e) for e in events)
    cats = {e.get("cat") for e in events if e["ph"] != "M"}
    assert {"message", "spike"} <= cats
    summary = summarize(trace)
    assert summary.spikes_per_population and sum(summary.spikes_per_population.values()) > 100
    assert summary.messages_per_edge["u1"] >= 3  # the first control's messages, every step


def test_live_raster_keeps_one_input_point_per_population() -> None:
    view = LiveSink()
    with Tracer(view) as tracer:
        tracer.next_evaluation()
        tracer.spikes("pop", [0, 1], [0.01, 0.02], batch=3)
        tracer.spikes("pop", [2], [0.03], batch=1)   # a lower batch index replaces batch 3
        tracer.spikes("pop", [3], [0.04], batch=1)   # same point: accumulated
        tracer.spikes("other", [5], [0.05], batch=6)
        neurons, times = view.latest()["pop"]
        assert neurons.tolist() == [2, 3] and times.tolist() == [0.03, 0.04]
        assert view.latest()["other"][0].tolist() == [5]
        tracer.next_evaluation()
        tracer.spikes("pop", [9], [0.001], batch=4)   # a new evaluation starts afresh
        assert view.latest()["pop"][0].tolist() == [9]
        assert "other" not in view.latest()
