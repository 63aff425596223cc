"""Every code block of the README and of docs/ runs as written.

Each fenced block carries a language:

* ``python``: executed in a fresh namespace, in a temporary working directory; a block whose
  fence carries the title ``continued from the block above`` (``python title="..."`` after the
  backticks, shown over the block on the site) shares the namespace of the block before it (a
  walk-through in steps);
* ``bash``: every command runs, a block's commands in order in one temporary directory:
  ``rxspike ...`` through the command line's ``main`` (exit status 0), ``python examples/...``
  as a subprocess. Two commands
  are exempt, and say so here: ``pip install ...`` (what ``.ci/run`` does in a fresh venv) and
  ``python -m pytest ...`` (the suite itself);
* ``text``: output, formulas, diagrams and usage synopses, not run.

A block right after ``<!-- needs: MODULE -->`` needs an optional package that the test extra
does not install (torch, for Norse): it runs where ``MODULE`` imports, and elsewhere the page's
test ends as skipped, naming the module, after every other block has run.

A block without a language fails the test, so that no example escapes it.
"""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(
    r'^(?:<!-- needs: ([\w.]+) -->\n)?```([A-Za-z]*)(?: title="([^"\n]*)")?\n(.*?)^```\s*$',
    re.S | re.M,
)
CONTINUED = "continued from the block above"
EXEMPT = ("pip install", "python -m pytest")


def _blocks(path: Path) -> list[tuple[str, str, bool]]:
    """(language, code, continues) of every fenced block of the page, in order."""
    return [
        (m.group(2), m.group(4), m.group(3) == CONTINUED) for m in FENCE.finditer(path.read_text())
    ]


def _titles(path: Path) -> list[str | None]:
    """The title of each fenced block of the page (None: none), in order."""
    return [m.group(3) for m in FENCE.finditer(path.read_text())]


def _needs(path: Path) -> list[str | None]:
    """The optional module each fenced block of the page needs (None: none), in order."""
    return [m.group(1) for m in FENCE.finditer(path.read_text())]


def _importable(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None


def _commands(code: str) -> list[str]:
    """The shell commands of a bash block: comments dropped, ``&&`` chains split."""
    out = []
    for line in code.splitlines():
        line = line.split(" #", 1)[0].strip()
        if line and not line.startswith("#"):
            out += [part.strip() for part in line.split("&&")]
    return out


def test_every_fence_is_found_and_has_a_language() -> None:
    for path in PAGES:
        text = path.read_text()
        blocks = _blocks(path)
        assert 2 * len(blocks) == text.count("\n```") + text.startswith("```"), path.name
        unlabelled = [code.splitlines()[:1] for lang, code, _ in blocks if not lang]
        assert not unlabelled, f"{path.name}: blocks without a language: {unlabelled}"


def test_continued_blocks_are_marked_visibly() -> None:
    """The old, invisible marker is gone; a title that looks like the marker is the marker; a
    continued block continues a Python block of the same page."""
    for path in PAGES:
        assert "<!-- continues -->" not in path.read_text(), (
            f'{path.name}: mark a continued block with title="{CONTINUED}"'
        )
        near = [t for t in _titles(path) if t and t.startswith("continued") and t != CONTINUED]
        assert not near, f'{path.name}: titles {near}; the marker is title="{CONTINUED}"'
        languages = [lang for lang, _, _ in _blocks(path)]
        for i, (lang, _, continues) in enumerate(_blocks(path)):
            if continues:
                assert lang == "python" and "python" in languages[:i], (
                    f"{path.name}: block {i} is continued but follows no Python block"
                )


@pytest.mark.slow
@pytest.mark.parametrize("path", PAGES, ids=lambda p: p.name)
def test_python_blocks_run(path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # examples that write files write them here
    namespace: dict = {}
    missing = []
    for (lang, code, continues), needs in zip(_blocks(path), _needs(path), strict=True):
        if lang != "python":
            continue
        if needs is not None and not _importable(needs):
            missing.append(needs)
            continue
        if not continues:
            namespace = {}
        exec(compile(code, str(path), "exec"), namespace)
    if missing:
        pytest.skip(f"every block ran but those that need {sorted(set(missing))} (not installed)")


def _run(command: str, tmp_path: Path) -> None:
    from rxspike.cli import main

    argv = shlex.split(command)
    if argv[0] == "rxspike":
        assert main(argv[1:]) == 0, command
    elif argv[:2] and argv[0] == "python" and argv[1].startswith("examples/"):
        proc = subprocess.run(
            [sys.executable, str(ROOT / argv[1]), *argv[2:]], cwd=tmp_path, capture_output=True,
            text=True, timeout=600, check=False, env={"PYTHONPATH": str(ROOT), "PATH": ""},
        )
        assert proc.returncode == 0, (command, proc.stderr)
    else:
        raise AssertionError(f"no way to run {command!r} in a docs test: add one here")


BASH = [
    (path, commands)
    for path in PAGES
    for lang, code, _ in _blocks(path)
    if lang == "bash"
    for commands in [[c for c in _commands(code) if not c.startswith(EXEMPT)]]
    if commands
]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("path", "commands"), BASH, ids=[f"{p.name}: {c[0]}" for p, c in BASH]
)
def test_bash_blocks_run(
    path: Path, commands: list[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The commands of one block run in order, in one directory (a later one may read what an
    earlier one wrote)."""
    monkeypatch.chdir(tmp_path)
    for command in commands:
        _run(command, tmp_path)
