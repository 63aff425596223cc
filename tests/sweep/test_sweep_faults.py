"""Sweeps under faults: the whole ``rxspike sweep`` process killed mid-run (SIGKILL to it, its
scheduler, nannies and workers), then resumed on a real 2-worker LocalCluster while one of its
workers is SIGKILLed mid-episode. Every grid point ends up in ``rows.jsonl`` exactly once, no
line is torn, and the rows equal those of a serial run of the same grid.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from rxspike.mountain_car.sweep import APPLICATION
from rxspike.sweep import Grid, row_key, run_sweep
from rxspike.sweep.execute import local_cluster, restore_environ
from rxspike.sweep.results import ROWS_FILE

distributed = pytest.importorskip("distributed")
psutil = pytest.importorskip("psutil")

ROOT = Path(__file__).resolve().parents[2]
SEEDS = 6
EPISODE = {"controller": "reference", "steps": 30, "horizon": 10}
FIELDS = (
    "status",
    "parameters",
    "actions_sha256",
    "min_position",
    "max_position",
    "final_position",
    "first_step_at",
    "steps_in_goal_band",
    "evaluations",
    "spikes",
)


def lines(folder: Path) -> list[bytes]:
    path = folder / ROWS_FILE
    return path.read_bytes().splitlines(keepends=True) if path.exists() else []


def wait_for_rows(folder: Path, n: int, proc: subprocess.Popen, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while sum(line.endswith(b"\n") for line in lines(folder)) < n:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the sweep wrote no rows in time"
        time.sleep(0.02)


def start_cluster_sweep(folder: Path, text: bool = False) -> subprocess.Popen:
    """``rxspike sweep`` of the grid over :data:`SEEDS` seeds on 2 workers into ``folder``, in
    a session of its own (its process group is the test's to signal)."""
    argv = [sys.executable, "-m", "rxspike", "sweep", "--workers", "2", "--no-progress"]
    for name, value in [*EPISODE.items(), ("seed", f"0:{SEEDS}")]:
        argv += ["--set", f"{name}={value}"]
    argv += ["--out", str(folder)]
    return subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=text,
        env={**os.environ, "PYTHONPATH": str(ROOT)}, start_new_session=True,
    )


def kill_process_tree(proc: subprocess.Popen) -> None:
    """SIGKILL the sweep's process group (it, the scheduler, the nannies, the workers)."""
    family = [proc.pid] + [c.pid for c in psutil.Process(proc.pid).children(recursive=True)]
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    for pid in family[1:]:  # a child that left the group is killed by its own id
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def kill_busy_worker(client, timeout: float = 120) -> tuple[str, tuple]:
    """SIGKILL the first worker seen running a task: (its address, its task keys)."""
    pids = client.run(os.getpid)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for address, keys in client.processing().items():
            if keys:
                os.kill(pids[address], signal.SIGKILL)
                return address, tuple(keys)
        time.sleep(0.005)
    raise AssertionError("no task started in time")


@pytest.mark.slow
def test_killed_sweep_resumes_with_a_killed_worker_to_the_serial_rows(tmp_path):
    grid = Grid({"seed": list(range(SEEDS))}, EPISODE)
    keys = sorted(row_key(p) for p in grid.episodes())
    serial = run_sweep(grid, tmp_path / "serial", application=APPLICATION, serial=True)
    assert serial.failed == 0
    folder = tmp_path / "faulty"
    proc = start_cluster_sweep(folder)
    try:
        wait_for_rows(folder, 2, proc, timeout=180)
    finally:
        kill_process_tree(proc)
    before = lines(folder)
    complete = [line for line in before if line.endswith(b"\n")]
    assert 2 <= len(complete) < SEEDS  # killed in the middle of the run

    environ = dict(os.environ)
    try:
        with local_cluster(2) as cluster, distributed.Client(cluster) as client:
            client.wait_for_workers(2, timeout=120)
            outcome: dict = {}
            resume = threading.Thread(
                target=lambda: outcome.update(
                    run=run_sweep(
                        grid, folder, application=APPLICATION, client=client, progress=False
                    )
                )
            )
            resume.start()
            victim, lost = kill_busy_worker(client)
            resume.join(timeout=300)
            assert not resume.is_alive()
    finally:
        restore_environ(environ)
    run = outcome["run"]
    assert run.skipped == len(complete) and run.done == SEEDS - len(complete) and not run.failed

    after = lines(folder)
    assert all(line.endswith(b"\n") for line in after)  # no torn row
    rows = [json.loads(line) for line in after]  # every line is a whole JSON row
    assert sorted(r["key"] for r in rows) == keys  # every grid point exactly once
    assert after[: len(complete)] == complete  # the rows of the killed run are kept as written
    by_key = {f"rxspike-sweep-{r['key']}": r for r in rows}
    for key in lost:  # the episodes of the killed worker ran again elsewhere
        assert by_key[key]["worker"] != victim
    expected = {r["key"]: r for r in serial.rows}
    for row in rows:
        assert {f: row.get(f) for f in FIELDS} == {f: expected[row["key"]].get(f) for f in FIELDS}


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.slow
def test_ctrl_c_ends_a_cluster_sweep_quietly_with_130_and_resumable_rows(tmp_path):
    """Ctrl-C in a terminal sends SIGINT to every process of the foreground group: the sweep,
    its scheduler and nannies (threads of it) and its worker processes. The sweep ends with
    130 and at most two lines on stderr (no worker tracebacks, no Dask warnings), no process
    of it is left, and the rows written so far are kept: running the grid again resumes."""
    folder = tmp_path / "out"
    proc = start_cluster_sweep(folder, text=True)
    try:
        wait_for_rows(folder, 1, proc, timeout=300)  # the cluster runs episodes
        os.killpg(proc.pid, signal.SIGINT)  # what the terminal does on Ctrl-C
        _, err = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            kill_process_tree(proc)
    notices = "rxspike sweep worker: compiling numba kernels"  # a cold numba cache only
    shown = [line for line in err.splitlines() if not line.startswith(notices)]
    assert proc.returncode == 130, err
    assert len(shown) <= 2 and shown[-1] == "rxspike sweep: interrupted", err
    deadline = time.monotonic() + 60
    while _group_alive(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _group_alive(proc.pid), "processes of the sweep outlived it"
    kept = [json.loads(line) for line in lines(folder)]  # whole rows only
    assert 1 <= len(kept) <= SEEDS and all(r["status"] == "ok" for r in kept)

    grid = Grid({"seed": list(range(SEEDS))}, EPISODE)
    resumed = run_sweep(grid, folder, application=APPLICATION, serial=True, progress=False)
    assert resumed.skipped == len(kept) and resumed.done == SEEDS - len(kept)
    assert sorted(r["key"] for r in resumed.rows) == sorted(row_key(p) for p in grid.episodes())


_CTRL_C_AT_START = """
import os, signal, sys
import distributed, psutil
from rxspike.sweep.execute import local_cluster

started = distributed.LocalCluster

def start(*args, **kwargs):  # the terminal's Ctrl-C lands while the cluster starts
    os.killpg(0, signal.SIGINT)
    return started(*args, **kwargs)

distributed.LocalCluster = start
try:
    local_cluster(1)
except KeyboardInterrupt:
    # multiprocessing's resource tracker lives as long as this process; no other may
    left = [p for p in psutil.Process().children(recursive=True)
            if "resource_tracker" not in " ".join(p.cmdline())]
    print("interrupted", len(left))
"""


def test_ctrl_c_while_the_cluster_starts_is_not_lost(tmp_path):
    """The workers must start with SIGINT ignored, so this process ignores it while they
    start; a Ctrl-C meanwhile still stops the sweep: the cluster is closed once started (no
    process of it is left) and KeyboardInterrupt raised."""
    proc = subprocess.run(
        [sys.executable, "-c", _CTRL_C_AT_START], capture_output=True, text=True, timeout=180,
        env={**os.environ, "PYTHONPATH": str(ROOT)}, cwd=tmp_path, start_new_session=True,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["interrupted", "0"], proc.stdout + proc.stderr
