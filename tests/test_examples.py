"""The examples run as their docstrings say."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_pendulum_example_balances_gymnasium_pendulum() -> None:
    """examples/pendulum.py: the agent holds Pendulum-v1 upright (a task that is not rxspike's)."""
    proc = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "pendulum.py"), "--episodes", "2",
         "--steps", "30"],
        capture_output=True, text=True, timeout=300, check=False,
        env={"PYTHONPATH": str(ROOT), "PATH": ""},
    )
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert len(lines) == 2
    starts = []
    for line in lines:
        starts.append(abs(float(re.search(r"start (\S+) rad", line).group(1))))
        final = float(re.search(r"final (\S+) rad", line).group(1))
        torque = float(re.search(r"max \|torque\| (\S+),", line).group(1))
        assert abs(final) < 0.02 and torque <= 2.0, line
    assert max(starts) > 0.05  # seed 0 starts visibly off upright (the env's own draw)


@pytest.mark.slow
def test_every_benchmark_takes_json_and_json_out() -> None:
    """`--json` prints to stdout and `--json-out FILE` writes a file, in every benchmark (as in
    the command line)."""
    scripts = sorted((ROOT / "benchmarks").glob("*.py"))
    assert len(scripts) >= 7
    procs = [
        subprocess.Popen([sys.executable, str(path), "--help"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env={"PYTHONPATH": str(ROOT)})
        for path in scripts
    ]
    for path, proc in zip(scripts, procs, strict=True):
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, (path.name, err)
        assert "--json " in out and "--json-out FILE" in out, path.name
