"""Sweeps: grids, rows, resuming, reports, and real 2-worker Dask LocalClusters.

Episodes are short (a few steps of the reference controller) so that the whole file stays
quick; the cluster tests run real worker processes, and one of them kills a worker mid-task.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import re
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from rxspike.cli import main
from rxspike.errors import DamagedFileWarning
from rxspike.mountain_car import mountain_car_agent
from rxspike.mountain_car.experiment import run_mountain_car
from rxspike.mountain_car.sweep import APPLICATION
from rxspike.sweep import Application, Grid, parse_values, read_rows, row_key
from rxspike.sweep import episode_row as generic_episode_row
from rxspike.sweep import run_sweep as generic_run_sweep
from rxspike.sweep.execute import QUIET_CONFIG, local_cluster, restore_environ
from rxspike.sweep.report import plot_report, print_report, setting_stats, swept_parameters
from rxspike.sweep.results import ROWS_FILE, RowStore

distributed = pytest.importorskip("distributed")

FAST = {"controller": "reference", "steps": 6, "horizon": 5}
NO_HORIZON = {"controller": "reference", "steps": 6}


def episode_row(parameters):
    return generic_episode_row(APPLICATION, parameters)


def run_sweep(grid, folder, **options):
    return generic_run_sweep(grid, folder, application=APPLICATION, **options)


def _raw_lines(folder) -> list[dict]:
    return [json.loads(line) for line in (folder / ROWS_FILE).read_text().splitlines()]


# -- grids ------------------------------------------------------------------------------------


def test_grid_from_toml_is_the_product_in_file_order(tmp_path):
    path = tmp_path / "g.toml"
    path.write_text(
        "[grid]\n"
        'controller = ["reference", "naive"]\n'
        "seed = { start = 2, stop = 8, step = 3 }\n"
        "[fixed]\n"
        "steps = 7\n"
        "spiking_options = { n_neurons = 50 }\n"
    )
    grid = Grid.from_toml(path)
    episodes = grid.episodes()
    assert len(grid) == len(episodes) == 4
    assert [(e["controller"], e["seed"]) for e in episodes] == [
        ("reference", 2),
        ("reference", 5),
        ("naive", 2),
        ("naive", 5),
    ]
    assert all(e["steps"] == 7 and e["spiking_options"] == {"n_neurons": 50} for e in episodes)
    # the key is SHA-256 of canonical JSON, independent of the order of the dict
    e = episodes[1]
    canonical = json.dumps(dict(sorted(e.items())), separators=(",", ":"), sort_keys=True)
    assert (
        row_key(dict(reversed(list(e.items()))))
        == hashlib.sha256(canonical.encode()).hexdigest()[:16]
    )
    assert len({row_key(e) for e in episodes}) == 4


@pytest.mark.parametrize(
    ("axes", "fixed", "match"),
    [
        ({"horizonn": [1, 2]}, {}, "horizonn"),
        ({"seed": [1, 1]}, {}, "repeats"),
        ({"seed": []}, {}, "no values"),
        ({"seed": 3}, {}, "fixed"),
        ({"seed": [1, 2]}, {"seed": 3}, "both swept and fixed"),
        ({}, {"controller": "spiky"}, "controller"),
        ({"controller": ["reference", "spiky"]}, {}, "spiky"),
        ({"seed": {"start": 0, "stop": 2.5}}, {}, "integers"),
        ({"obs_noise": [0.0, float("nan")]}, {}, "'obs_noise'.*not plain JSON"),
    ],
)
def test_grid_rejects_bad_input_naming_the_parameter(axes, fixed, match):
    with pytest.raises(ValueError, match=match):
        Grid(axes, fixed).check(APPLICATION)


def test_parse_values_fixes_sweeps_and_ranges():
    assert parse_values("seed=0:4") == ("seed", [0, 1, 2, 3])
    assert parse_values("obs_noise=none,1e-4") == ("obs_noise", [None, 1e-4])
    assert parse_values("controller=reference") == ("controller", ["reference"])
    grid = Grid({"seed": [0, 1]}, {"steps": 3}).with_values(
        [parse_values("steps=4,5"), parse_values("seed=9")]
    )
    assert grid.axes == {"steps": [4, 5]} and grid.fixed == {"seed": 9}
    for bad in ("seed", "seed=", "seed=1:x", "seed=5:1"):
        with pytest.raises(ValueError, match="seed"):
            parse_values(bad)


# -- one episode ------------------------------------------------------------------------------


def test_episode_row_matches_a_direct_run_of_the_episode():
    params = {**FAST, "seed": 3, "obs_noise": 1e-4, "goal": -0.55}
    row = episode_row(params)
    agent = mountain_car_agent("reference", seed=3, horizon=5, goal=-0.55)
    direct = run_mountain_car(agent, 6, goal=-0.55, obs_noise=1e-4, seed=3)
    x = np.asarray(direct.series["positions"])
    assert row["status"] == "ok" and row["error"] is None
    assert row["actions_sha256"] == hashlib.sha256(np.asarray(direct.actions).tobytes()).hexdigest()
    assert row["steps_run"] == 6
    assert row["min_position"] == x.min() and row["max_position"] == x.max()
    assert row["final_position"] == x[-1]
    hits = np.flatnonzero(x >= -0.55)
    assert row["first_step_at_goal"] == (hits[0] + 1 if hits.size else None)
    assert row["steps_in_goal_band"] == np.count_nonzero(np.abs(x + 0.55) <= 0.05)
    assert row["evaluations"] == agent.evaluations > 0
    assert row["spikes"] == 0


def test_model_file_parameter_plans_with_the_saved_transition(tmp_path):
    """`transition = "m.npz"` loads the saved spiking function: the row equals a direct run of
    the agent built on that function, and its spikes are counted from the nodes' streams."""
    from rxspike.mountain_car import build_mountain_car
    from rxspike.spiking import save_spiking_function

    g = build_mountain_car(seed=1, form="direct")
    path = tmp_path / "g.npz"
    save_spiking_function(g, path)
    params = {"controller": "spiking", "steps": 2, "horizon": 3, "seed": 0}
    row = episode_row({**params, "transition": str(path)})
    assert row["status"] == "ok", row["error"]
    agent = mountain_car_agent("spiking", seed=0, horizon=3, transition=g)
    spikes = []
    for node in [*agent.planner.transitions, agent.filter.transition]:
        node.spikes.subscribe(lambda batch: spikes.append(len(batch)))
    direct = run_mountain_car(agent, 2, seed=0)
    assert row["actions_sha256"] == hashlib.sha256(np.asarray(direct.actions).tobytes()).hexdigest()
    assert row["spikes"] == sum(spikes) > 0
    assert episode_row({**params, "transition": str(tmp_path / "missing.npz")})["status"] == "error"


def test_episode_that_raises_is_an_error_row():
    row = episode_row({**FAST, "horizon": 0})
    assert row["status"] == "error"
    assert "horizon" in row["error"] and "Traceback" in row["traceback"]
    assert "'steps'" in episode_row({**FAST, "steps": 2.5})["error"]


# -- another application: the sweep layer knows no environment -------------------------------


class _Push:
    """A controller for any 1-D continuous task: the same action every step."""

    name = "push"

    def __init__(self, force: float) -> None:
        self.force = force

    def reset(self, observation) -> None:
        pass

    def act(self) -> np.ndarray:
        return np.array([self.force])

    def observe(self, observation) -> None:
        pass


def _pendulum_parameters():
    return ["force", "seed", "steps"]


def _pendulum_check(parameters):
    if not -2.0 <= parameters.get("force", 0.0) <= 2.0:
        raise ValueError("pendulum: parameter 'force' must be in [-2, 2]")


def _pendulum_run(parameters):
    import gymnasium as gym

    from rxspike.agent import run_episode
    from rxspike.sweep import actions_hash

    env = gym.make("Pendulum-v1")
    try:
        push = _Push(parameters.get("force", 0.0))
        steps = parameters.get("steps", 5)
        result = run_episode(env, push, steps, progress=False, seed=parameters.get("seed"))
    finally:
        env.close()
    return {
        "steps_run": result.steps,
        "first_step_at_goal": None,
        "actions_sha256": actions_hash(result.actions),
        "actions": np.asarray(result.actions).ravel().tolist(),
        "rewards": result.rewards,
    }


PENDULUM = Application("pendulum", _pendulum_run, _pendulum_parameters, _pendulum_check)


def test_a_sweep_of_another_gymnasium_task_through_its_own_application(tmp_path):
    """The generic layer runs any application: the rows hold its fields and the generic ones,
    its checks run before any episode, and the actions equal those of a direct run."""
    grid = Grid({"force": [-1.0, 0.5], "seed": [0, 1]}, {"steps": 4})
    outcome = generic_run_sweep(grid, tmp_path, application=PENDULUM, serial=True, progress=False)
    assert (outcome.total, outcome.done, outcome.failed) == (4, 4, 0)
    for row in outcome.rows:
        assert row["status"] == "ok" and row["steps_run"] == 4
        assert row["actions"] == [row["parameters"]["force"]] * 4
        assert row["actions_sha256"] == hashlib.sha256(
            np.full(4, row["parameters"]["force"]).tobytes()
        ).hexdigest()
        assert row["cpu_s"] > 0 and row["rxspike_version"] and len(row["rewards"]) == 4
    # the seed changes the pendulum's start, hence its rewards under the same force
    by = {(r["parameters"]["force"], r["parameters"]["seed"]): r["rewards"] for r in outcome.rows}
    assert by[(0.5, 0)] != by[(0.5, 1)]
    for bad, match in (({"force": [3.0]}, "'force' must be"), ({"horizon": [3]}, "horizon")):
        with pytest.raises(ValueError, match=match):
            generic_run_sweep(Grid(bad), tmp_path / "bad", application=PENDULUM, serial=True)
    assert not (tmp_path / "bad").exists()
    with pytest.raises(ValueError, match="unknown parameter 'horizon'"):
        Grid({"horizon": [3]}).check(PENDULUM)


def test_cli_app_flag_names_an_application_and_rejects_bad_ones(tmp_path, capsys):
    from rxspike.sweep import load_application

    assert load_application("rxspike.mountain_car.sweep:APPLICATION") is APPLICATION
    for spec, match in (
        ("nocolon", "MODULE:NAME"),
        ("no_such_module_xyz:APP", "cannot import"),
        ("rxspike.mountain_car.sweep:RESERVED", "must be an rxspike.sweep.Application"),
    ):
        with pytest.raises(ValueError, match=match):
            load_application(spec)
        argv = ["sweep", "--set", "steps=2", "--out", str(tmp_path), "--serial", "--app", spec]
        assert main(argv) == 2
        assert match in capsys.readouterr().err
    assert not (tmp_path / ROWS_FILE).exists()


# -- serial runs, resuming, results -----------------------------------------------------------


def test_serial_sweep_resumes_and_repairs_a_torn_file(tmp_path):
    grid = Grid({"seed": [0, 1, 2]}, {**FAST, "steps": 3})
    first = run_sweep(grid, tmp_path, serial=True, progress=False)
    assert (first.total, first.skipped, first.done, first.failed) == (3, 0, 3, 0)
    again = run_sweep(grid, tmp_path, serial=True, progress=False)
    assert (again.skipped, again.done) == (3, 0)
    assert [r["key"] for r in again.rows] == [r["key"] for r in first.rows]
    # drop the last row, add a torn line (a writer killed mid-line): only that row runs again
    lines = (tmp_path / ROWS_FILE).read_text().splitlines(keepends=True)
    (tmp_path / ROWS_FILE).write_text("".join(lines[:2]) + '{"key": "torn", "par')
    with pytest.warns(DamagedFileWarning, match=r"rows\.jsonl: dropped 1 line.*line 3 is torn"):
        third = run_sweep(grid, tmp_path, serial=True, progress=False)
    assert (third.skipped, third.done) == (2, 1)
    raw = _raw_lines(tmp_path)
    assert sorted(r["key"] for r in raw) == sorted(r["key"] for r in first.rows)
    assert [r["actions_sha256"] for r in third.rows] == [r["actions_sha256"] for r in first.rows]
    with open(first.summary, newline="") as fh:
        table = list(csv.DictReader(fh))
    assert sorted(t["key"] for t in table) == sorted(r["key"] for r in raw)
    by_key = {r["key"]: r for r in raw}
    for t in table:
        assert int(t["seed"]) == by_key[t["key"]]["parameters"]["seed"]
        assert float(t["final_position"]) == by_key[t["key"]]["final_position"]
        assert float(t["goal"]) == by_key[t["key"]]["goal"]  # a field beyond the main metrics


def test_error_rows_are_kept_unless_retried(tmp_path, capsys):
    grid = Grid({"horizon": [0, 4]}, {**NO_HORIZON, "steps": 2})
    first = run_sweep(grid, tmp_path, serial=True, progress=True)
    assert (first.done, first.failed) == (2, 1)
    assert "2/2 failed 1, running 0" in capsys.readouterr().err  # the progress bar
    assert run_sweep(grid, tmp_path, serial=True, progress=False).done == 0
    retried = run_sweep(grid, tmp_path, serial=True, retry_failed=True, progress=False)
    assert (retried.skipped, retried.done, retried.failed) == (1, 1, 1)
    assert len(_raw_lines(tmp_path)) == 2
    with pytest.raises(ValueError, match="already"):
        with RowStore(tmp_path) as store:
            store.append(dict(first.rows[0]))


# -- reports ----------------------------------------------------------------------------------


def _row(controller, noise, seed, at):
    params = {"controller": controller, "obs_noise": noise, "seed": seed, "steps": 50}
    return {
        "key": row_key(params),
        "parameters": params,
        "status": "error" if at == "error" else "ok",
        "first_step_at_goal": None if at in (None, "error") else at,
    }


@pytest.mark.slow
def test_report_counts_successes_per_setting_and_plots(tmp_path, capsys):
    rows = [
        _row("reference", 0.0, 0, 20),
        _row("reference", 0.0, 1, 30),
        _row("reference", 1e-4, 0, None),
        _row("reference", 1e-4, 1, 25),
        _row("spiking", 0.0, 0, "error"),
        _row("spiking", 0.0, 1, 19),
        _row("spiking", 1e-4, 0, None),
        _row("spiking", 1e-4, 1, None),
    ]
    assert swept_parameters(rows) == ["controller", "obs_noise", "seed"]
    stats = {(s.values["controller"], s.values["obs_noise"]): s for s in setting_stats(rows)}
    assert len(stats) == 4
    ref0, ref1, sp0, sp1 = (
        stats[k]
        for k in [("reference", 0.0), ("reference", 1e-4), ("spiking", 0.0), ("spiking", 1e-4)]
    )
    assert (ref0.success_rate, ref0.mean_time_to_goal) == (1.0, 25.0)
    assert (ref1.success_rate, ref1.mean_time_to_goal) == (0.5, 25.0)
    assert (sp0.errors, sp0.success_rate, sp0.mean_time_to_goal) == (1, 0.5, 19.0)
    assert (sp1.success_rate, sp1.mean_time_to_goal) == (0.0, None)
    print_report(rows)
    out = capsys.readouterr().out
    assert "8 episodes, 4 settings" in out and "50%" in out
    path = plot_report(rows, tmp_path / "r.png")
    assert path.stat().st_size > 1000
    with pytest.raises(ValueError, match="only seeds"):
        plot_report([_row("reference", 0.0, s, 3) for s in range(3)], tmp_path / "x.png")


def test_cli_report_prints_the_table_and_writes_the_plot(tmp_path, capsys):
    grid = Grid({"horizon": [3, 4]}, {**NO_HORIZON, "steps": 2})
    run_sweep(grid, tmp_path, serial=True, progress=False)
    assert main(["sweep", "--report", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "2 episodes, 2 settings" in out and "horizon" in out
    assert (tmp_path / "report.png").stat().st_size > 1000
    assert main(["sweep", "--report", str(tmp_path / "nothing")]) == 2
    assert "rows.jsonl" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_runs_the_example_grid_shortened_and_reports_it(tmp_path, capsys):
    grid = str(Path(__file__).resolve().parents[2] / "examples" / "sweeps" / "noise.toml")
    out = str(tmp_path / "r")
    argv = ["sweep", grid, "--set", "controller=reference", "--set", "seed=0:1"]
    assert main([*argv, "--set", "steps=3", "--serial", "--out", out, "--no-progress"]) == 0
    assert "3 run (0 failed)" in capsys.readouterr().out  # 3 noise levels x 1 seed
    assert main(["sweep", "--report", out]) == 0
    report = capsys.readouterr().out
    assert "3 episodes, 3 settings" in report and "obs_noise" in report
    assert (tmp_path / "r" / "report.png").stat().st_size > 1000
    only_seeds = str(tmp_path / "seeds")
    assert (
        main(
            [
                *argv[:-1],
                "seed=0:2",
                "--set",
                "steps=2",
                "--set",
                "obs_noise=0.0",
                "--serial",
                "--out",
                only_seeds,
                "--no-progress",
            ]
        )
        == 0
    )
    assert main(["sweep", "--report", only_seeds]) == 0
    assert "no plot: only the seeds vary" in capsys.readouterr().out


def test_cli_without_distributed_says_how_to_install_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(__import__("sys").modules, "distributed", None)
    assert main(["sweep", "--set", "steps=2", "--out", str(tmp_path)]) == 2
    assert "pip install 'rxspike[sweep]'" in capsys.readouterr().err
    assert not (tmp_path / ROWS_FILE).exists()


def test_cli_rejects_an_unknown_parameter(tmp_path, capsys):
    assert main(["sweep", "--set", "horizn=3", "--out", str(tmp_path), "--serial"]) == 2
    assert "horizn" in capsys.readouterr().err


def test_cli_unreachable_scheduler_is_one_error_line(tmp_path, capsys):
    import dask

    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        argv = ["sweep", "--set", "steps=2", "--scheduler", "tcp://127.0.0.1:9"]
        argv += ["--out", str(tmp_path), "--no-progress"]
        assert main(argv) == 2
    assert "scheduler tcp://127.0.0.1:9" in capsys.readouterr().err


def test_example_noise_grid_is_the_one_in_the_docs(tmp_path):
    root = Path(__file__).resolve().parents[2]
    example = Grid.from_toml(root / "examples" / "sweeps" / "noise.toml")
    (block,) = re.findall(r"```toml\n(.*?)```", (root / "docs" / "sweeps.md").read_text(), re.S)
    (tmp_path / "doc.toml").write_text(block)
    assert Grid.from_toml(tmp_path / "doc.toml") == example
    assert example.axes["controller"] == ["reference", "spiking"]
    assert 0.0 in example.axes["obs_noise"] and 1e-4 in example.axes["obs_noise"]
    assert len(example.axes["seed"]) >= 10


# -- real 2-worker LocalClusters --------------------------------------------------------------


@pytest.fixture(scope="module")
def client():
    environ = dict(os.environ)
    try:
        with local_cluster(2) as cluster, distributed.Client(cluster) as c:
            c.wait_for_workers(2, timeout=120)
            yield c
    finally:
        restore_environ(environ)  # the nannies set OPENBLAS_NUM_THREADS=1 etc. in this process


def _intervals_ms(server) -> dict[str, float]:
    return {name: pc.callback_time for name, pc in server.periodic_callbacks.items()}


@pytest.mark.slow
def test_local_cluster_workers_and_scheduler_run_with_the_quiet_config(client):
    import dask
    from dask.utils import parse_timedelta

    expect = {
        name: 1000 * parse_timedelta(QUIET_CONFIG[key])
        for name, key in (
            ("tick", "distributed.admin.tick.interval"),
            ("monitor", "distributed.admin.system-monitor.interval"),
            ("memory_monitor", "distributed.worker.memory.monitor-interval"),
        )
    }
    workers = client.run(lambda dask_worker: _intervals_ms(dask_worker))
    assert len(workers) == 2
    for intervals in workers.values():
        assert "profile" not in intervals  # the statistical profiler is off
        assert {name: intervals[name] for name in expect} == expect
    scheduler = _intervals_ms(client.cluster.scheduler)
    assert (scheduler["tick"], scheduler["monitor"]) == (expect["tick"], expect["monitor"])
    tick = "distributed.admin.tick.interval"
    assert dask.config.get(tick) != QUIET_CONFIG[tick]  # set for the cluster's start only


@pytest.mark.slow
def test_cluster_sweep_with_the_progress_bar(client, tmp_path, capsys):
    grid = Grid({"seed": [0, 1, 2]}, {**FAST, "steps": 2})
    outcome = run_sweep(grid, tmp_path, client=client, progress=True)
    assert (outcome.done, outcome.failed) == (3, 0)
    assert "3/3 failed 0, running 0" in capsys.readouterr().err


@pytest.mark.slow
def test_cluster_rows_equal_a_serial_run_and_workers_load_the_numba_cache(client, tmp_path):
    grid = Grid({"seed": [0, 1, 2], "obs_noise": [0.0, 1e-4], "horizon": [0, 5]}, NO_HORIZON)
    serial = run_sweep(grid, tmp_path / "serial", serial=True, progress=False)
    dask = run_sweep(grid, tmp_path / "dask", client=client, progress=False)
    assert (dask.total, dask.done, dask.failed) == (12, 12, 6)
    assert [r["key"] for r in dask.rows] == [r["key"] for r in serial.rows]
    fields = (
        "status",
        "actions_sha256",
        "min_position",
        "max_position",
        "final_position",
        "first_step_at",
        "steps_in_goal_band",
        "evaluations",
        "spikes",
    )
    for s, d in zip(serial.rows, dask.rows, strict=True):
        assert {f: s.get(f) for f in fields} == {f: d.get(f) for f in fields}
        assert d["worker"] in client.scheduler_info()["workers"]
    ok = [r for r in dask.rows if r["status"] == "ok"]
    assert len({r["actions_sha256"] for r in ok}) > 1  # noise and seeds change the actions
    assert all("horizon" in r["error"] for r in dask.rows if r["status"] != "ok")
    # a spiking episode too: its decoders come from a BLAS least-squares solve
    spiking = Grid({"seed": [4]}, {"controller": "spiking", "steps": 2, "horizon": 3})
    s_row = run_sweep(spiking, tmp_path / "s-serial", serial=True, progress=False).rows[0]
    d_row = run_sweep(spiking, tmp_path / "s-dask", client=client, progress=False).rows[0]
    assert s_row["status"] == d_row["status"] == "ok"
    assert s_row["spikes"] == d_row["spikes"] > 0
    assert s_row["actions_sha256"] == d_row["actions_sha256"]
    # the serial run in this process filled numba's disk cache: workers load, never compile
    assert not any(r["numba_compiled"] for r in dask.rows)
    for worker in {r["worker"] for r in dask.rows}:
        loads = [r["numba_signatures_loaded"] for r in dask.rows if r["worker"] == worker]
        assert sum(n > 0 for n in loads) <= 1  # only the worker's first episode loads


def test_cli_sweep_on_an_existing_scheduler_resumes(client, tmp_path, capsys):
    argv = [
        "sweep",
        "--set",
        "controller=reference",
        "--set",
        "seed=0:2",
        "--set",
        "steps=2",
        "--set",
        "horizon=3",
        "--scheduler",
        client.scheduler.address,
        "--workers",
        "2",
        "--out",
        str(tmp_path),
        "--no-progress",
    ]
    assert main(argv) == 0
    assert "2 run (0 failed)" in capsys.readouterr().out
    rows = read_rows(tmp_path)
    assert len(rows) == 2 and all(r["worker"] in client.scheduler_info()["workers"] for r in rows)
    assert main(argv) == 0
    assert "2 already in" in capsys.readouterr().out


def _kill_the_first_busy_worker(client, pids) -> tuple[str, tuple]:
    """SIGKILL the worker that is first seen holding a task; (its address, its keys)."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        for address, keys in client.processing().items():
            if keys:
                os.kill(pids[address], signal.SIGKILL)
                return address, tuple(keys)
        time.sleep(0.005)
    raise AssertionError("no task started within 120 s")


def _sweep_in_thread(grid, folder, client) -> tuple[threading.Thread, dict]:
    result: dict = {}

    def sweep() -> None:
        result["outcome"] = run_sweep(grid, folder, client=client, progress=False)

    thread = threading.Thread(target=sweep)
    thread.start()
    return thread, result


@pytest.mark.slow
def test_killed_worker_episodes_run_elsewhere_without_loss_or_duplicates(client, tmp_path):
    # near the end of the file: it kills one of the module's workers (its nanny starts a new one)
    grid = Grid({"seed": list(range(4))}, {**FAST, "steps": 40, "horizon": 20})
    thread, result = _sweep_in_thread(grid, tmp_path, client)
    victim, lost = _kill_the_first_busy_worker(client, client.run(os.getpid))
    thread.join(timeout=300)
    assert not thread.is_alive()
    outcome = result["outcome"]
    raw = _raw_lines(tmp_path)
    assert sorted(r["key"] for r in raw) == sorted(row_key(p) for p in grid.episodes())
    assert (outcome.done, outcome.failed) == (4, 0)
    by_key = {f"rxspike-sweep-{r['key']}": r for r in raw}
    for key in lost:
        assert by_key[key]["worker"] != victim  # run again on another worker (mid-episode kill)
    params = by_key[lost[0]]["parameters"]
    assert by_key[lost[0]]["actions_sha256"] == episode_row(params)["actions_sha256"]


@pytest.mark.slow
def test_an_episode_lost_too_often_is_an_error_row(client, tmp_path):
    client.wait_for_workers(2, timeout=120)  # the nanny's new worker after the kill above
    scheduler = client.cluster.scheduler  # LocalCluster: the scheduler lives in this process
    allowed, scheduler.allowed_failures = scheduler.allowed_failures, 0
    try:
        grid = Grid({"seed": [10, 11, 12]}, {**FAST, "steps": 40, "horizon": 20})
        thread, result = _sweep_in_thread(grid, tmp_path, client)
        _, lost = _kill_the_first_busy_worker(client, client.run(os.getpid))
        thread.join(timeout=300)
        assert not thread.is_alive()
    finally:
        scheduler.allowed_failures = allowed
    rows = {f"rxspike-sweep-{r['key']}": r for r in _raw_lines(tmp_path)}
    assert len(rows) == 3 and result["outcome"].done == 3
    for key in lost:
        assert rows[key]["status"] == "error" and "KilledWorker" in rows[key]["error"]
    for row in rows.values():  # a task handed to the victim just after the look is lost too
        assert row["status"] == "ok" or "KilledWorker" in row["error"]
    assert any(row["status"] == "ok" for row in rows.values())  # the others ran on


# -- the command line's exit status, messages, columns and progress ---------------------------


def test_cli_sweep_with_failed_episodes_exits_1_and_prints_the_first_errors(
    tmp_path, capsys, monkeypatch
):
    """horizon = 0 is refused by the planner of every episode: 5 error rows."""
    out = str(tmp_path / "r")
    argv = ["sweep", "--set", "controller=reference", "--set", "steps=2", "--set", "horizon=0"]
    argv += ["--set", "seed=0:5", "--serial", "--out", out, "--no-progress"]
    assert main(argv) == 1
    captured = capsys.readouterr()
    assert "5 run (5 failed)" in captured.out
    errors = captured.err.splitlines()
    messages = {row["error"] for row in read_rows(out)}
    (message,) = messages  # the same error for every seed, as written in rows.jsonl
    assert errors[0].startswith("rxspike sweep: 5 of 5 episodes failed")
    assert len(errors) == 5 and errors[-1] == "  ... and 2 more error row(s)"
    for seed, line in enumerate(errors[1:4]):
        assert line == f"  controller=reference steps=2 horizon=0 seed={seed}: {message}"
    assert main(argv) == 1  # resumed: nothing runs, the folder still holds failed episodes
    assert "0 run (0 failed)" in capsys.readouterr().out
    monkeypatch.setenv("COLUMNS", "250")  # rich wraps a table to the width
    assert main(["sweep", "--report", out]) == 0
    report = capsys.readouterr().out
    assert "errors: 5 episode(s)" in report and message in report
    assert "controller=reference steps=2 horizon=0 seed=0" in report


def test_summary_csv_columns_are_unique(tmp_path):
    """goal is a parameter and a field of the run's record (the goal the env used)."""
    grid = Grid({"goal": [0.3, 0.45]}, {**FAST, "steps": 2})
    outcome = run_sweep(grid, tmp_path, serial=True, progress=False)
    with outcome.summary.open(newline="") as fh:
        header = next(csv.reader(fh))
        fh.seek(0)
        table = list(csv.DictReader(fh))
    assert len(header) == len(set(header))
    assert {"goal", "run_goal", "horizon", "controller"} <= set(header)
    for line, row in zip(table, outcome.rows, strict=True):
        assert float(line["goal"]) == row["parameters"]["goal"]
        assert float(line["run_goal"]) == row["goal"]  # the goal the environment used
        assert line["key"] == row["key"]


def test_serial_sweep_without_a_terminal_prints_progress_lines(tmp_path, capsys, monkeypatch):
    from rxspike import _progress

    monkeypatch.setattr(_progress, "INTERVAL", 0.0)  # a line at every update
    argv = ["sweep", "--set", "controller=naive", "--set", "steps=2", "--set", "seed=0:3"]
    assert main([*argv, "--serial", "--out", str(tmp_path / "a")]) == 0
    lines = [line for line in capsys.readouterr().err.splitlines() if line.startswith("sweep:")]
    assert [line.split(" (")[0] for line in lines] == [
        f"sweep: {k}/3 episodes done, 0 failed, 0 running" for k in (1, 2, 3)
    ]
    assert main([*argv, "--serial", "--out", str(tmp_path / "b"), "--no-progress"]) == 0
    assert capsys.readouterr().err == ""
