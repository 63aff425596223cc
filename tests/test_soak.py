"""The soak benchmark's quick mode: short streams through both filters and a short agent run,
memory traced in a pass of its own. The full soak (``benchmarks/soak.py --json``: 1e6 and 2e5
observations, 10,000 agent steps) is run by hand; its results are in the issue's note."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_quick_soak_keeps_memory_flat_and_reports_every_run(tmp_path):
    out = tmp_path / "soak.json"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "soak.py"), "--quick", "--json-out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        env={"PYTHONPATH": str(ROOT)},
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    record = json.loads(out.read_text())
    assert record["quick"] and record["sizes"] == {
        "kalman_filter": 1000,
        "nonlinear_filter": 200,
        "agent": 20,
    }
    for name, n in record["sizes"].items():
        run = record[name]
        assert run["items"] == n and len(run["marks_bytes"]) == 10
        assert 0 < run["median_us"] <= run["p99_us"] <= run["max_us"]
        assert 0 < run["cpu_median_us"] <= run["cpu_p99_us"]
        # traced memory from the 10 % mark to the end: at most 1 MB (the "flat")
        assert run["growth_bytes"] <= 1_000_000 and run["flat"], (name, run["top_growth"])
        # the marks are real readings of a live program (not all equal, none zero)
        assert min(run["marks_bytes"]) > 0 and len(set(run["marks_bytes"])) > 1
    assert record["all_flat"]
    assert 0 < record["numpy_kalman_median_us"] <= record["numpy_kalman_p99_us"]
