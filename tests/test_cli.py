"""Tests of the ``rxspike`` command line and the episode runner behind it."""

from __future__ import annotations

import io
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from rxspike import __version__
from rxspike.agent import EpisodeHook, EpisodeResult, run_episode
from rxspike.cli import COMPILING_NOTICE, main
from rxspike.mountain_car import ENV_ID, register_envs
from rxspike.mountain_car.experiment import (
    MountainCarRecord,
    NaiveController,
    make_controller,
    summary,
)

ROOT = Path(__file__).resolve().parents[1]

# the record's keys, as the runner's and the Mountain Car hook's docstrings state them
GENERIC_KEYS = set(
    "controller horizon steps initial_observation actions observations rewards free_energy "
    "faults total_reward "
    "terminated truncated wall_s".split()
)
KEYS = GENERIC_KEYS | set(
    "goal settings positions velocities forces first_step_at min_position max_position "
    "final_position arrival_step steps_near_goal transition clipped".split()
)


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
    assert record["actions"] == [[100.0]] * steps
    assert record["steps"] == steps and record["truncated"] and not record["terminated"]
    assert record["final_position"] == record["positions"][-1]
    assert record["settings"]["controller"] == "naive"
    np.testing.assert_allclose(record["rewards"], -((xs - 0.5) ** 2), rtol=1e-12)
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
        "--json-out",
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
    args = ["mountain-car", "--controller", "naive", "--steps", "30"]
    assert main([*args, "--json-out", str(out)]) == 0
    check_record(json.loads(out.read_text()), 30)
    text = capsys.readouterr().out
    assert "naive" in text and "never" in text
    xs = physics_rollout(100.0, 30)[0]
    assert f"{xs.max():.3f}" in text and f"final x {xs[-1]:.3f}" in text
    assert main([*args, "--json"]) == 0  # stdout: the JSON only; the summary goes to stderr
    captured = capsys.readouterr()
    check_record(json.loads(captured.out), 30)
    assert "final x" in captured.err


def test_summary_counts_steps_near_the_goal_after_arrival() -> None:
    result = EpisodeResult(controller="test")
    hook = MountainCarRecord(goal=0.5)
    hook.begin(result, np.zeros(2), {})
    xs = [-0.5, 0.3, 0.46, 0.56, 0.52, 0.60, 0.49]  # arrives at step 3; near at 3, 5, 7
    for x in xs:
        result.actions.append([0.0])
        hook.step(result, np.zeros(1), np.zeros(2), 0.0, {"state": [x, 0.0], "engine_force": 0})
    hook.end(result)
    assert result.fields["arrival_step"] == 3 and result.fields["steps_near_goal"] == 3
    assert result.fields["final_position"] == 0.49
    assert "3 of the 5 steps from arrival (step 3)" in summary(result)


@pytest.mark.slow
def test_mountain_car_spiking_uses_the_network_form(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "spiking.json"
    # 25 steps hold both thresholds (22 / 24 at the latest); the default is 100
    args = ["mountain-car", "--controller", "spiking", "--steps", "25", "--json-out", str(out)]
    assert main(args) == 0
    record = json.loads(out.read_text())
    assert record["transition"] == {"kind": "spiking", "form": "network", "seed": 0}
    assert record["first_step_at"]["0.4"] <= 22 and record["first_step_at"]["0.5"] <= 24
    assert record["clipped"]["engine[0]"] > 0  # control sigma points beyond [-3, 3]
    text = capsys.readouterr().out
    assert "transition spiking, network form, seed 0" in text
    assert "clipped inputs" in text and "engine[0]" in text


@pytest.mark.slow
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
            "--json-out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""  # not a TTY: no progress bar
    record = json.loads(out.read_text())
    check_record(record, 30)  # naive ignores the noisy observations
    assert record["settings"] == {
        "controller": "naive", "action_rule": None, "seed": 1, "obs_noise": 1e-4
    }
    assert "controller naive" in proc.stdout


@pytest.mark.slow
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
    for args, flag in (
        (["--steps", "-1"], "--steps"),
        (["--steps", "0"], "--steps"),
        (["--obs-noise", "-1"], "--obs-noise"),
        (["--json-out", "/nonexistent/dir/out.json"], "--json-out"),
        (["--plot", "/nonexistent/dir/out.png"], "--plot"),
    ):
        with pytest.raises(SystemExit) as exc:
            main(["mountain-car", "--controller", "naive", *args])
        assert exc.value.code == 2
        assert f"argument {flag}" in capsys.readouterr().err
    for flag, value in (("--horizon", "5"), ("--action-rule", "force")):
        assert main(["mountain-car", "--controller", "naive", flag, value]) == 2
        assert f"{flag} applies to the spiking and reference controllers" in (
            capsys.readouterr().err
        )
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

    def observe(self, observation: np.ndarray) -> None:
        self.calls.append(("observe", observation.copy()))


class _Counter(EpisodeHook):
    """An application hook: one per-step series and one summary field."""

    def __init__(self) -> None:
        self.calls: list[str] = []

    def begin(self, result, observation, info) -> None:
        self.calls.append("begin")

    def step(self, result, action, observation, reward, info) -> None:
        self.calls.append("step")
        result.record("double_u", 2 * float(action[0]))

    def end(self, result) -> None:
        self.calls.append("end")
        result.fields["counted"] = self.calls.count("step")


def test_run_episode_protocol_order_hooks_and_first_steps() -> None:
    register_envs()
    controls = [-100.0] * 10 + [100.0] * 30  # swing left, then full throttle right
    rec, counter = _Recorder(controls), _Counter()
    result = run_episode(
        gym.make(ENV_ID, max_episode_steps=40),
        rec,
        40,
        hooks=(MountainCarRecord(0.5), counter),
        progress=False,
    )
    kinds = [c[0] for c in rec.calls]
    assert kinds == ["reset"] + ["act", "observe"] * 40
    np.testing.assert_array_equal(rec.calls[0][1], [-0.5, 0.0])
    assert result.actions == [[u] for u in controls]
    assert counter.calls == ["begin"] + ["step"] * 40 + ["end"]
    assert result.series["double_u"] == [2 * u for u in controls]
    assert result.fields["counted"] == 40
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
    np.testing.assert_allclose(result.series["positions"], xs, atol=1e-12)
    np.testing.assert_allclose(rec.calls[-1][1], [xs[-1], v], atol=1e-12)
    np.testing.assert_allclose(result.observations[-1], [xs[-1], v], atol=1e-12)
    xs = np.array(xs)
    for threshold in ("0.4", "0.5"):
        hits = np.flatnonzero(xs >= float(threshold))
        expected = int(hits[0]) + 1 if hits.size else None
        assert result.fields["first_step_at"][threshold] == expected
    assert result.fields["first_step_at"]["0.4"] is not None  # this open-loop swing reaches 0.4
    assert result.horizon == 7 and result.controller == "recorder"
    # transition and clipped come from run_mountain_car, not from the record hook alone
    assert set(json.loads(result.to_json())) == (KEYS - {"transition", "clipped"}) | {
        "double_u",
        "counted",
    }


def test_run_episode_stops_at_truncation() -> None:
    register_envs()
    result = run_episode(gym.make(ENV_ID, max_episode_steps=12), NaiveController(), 50)
    assert result.steps == 12 and result.truncated


def test_run_episode_drives_any_gymnasium_env() -> None:
    """A gymnasium env rxspike knows nothing about, with a discrete action space."""
    env = gym.make("CartPole-v1")
    result = run_episode(env, _Recorder([1, 0] * 300), 300, progress=False, seed=3)
    assert 1 <= result.steps < 300 and result.terminated  # alternating pushes: it falls
    assert result.total_reward == result.steps  # CartPole: reward 1 per step
    assert set(result.to_dict()) == GENERIC_KEYS


def test_run_episode_names_a_bad_action() -> None:
    register_envs()
    env = gym.make(ENV_ID)
    with pytest.raises(ValueError, match="step 2"):
        run_episode(env, _Recorder([0.0, float("nan")]), 5)
    with pytest.raises(ValueError, match="shape"):
        run_episode(env, _Recorder([[0.0, 1.0]]), 5)


def test_extra_entries_may_not_shadow_generic_keys() -> None:
    result = EpisodeResult(controller="x")
    result.fields["steps"] = 3
    with pytest.raises(ValueError, match="steps"):
        result.to_dict()


def test_progress_bar_draws_with_rich(monkeypatch: pytest.MonkeyPatch) -> None:
    stream = io.StringIO()
    monkeypatch.setattr(sys, "stderr", stream)
    register_envs()
    run_episode(gym.make(ENV_ID), NaiveController(), 4, progress=True)
    assert "4/4" in stream.getvalue()
    stream.truncate(0)
    run_episode(gym.make(ENV_ID), NaiveController(), 4)  # not a terminal: no bar
    assert stream.getvalue() == ""


@pytest.mark.slow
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


def _start(*args: str, **options) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "rxspike", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **options,
    )


def _read_until(proc: subprocess.Popen, prefix: str) -> str:
    """The first line of the process's stdout that starts with ``prefix`` (the lines before it,
    such as the demo's header, are skipped); fails if stdout ends first."""
    for line in proc.stdout:
        if line.startswith(prefix):
            return line
    raise AssertionError(f"no line starting with {prefix!r}: {proc.communicate(timeout=60)}")


def _stderr_lines(err: str) -> list[str]:
    """The non-blank lines of stderr, without the one-time numba notice (a cold cache)."""
    return [line for line in err.splitlines() if line.strip() and line != COMPILING_NOTICE]


@pytest.mark.slow
@pytest.mark.parametrize(
    "args",
    [
        ("demo", "--controller", "spiking", "--steps", "100"),  # Ctrl-C inside numba code
        ("mountain-car", "--controller", "reference", "--steps", "100000", "--no-progress"),
    ],
)
def test_ctrl_c_ends_a_command_with_one_line_and_130(args) -> None:
    import signal
    import time

    proc = _start(*args)
    if args[0] == "demo":
        _read_until(proc, "step 1/100")  # the episode is running
    else:
        time.sleep(2.5)  # loading or running (100000 steps take minutes): either way one line
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert _stderr_lines(err) == [f"rxspike {args[0]}: interrupted"]


@pytest.mark.slow
def test_a_closed_pipe_ends_quietly() -> None:
    proc = _start("demo", "--controller", "naive", "--steps", "100000")
    _read_until(proc, "step 1/")
    proc.stdout.close()  # as `| head -1` does
    err = proc.stderr.read()
    proc.wait(timeout=60)
    assert err == "" and proc.returncode == 141


def test_an_empty_trace_file_gets_a_clear_message(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for name in ("empty.json", "empty.jsonl"):
        (tmp_path / name).write_text("\n")
        assert main(["trace", "summarize", str(tmp_path / name)]) == 2
        err = capsys.readouterr().err
        assert "the trace file is empty" in err and name in err


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_a_swallowed_ctrl_c_is_raised_again() -> None:
    """A KeyboardInterrupt raised inside a finaliser is dropped by Python; the command line
    raises it again, so Ctrl-C always ends the command."""
    import os
    import signal
    import time

    from rxspike import cli

    class Finaliser:
        def __del__(self) -> None:
            os.kill(os.getpid(), signal.SIGINT)  # the handler runs here: the interrupt is lost
            for _ in range(10000):
                pass

    restore = cli._insist_on_interrupts()
    try:
        with pytest.raises(KeyboardInterrupt):
            Finaliser()  # dropped at once: __del__ swallows the first KeyboardInterrupt
            time.sleep(3)  # the timer raises it again within 0.5 s
    finally:
        restore()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


# -- rough edges: parser errors, output paths, wrong files, conflicting options, progress --


@pytest.mark.parametrize(
    ("argv", "prog"),
    [
        (["--bogus"], "rxspike"),
        (["mountain-car", "--steps", "x"], "rxspike mountain-car"),
        (["mountain-car", "--controller", "magic"], "rxspike mountain-car"),
        (["sweep", "--out"], "rxspike sweep"),
        (["learn"], "rxspike learn"),
        (["trace", "plot", "run.json"], "rxspike trace plot"),
        (["nir", "export"], "rxspike nir export"),
    ],
)
def test_parser_errors_are_one_line_with_where_to_read_more(
    argv, prog, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"{prog}: error: ") and line.endswith(f"(see `{prog} --help`)")
    assert "usage:" not in line


@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        (["mountain-car", "--json-out", "/sys/run.json"], "--json-out"),
        (["mountain-car", "--json-out", "/proc/run.json"], "--json-out"),
        (["mountain-car", "--json-out", "{long}.json"], "--json-out"),
        (["mountain-car", "--json-out", "{long}/run.json"], "--json-out"),
        (["mountain-car", "--json-out", "missing/run.json"], "--json-out"),
        (["mountain-car", "--json-out", "{tmp}"], "--json-out"),  # a directory
        (["mountain-car", "--plot", "/sys/p.png"], "--plot"),
        (["demo", "--trace", "/proc/t.jsonl"], "--trace"),
        (["demo", "--json-out", "{long}.json"], "--json-out"),
        (["trace", "plot", "run.json", "--out", "/sys/p.png"], "--out"),
        (["learn", "--env", "E", "--out", "m.npz", "--json-out", "/proc/x"], "--json-out"),
        (["learn", "--env", "E", "--out", "{long}.npz"], "--out"),
        (["learn", "--env", "E", "--out", "m.npz", "--coverage-plot", "/sys/c.png"],
         "--coverage-plot"),
        (["sweep", "--set", "steps=1", "--out", "/proc/sweep"], "--out"),
        (["sweep", "--set", "steps=1", "--out", "{tmp}/new/{long}"], "--out"),
        (["sweep", "--set", "steps=1", "--out", "{tmp}/file.txt/sub"], "--out"),
        (["sweep", "--report", "{tmp}", "--plot", "/sys/r.png"], "--plot"),
        (["nir", "export", "/sys/g.nir"], "OUT.nir"),
        (["nir", "export", "g.nir", "--save", "{long}.npz"], "--save"),
    ],
)
def test_every_output_path_is_checked_before_the_work(
    argv, flag, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Kernel file systems, names longer than the file system allows, directories and
    folders under a file are refused by the parser: nothing runs, nothing is written."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "file.txt").write_text("a file")
    long = "n" * (os.pathconf(tmp_path, "PC_NAME_MAX") + 1)  # one byte too many
    argv = [a.replace("{long}", long).replace("{tmp}", str(tmp_path)) for a in argv]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert f"argument {flag}: cannot write" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt"]  # nothing written


def test_a_name_near_the_length_limit_is_written(tmp_path: Path) -> None:
    """The temporary file of an atomic write has a name within the limit too."""
    limit = os.pathconf(tmp_path, "PC_NAME_MAX")
    path = str(tmp_path / ("n" * (limit - 5) + ".json"))  # exactly the limit
    assert main(["mountain-car", "--controller", "naive", "--steps", "2", "--json-out", path]) == 0
    assert json.loads(Path(path).read_text())["steps"] == 2
    assert [p.name for p in tmp_path.iterdir()] == [Path(path).name]


@pytest.mark.parametrize(
    ("content", "kind"),
    [
        (b"hello\n", "a text file"),
        (b"", "empty"),
        (b'{"steps": 3}\n', "a JSON (text) file"),
        (bytes(range(256)), "binary data of another kind"),
        (b"\x80\x04\x95\x05\x00\x00\x00", "a Python pickle (rxspike never loads pickles)"),
        (b"\x93NUMPY\x01\x00v\x00", "a single .npy array, not an .npz archive"),
    ],
)
def test_a_wrong_file_is_named_with_what_it_is_and_what_was_expected(
    content: bytes, kind: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for name in ("model.npz", "graph.nir", "model.txt"):
        path = tmp_path / name
        path.write_bytes(content)
        assert main(["mountain-car", "--transition", str(path), "--steps", "1"]) == 2
        (line,) = capsys.readouterr().err.splitlines()
        assert line == (
            f"rxspike mountain-car: error: --transition: {path}: not an rxspike spiking-function "
            f"file (.npz) or NIR graph (.nir): it is {kind}"
        )
    assert main(["nir", "export", str(tmp_path / "g.nir"), "--model", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"{path}: not an rxspike spiking function file (.npz): it is {kind}" in err
    assert "pickle" not in err or "never loads pickles" in err  # never numpy's advice
    assert "allow_pickle" not in err
    pytest.importorskip("nir")
    assert main(["nir", "info", str(path)]) == 2
    assert f"{path}: not a NIR graph (.nir, an HDF5 file): it is {kind}" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["mountain-car", "--transition", "m.npz", "--controller", "reference"],
         ["--transition", "--controller reference"]),
        (["mountain-car", "--transition", "m.npz", "--controller", "naive"],
         ["--transition", "--controller naive"]),
        (["mountain-car", "--controller", "naive", "--errors", "fallback"], ["--errors"]),
        (["demo", "--trace-spikes", "all", "--steps", "1"], ["--trace-spikes", "--trace"]),
        (["demo", "--port", "8000", "--steps", "1"], ["--port", "--web"]),
        (["learn", "--env", ENV_ID, "--out", "m.npz", "--neurons", "200"],
         ["--neurons", "--unstructured"]),
        (["learn", "--env", ENV_ID, "--out", "m.npz", "--data-out", "m.npz"],
         ["--data-out", "--out"]),
        (["sweep", "--report", "r", "--set", "seed=0:2"], ["--set", "--report"]),
        (["sweep", "--report", "r", "--serial"], ["--serial", "--report"]),
        (["sweep", "--set", "steps=1", "--out", "o", "--plot", "p.png"], ["--plot", "--report"]),
        (["energy", "episode.json", "--steps", "3"], ["--steps"]),
        (["nir", "export", "g.nir", "--zero-tau-ref"], ["--zero-tau-ref", "--model"]),
        (["nir", "export", "g.nir", "--model", "m.npz", "--seed", "3"], ["--seed", "--model"]),
    ],
)
def test_conflicting_options_are_an_error(
    argv, words, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Checked before any file is read or any work is done (the files named do not exist)."""
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"rxspike {argv[0]}: error: ")
    assert all(word in line for word in words), line
    assert list(tmp_path.iterdir()) == []


def test_episodes_print_progress_lines_without_a_terminal(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from rxspike import _progress

    monkeypatch.setattr(_progress, "INTERVAL", 0.0)  # a line at every step
    assert main(["mountain-car", "--controller", "naive", "--steps", "4"]) == 0
    lines = capsys.readouterr().err.splitlines()
    assert [line.split(" (")[0] for line in lines] == [f"naive: step {k}/4" for k in range(1, 5)]
    assert all(re.fullmatch(r"naive: step \d/4 \(\d+ s\)", line) for line in lines)
    assert main(["mountain-car", "--controller", "naive", "--steps", "4", "--no-progress"]) == 0
    assert capsys.readouterr().err == ""


def test_progress_lines_come_every_interval(capsys: pytest.CaptureFixture[str]) -> None:
    from rxspike._progress import Lines

    lines = Lines("work", interval=0.2)
    lines.update("1/3")  # too soon after the start
    time.sleep(0.25)
    lines.update("2/3")
    lines.update("3/3")  # too soon after the last line
    assert capsys.readouterr().err == "work: 2/3 (0 s)\n"


@pytest.mark.slow
def test_learn_neurons_are_per_population_and_the_summary_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from rxspike.spiking import load_spiking_function

    model, summary = tmp_path / "m.npz", tmp_path / "s.json"
    argv = ["learn", "--env", ENV_ID, "--transitions", "200", "--unstructured", "--neurons", "30"]
    assert main([*argv, "--out", str(model), "--json-out", str(summary)]) == 0
    captured = capsys.readouterr()
    sf = load_spiking_function(model)
    sizes = [p.ensemble.n_neurons for pieces in sf.pieces for p in pieces]
    assert sizes == [30, 30]  # one population per state component (x, v)
    record = json.loads(summary.read_text())
    assert record["populations"] == {"d0[0]": 30, "d1[0]": 30, "output": sf.output.n_neurons}
    assert record["neurons"] == 60 + sf.output.n_neurons
    assert f"2 populations of 30 neurons + output {sf.output.n_neurons}" in captured.out
    phases = [line.split(" (")[0] for line in captured.err.splitlines()]
    assert phases == [f"learn: recording 200 transitions of {ENV_ID}",
                      "learn: fitting the unstructured network-form transition"]


@pytest.mark.slow
def test_learn_leaves_no_output_behind_when_one_fails(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import rxspike.learning

    def broken(*args, **kwargs):
        raise ImportError("plotting needs matplotlib")

    monkeypatch.setattr(rxspike.learning, "plot_coverage", broken)
    argv = ["learn", "--env", ENV_ID, "--transitions", "200", "--unstructured", "--neurons", "20"]
    argv += ["--out", str(tmp_path / "m.npz"), "--data-out", str(tmp_path / "d.npz")]
    assert main([*argv, "--coverage-plot", str(tmp_path / "c.png")]) == 2
    assert "matplotlib" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []  # the model and the data written first are gone


@pytest.mark.slow
def test_a_cold_numba_cache_is_announced_once(tmp_path: Path) -> None:
    """numba's compile event comes before a kernel is compiled from source, not when it is
    loaded from the disk cache (here next to the module, in a fresh folder)."""
    (tmp_path / "kernels.py").write_text(
        "from rxspike._jit import jit\n\n@jit\ndef twice(x):\n    return 2.0 * x\n\n"
        "@jit\ndef thrice(x):\n    return 3.0 * x\n"
    )
    script = (
        "import sys\nfrom rxspike._jit import announce_compilation\n"
        "announce_compilation(lambda: print('compiling', file=sys.stderr))\n"
        "import kernels\nprint(kernels.twice(2.0), kernels.thrice(2.0))\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(ROOT)])}
    env.pop("NUMBA_CACHE_DIR", None)
    runs = [
        subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                       env=env, cwd=tmp_path, timeout=300, check=True)
        for _ in range(2)
    ]
    assert [r.stdout for r in runs] == ["4.0 6.0\n"] * 2
    assert runs[0].stderr == "compiling\n"  # two kernels compiled, one notice
    assert runs[1].stderr == ""  # both loaded from the cache
