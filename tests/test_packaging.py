"""Packaging habits: the version is written in one place (rxspike/_version.py) and read from
there; CI runs the README's own test command."""

from __future__ import annotations

import re
import sys
from pathlib import Path

from rxspike import __version__

if sys.version_info >= (3, 11):
    import tomllib
else:  # the sweep extra, part of the test extra, installs tomli there
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]


def test_the_version_is_written_only_in_rxspike_version() -> None:
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "version" not in pyproject["project"]
    assert "version" in pyproject["project"]["dynamic"]
    attr = pyproject["tool"]["setuptools"]["dynamic"]["version"]["attr"]
    assert attr == "rxspike._version.__version__"
    assert re.fullmatch(r"\d+\.\d+\.\d+", __version__)
    literal = re.compile(rf"(?<![\w.]){re.escape(__version__)}(?![\w.])")
    files = [ROOT / "pyproject.toml", ROOT / "CITATION.cff", ROOT / "README.md"]
    files += [*(ROOT / "rxspike").rglob("*.py"), *(ROOT / "docs").rglob("*.md")]
    written = [p.relative_to(ROOT).as_posix() for p in files if literal.search(p.read_text())]
    assert written == ["rxspike/_version.py"], f"the version {__version__} is also in {written}"


def _fenced(text: str, language: str) -> list[str]:
    return re.findall(rf"^```{language}\n(.*?)^```", text, re.S | re.M)


def test_ci_runs_exactly_the_readme_test_command() -> None:
    """The quick start's second command installs the test extra and runs the suite; .ci/run
    (which installs the extras into its own fresh venv) must run the same pytest command."""
    quick_start = [b.strip() for b in _fenced((ROOT / "README.md").read_text(), "bash")[:2]]
    install, _, command = quick_start[1].partition(" && ")
    assert install.startswith("pip install "), quick_start[1]
    assert command.startswith("python -m pytest"), quick_start[1]
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert command in ci, f".ci/run does not run the README's test command {command!r}"
    assert [line for line in ci if line.startswith("python -m pytest")] == [command]
