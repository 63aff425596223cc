"""The code blocks of the README and the user guide run as written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [
    ROOT / "README.md",
    *(
        ROOT / "docs" / name
        for name in (
            "gaussian-messages.md",
            "architecture.md",
            "nonlinear-nodes.md",
            "spiking-node.md",
            "tracing.md",
            "sweeps.md",
            "tutorial.md",
        )
    ),
]


def _python_blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), flags=re.S)


@pytest.mark.parametrize("path", DOCS, ids=lambda p: p.name)
def test_python_blocks_run(path, tmp_path, monkeypatch):
    blocks = _python_blocks(path)
    assert blocks, f"{path.name} has no python example"
    monkeypatch.chdir(tmp_path)  # examples that write files write them here
    namespace: dict = {}
    for block in blocks:  # blocks of one page share a namespace, in order
        exec(compile(block, str(path), "exec"), namespace)
