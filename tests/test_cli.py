"""Tests of the ``rxspike`` command line and the episode runner behind it."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from rxspike import __version__
from rxspike.cli import main
from rxspike.mountain_car import ENV_ID, register_envs
from rxspike.mountain_car.experiment import (
    EpisodeResult,
    NaiveController,
    _ProgressBar,
    make_controller,
    run_episode,
)

KEYS = {
    "controller",
    "horizon",
    "goal",
    "positions",
    "velocities",
    "forces",
    "actions",
    "first_step_at",
    "min_position",
    "max_position",
    "wall_s",
    "transition",
    "clipped",
}


def physics_rollout(u: float, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The paper's equations from (-0.5, 0), written out independently of rxspike (oracle)."""
    x, v, xs, vs = -0.5, 0.0, [], []
    for _ in range(steps):
        if x < 0:
            fg = -0.05 * (2 * x + 1)
        else:
            fg = -0.05 * ((1 + 5 * x**2) ** -0.5 + x**2 * (1 + 5 * x**2) ** -1.5 + x**4 / 16)
        v = v + fg - 0.1 * v + 0.04 * np.tanh(u)
        x = x + v
        xs.append(x)
        vs.append(v)
    return np.array(xs), np.array(vs)


def check_record(record: dict, steps: int) -> None:
    assert set(record) == KEYS
    assert record["controller"] == "naive"
    assert record["horizon"] is None
    assert record["goal"] == 0.5
    for key in ("positions", "velocities", "forces", "actions"):
        assert len(record[key]) == steps
    xs, vs = physics_rollout(100.0, steps)
    np.testing.assert_allclose(record["positions"], xs, rtol=0, atol=1e-12)
    np.testing.assert_allclose(record["velocities"], vs, rtol=0, atol=1e-12)
    np.testing.assert_allclose(record["forces"], 0.04 * np.tanh(100.0))
    assert record["actions"] == [100.0] * steps
    assert record["first_step_at"] == {"0.4": None, "0.5": None}
    assert record["min_position"] == min(record["positions"])
    assert record["max_position"] == max(record["positions"])
    assert record["max_position"] == pytest.approx(xs.max(), abs=1e-12)
    assert record["wall_s"] >= 0.0
    assert record["transition"] is None and record["clipped"] == {}


def test_help_and_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    assert "mountain-car" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:
        main(["mountain-car", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for option in (
        "--controller",
        "--horizon",
        "--goal",
        "--steps",
        "--seed",
        "--obs-noise",
        "--action-rule",
        "--json",
        "--plot",
    ):
        assert option in out
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert __version__ in capsys.readouterr().out


def test_no_command_prints_help_and_fails(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    assert "mountain-car" in capsys.readouterr().err


def test_mountain_car_naive_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out.json"
    assert main(["mountain-car", "--controller", "naive", "--steps", "30", "--json", str(out)]) == 0
    check_record(json.loads(out.read_text()), 30)
    summary = capsys.readouterr().out
    assert "naive" in summary and "never" in summary
    assert f"{max(physics_rollout(100.0, 30)[0]):.3f}" in summary


def test_mountain_car_spiking_uses_the_network_form(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "spiking.json"
    # 25 steps hold both thresholds (22 / 24 at the latest); the default is 100
    args = ["mountain-car", "--controller", "spiking", "--steps", "25", "--json", str(out)]
    assert main(args) == 0
    record = json.loads(out.read_text())
    assert record["transition"] == {"kind": "spiking", "form": "network", "seed": 0}
    assert record["first_step_at"]["0.4"] <= 22 and record["first_step_at"]["0.5"] <= 24
    assert record["clipped"]["engine[0]"] > 0  # control sigma points beyond [-3, 3]
    summary = capsys.readouterr().out
    assert "transition spiking, network form, seed 0" in summary
    assert "clipped inputs" in summary and "engine[0]" in summary


def test_mountain_car_subprocess(tmp_path: Path) -> None:
    out = tmp_path / "sub.json"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "rxspike.cli",
            "mountain-car",
            "--controller",
            "naive",
            "--steps",
            "30",
            "--seed",
            "1",
            "--obs-noise",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""  # not a TTY: no progress bar
    check_record(json.loads(out.read_text()), 30)  # naive ignores the noisy observations
    assert "controller naive" in proc.stdout


def test_mountain_car_plot(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    png = tmp_path / "run.png"
    assert main(["mountain-car", "--controller", "naive", "--steps", "20", "--plot", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_without_matplotlib_is_a_clear_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)
    png = tmp_path / "run.png"
    assert main(["mountain-car", "--controller", "naive", "--steps", "5", "--plot", str(png)]) == 2
    assert "matplotlib" in capsys.readouterr().err
    assert not png.exists()


def test_active_inference_controllers_come_from_the_agent() -> None:
    controller = make_controller("reference", horizon=7, goal=0.45)
    assert controller.name == "reference" and controller.horizon == 7
    assert controller.goal.mean.tolist() == [0.45, 0.0]


def test_bad_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["mountain-car", "--controller", "magic"])
    assert exc.value.code == 2
    assert main(["mountain-car", "--controller", "naive", "--steps", "-1"]) == 2
    assert "--steps" in capsys.readouterr().err
    assert main(["mountain-car", "--controller", "naive", "--obs-noise", "-1"]) == 2
    assert "obs_noise" in capsys.readouterr().err
    with pytest.raises(ValueError, match="horizon"):
        make_controller("naive", horizon=0)
    with pytest.raises(ValueError, match="action_rule"):
        make_controller("naive", action_rule="median")
    with pytest.raises(ValueError, match="unknown controller"):
        make_controller("magic")


class _Recorder:
    """A controller that records the protocol calls and replays a fixed control sequence."""

    name = "recorder"
    horizon = 7

    def __init__(self, controls: list[float]) -> None:
        self.controls = list(controls)
        self.calls: list[tuple] = []

    def reset(self, observation: np.ndarray) -> None:
        self.calls.append(("reset", observation.copy()))

    def act(self) -> float:
        self.calls.append(("act",))
        return self.controls[sum(c[0] == "act" for c in self.calls) - 1]

    def observe(self, action: float, observation: np.ndarray) -> None:
        self.calls.append(("observe", action, observation.copy()))


def test_run_episode_protocol_order_and_first_steps() -> None:
    register_envs()
    controls = [-100.0] * 10 + [100.0] * 30  # swing left, then full throttle right
    rec = _Recorder(controls)
    result = run_episode(gym.make(ENV_ID, max_episode_steps=40), rec, 40, progress=False)
    kinds = [c[0] for c in rec.calls]
    assert kinds == ["reset"] + ["act", "observe"] * 40
    np.testing.assert_array_equal(rec.calls[0][1], [-0.5, 0.0])
    assert [c[1] for c in rec.calls if c[0] == "observe"] == controls
    # oracle: replay the controls through the written-out physics
    x, v, xs = -0.5, 0.0, []
    for u in controls:
        fg = (
            -0.05 * (2 * x + 1)
            if x < 0
            else -0.05 * ((1 + 5 * x**2) ** -0.5 + x**2 * (1 + 5 * x**2) ** -1.5 + x**4 / 16)
        )
        v = v + fg - 0.1 * v + 0.04 * np.tanh(u)
        x = x + v
        xs.append(x)
    np.testing.assert_allclose(result.positions, xs, atol=1e-12)
    np.testing.assert_allclose(rec.calls[-1][2], [xs[-1], v], atol=1e-12)
    xs = np.array(xs)
    for threshold in ("0.4", "0.5"):
        hits = np.flatnonzero(xs >= float(threshold))
        expected = int(hits[0]) + 1 if hits.size else None
        assert result.first_step_at[threshold] == expected
    assert result.first_step_at["0.4"] is not None  # this open-loop swing does reach 0.4
    assert result.horizon == 7 and result.controller == "recorder"
    assert set(json.loads(result.to_json())) == KEYS


def test_run_episode_stops_at_truncation() -> None:
    register_envs()
    result = run_episode(gym.make(ENV_ID, max_episode_steps=12), NaiveController(), 50)
    assert result.steps == 12


def test_empty_episode_record() -> None:
    record = EpisodeResult(controller="naive", horizon=None, goal=0.5).to_dict()
    assert set(record) == KEYS
    assert record["min_position"] is None and record["first_step_at"] == {"0.4": None, "0.5": None}


def test_progress_bar_only_on_a_tty() -> None:
    class FakeTTY(io.StringIO):
        def isatty(self) -> bool:
            return True

    for stream, drawn in ((FakeTTY(), True), (io.StringIO(), False)):
        bar = _ProgressBar(4, None, stream)
        for k in range(1, 5):
            bar.update(k, 0.1 * k)
        bar.close()
        text = stream.getvalue()
        assert ("4/4" in text) is drawn
        assert (text == "") is not drawn
    forced = io.StringIO()
    bar = _ProgressBar(2, True, forced)
    bar.update(2, 0.0)
    assert "[" + "#" * 30 + "] 2/2" in forced.getvalue()


@pytest.mark.parametrize(
    "args",
    [
        ["demo", "--steps", "2", "--horizon", "0"],
        ["trace", "summarize", "/nonexistent/trace.json"],
        ["mountain-car", "--controller", "naive", "--seed", "-1"],
        ["mountain-car", "--controller", "naive", "--plot", "figure.xyz"],
    ],
)
def test_module_entry_point_reports_errors_in_one_line(args, tmp_path: Path) -> None:
    """`python -m rxspike` and `python -m rxspike.cli`: a clear message and exit status 2."""
    for module in ("rxspike", "rxspike.cli"):
        proc = subprocess.run(
            [sys.executable, "-m", module, *args], capture_output=True, text=True,
            cwd=tmp_path, timeout=120, check=False,
        )
        assert proc.returncode == 2, proc.stderr
        assert "Traceback" not in proc.stderr
        assert "error:" in proc.stderr.splitlines()[-1]
