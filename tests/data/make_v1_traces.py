"""Write the schema-1 trace fixtures ``v1_spiking.jsonl`` and ``v1_reference.json`` here.

They are the traces (a 2-step spiking run in JSON lines, a 2-step reference run as a Chrome
trace) that ``rxspike demo`` wrote before the trace schema gained the step and run records
(schema 2). Run this script on a checkout of commit 154e681 (schema 1), e.g.
``git worktree add /tmp/v1 154e681 && PYTHONPATH=/tmp/v1 python tests/data/make_v1_traces.py``.
The replay tests read them as old traces (no car, force or plan; messages and spikes only).
"""

from __future__ import annotations

import io
from pathlib import Path

from rxspike.mountain_car.demo import run_demo
from rxspike.tracing import SCHEMA_VERSION

HERE = Path(__file__).resolve().parent

if __name__ == "__main__":
    if SCHEMA_VERSION != 1:
        raise SystemExit(f"this rxspike writes schema {SCHEMA_VERSION}; run on commit 154e681")
    for controller, name in (("spiking", "v1_spiking.jsonl"), ("reference", "v1_reference.json")):
        run_demo(2, controller, HERE / name, io.StringIO(), horizon=2, seed=0, live=False)
