"""Every example is a percent-format script: jupytext opens it as a notebook, and the notebook
runs (nbclient, kernel python3) and prints what the script prints.

Each notebook takes its options from ``RXSPIKE_EXAMPLE_ARGS`` (small sizes here); the script
gets the same options on its command line, so the two runs must agree line for line.
"""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

jupytext = pytest.importorskip("jupytext")
nbclient = pytest.importorskip("nbclient")

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted(p.stem for p in (ROOT / "examples").glob("*.py"))

# example -> (its quick options, whether it draws figures inline, slow)
SETTINGS: dict[str, tuple[str, bool, bool]] = {
    "kalman_stream": ("", False, True),
    "nonlinear_filter": ("", False, True),  # each of these: two processes, > 5 s of CPU
    "free_energy": ("--steps 8 --skip-network", False, True),
    "pendulum": ("--episodes 1 --steps 8", False, True),
    "mountain_car": ("--steps 6 --horizon 5", True, True),
    "learned_transition": ("--transitions 400 --steps 4", True, True),
    "web_screenshot": ("--steps 3", True, True),
}
# lines of the script's output that name the files it wrote (a notebook writes none)
_FILE_LINES = ("wrote ", "figures written to ")


def test_every_example_has_its_notebook_settings() -> None:
    assert sorted(SETTINGS) == EXAMPLES


def _params() -> list:
    return [
        pytest.param(name, marks=[pytest.mark.slow] if SETTINGS[name][2] else [])
        for name in EXAMPLES
    ]


def _needs(name: str) -> None:
    if name == "web_screenshot":
        pytest.importorskip("bokeh", reason="the web demo needs the web extra")
        pytest.importorskip("playwright.sync_api", reason="the screenshot needs playwright")
        if not Path("/usr/bin/chromium").exists():
            pytest.skip("the screenshot needs Debian's /usr/bin/chromium")
    if name in ("mountain_car", "learned_transition"):
        pytest.importorskip("matplotlib", reason="the figures need the plot extra")


def _script_lines(name: str, options: str, cwd: Path) -> list[str]:
    """The script's stdout lines, run with ``options`` (files written into ``cwd``)."""
    argv = shlex.split(options)
    if name in ("mountain_car", "learned_transition"):
        argv += ["--out-dir", str(cwd)]
    if name == "web_screenshot":
        argv += ["--out", str(cwd / "web-view.png")]
    proc = subprocess.run(
        [sys.executable, str(ROOT / "examples" / f"{name}.py"), *argv],
        capture_output=True, text=True, timeout=600, check=False, cwd=cwd,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert proc.returncode == 0, proc.stderr
    return [line for line in proc.stdout.splitlines() if not line.startswith(_FILE_LINES)]


@pytest.mark.parametrize("name", _params())
def test_example_runs_as_a_notebook(name: str, tmp_path: Path, monkeypatch) -> None:
    _needs(name)
    options, inline, _ = SETTINGS[name]
    nb = jupytext.read(ROOT / "examples" / f"{name}.py", fmt="py:percent")
    kinds = [cell.cell_type for cell in nb.cells]
    assert kinds.count("markdown") >= 2 and kinds.count("code") >= 2, (name, kinds)
    assert kinds[0] == "markdown", f"{name}: the notebook opens with its description"

    run_dir = tmp_path / "notebook"
    run_dir.mkdir()
    monkeypatch.setenv("RXSPIKE_EXAMPLE_ARGS", options)
    monkeypatch.setenv("PYTHONPATH", str(ROOT))
    client = nbclient.NotebookClient(
        nb, kernel_name="python3", timeout=600, resources={"metadata": {"path": str(run_dir)}}
    )
    client.execute()

    outputs = [out for cell in nb.cells if cell.cell_type == "code" for out in cell.outputs]
    assert not [out for out in outputs if out.output_type == "error"]
    printed = "".join(
        out.text for out in outputs if out.output_type == "stream" and out.name == "stdout"
    ).splitlines()
    images = [out for out in outputs if "image/png" in out.get("data", {})]
    if inline:
        assert images, f"{name}: no figure drawn inline"
    else:
        assert not images
    assert not list(run_dir.iterdir()), f"{name}: the notebook wrote files"

    script_dir = tmp_path / "script"
    script_dir.mkdir()
    assert printed == _script_lines(name, options, script_dir)
    if inline:  # the script writes its figures instead of showing them
        assert [p for p in script_dir.iterdir() if p.suffix == ".png"]
