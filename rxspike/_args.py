"""Argument types shared by the command-line subcommands.

Each raises :class:`argparse.ArgumentTypeError`, which argparse reports as a usage error naming
the flag, before any work is done.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Any, NoReturn

from rxspike._atomic import atomic_write_text

__all__ = [
    "ArgumentParser",
    "add_json_flags",
    "emit_json",
    "non_negative_float",
    "non_negative_int",
    "output_dir",
    "output_path",
    "plot_path",
    "positive_float",
    "positive_int",
    "trace_path",
    "write_json",
]


def _int(text: str, low: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {value}")
    return value


def non_negative_int(text: str) -> int:
    """An integer >= 0 (seeds, counts)."""
    return _int(text, 0)


def positive_int(text: str) -> int:
    """An integer >= 1 (steps, horizons)."""
    return _int(text, 1)


def non_negative_float(text: str) -> float:
    """A finite number >= 0 (delays in seconds)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text}")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0 (durations in seconds)."""
    value = non_negative_float(text)
    if value == 0:
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text}")
    return value


class ArgumentParser(argparse.ArgumentParser):
    """An :class:`argparse.ArgumentParser` whose usage errors are one line on stderr, ending
    with where to read more (argparse prints the whole usage first); its subparsers are of
    this class too."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")


_NOT_FOR_FILES = (Path("/proc"), Path("/sys"), Path("/dev"))
"""Kernel file systems: files there are interfaces, not outputs (root may even create some)."""


def _shown(text: str) -> str:
    """``text`` quoted, its middle cut out when it is long."""
    return repr(text) if len(text) <= 60 else repr(f"{text[:28]}...{text[-28:]}")


def _name_max(directory: Path) -> int:
    try:
        return os.pathconf(directory, "PC_NAME_MAX")
    except (OSError, ValueError):  # pragma: no cover - no pathconf
        return 255


def _check_names(text: str, directory: Path, names: list[str]) -> None:
    """Reject ``names`` (components to create in ``directory``) longer than the file system
    allows, before anything is written."""
    limit = _name_max(directory)
    for name in names:
        if len(os.fsencode(name)) > limit:
            raise argparse.ArgumentTypeError(
                f"cannot write {_shown(text)}: a name of {len(os.fsencode(name))} bytes, more "
                f"than the {limit} this file system allows"
            )


def _probe(text: str, directory: Path) -> None:
    """Create and remove a temporary file in ``directory`` (as every write does: rxspike
    writes a temporary file next to the target, then renames it), so that an unwritable
    place is reported before the work rather than after it."""
    resolved = directory.resolve()
    for special in _NOT_FOR_FILES:
        if resolved == special or special in resolved.parents:
            raise argparse.ArgumentTypeError(
                f"cannot write {_shown(text)}: {special} is a kernel file system, not a place "
                "for output files"
            )
    try:
        fd, tmp = tempfile.mkstemp(dir=directory, prefix=".rxspike-probe-", suffix=".tmp")
    except OSError as exc:
        raise argparse.ArgumentTypeError(
            f"cannot write {_shown(text)}: {exc.strerror or exc} in {str(directory)!r}"
        ) from None
    os.close(fd)
    os.unlink(tmp)


def _exists(path: Path) -> bool:
    try:
        return path.exists()
    except OSError:  # e.g. a name too long to exist
        return False


def _nearest_existing(path: Path) -> tuple[Path, list[str]]:
    """(the nearest existing ancestor of ``path``, or ``path`` itself; the names below it)."""
    existing = path
    missing: list[str] = []
    while not _exists(existing) and existing.parent != existing:
        missing.insert(0, existing.name)
        existing = existing.parent
    return existing, [name for name in missing if name]


def output_path(text: str) -> str:
    """A file path that can be written: not a directory, a name the file system allows, in an
    existing directory where a file can be created (tried) and outside /proc, /sys and /dev."""
    if not text:
        raise argparse.ArgumentTypeError("expected a file name, got ''")
    path = Path(text)
    existing, missing = _nearest_existing(path)
    _check_names(text, existing, missing)
    if existing not in (path, path.parent) or not path.parent.is_dir():
        raise argparse.ArgumentTypeError(
            f"cannot write {_shown(text)}: no directory {str(path.parent)!r}"
        )
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"cannot write {_shown(text)}: it is a directory")
    _probe(text, path.parent)
    if path.exists() and not os.access(path, os.W_OK):
        raise argparse.ArgumentTypeError(f"cannot write {_shown(text)}: permission denied")
    return text


def output_dir(text: str) -> str:
    """A folder that exists or can be created (with its missing parents): its nearest existing
    ancestor is a directory where a file can be created (tried), the names to create are ones
    the file system allows, and it is outside /proc, /sys and /dev."""
    if not text:
        raise argparse.ArgumentTypeError("expected a folder, got ''")
    existing, missing = _nearest_existing(Path(text))
    _check_names(text, existing, missing)
    if not existing.is_dir():
        raise argparse.ArgumentTypeError(
            f"cannot write into {_shown(text)}: {str(existing)!r} is a file"
        )
    _probe(text, existing)
    return text


def trace_path(text: str) -> str:
    """A trace file that can be written, with a suffix :func:`rxspike.tracing.open_sink` knows
    (``.json``: Chrome trace, ``.jsonl``: JSON lines)."""
    output_path(text)
    if Path(text).suffix.lower() not in (".json", ".jsonl"):
        raise argparse.ArgumentTypeError(
            f"cannot write {text!r}: use a .json (Chrome trace) or .jsonl (JSON lines) suffix"
        )
    return text


def plot_path(text: str) -> str:
    """An image path that can be written, with a suffix matplotlib can write."""
    output_path(text)
    try:
        from matplotlib.figure import Figure
    except ImportError:  # reported when the plot is made, with the install hint
        return text
    formats = Figure().canvas.get_supported_filetypes()
    suffix = Path(text).suffix.lower().lstrip(".")
    if suffix not in formats:
        raise argparse.ArgumentTypeError(
            f"cannot write {text!r}: the suffix must be one of {', '.join(sorted(formats))}"
        )
    return text


def add_json_flags(parser: argparse.ArgumentParser, what: str) -> None:
    """``--json`` (print ``what`` as one JSON object on stdout) and ``--json-out FILE`` (write
    it to FILE, checked before any work), the same in every command and benchmark."""
    parser.add_argument(
        "--json", action="store_true", help=f"print {what} as one JSON object on stdout"
    )
    parser.add_argument(
        "--json-out", type=output_path, metavar="FILE", default=None, help=f"write {what} to FILE"
    )


def write_json(path: str, record: dict[str, Any]) -> None:
    """Write ``record`` as ``--json-out`` does (indented JSON), atomically."""
    atomic_write_text(path, json.dumps(record, indent=1) + "\n")


def emit_json(args: argparse.Namespace, record: dict[str, Any], text: str | None = None) -> None:
    """Write ``record`` to ``--json-out`` (:func:`write_json`); print it with ``--json`` (then
    the human-readable ``text`` goes to stderr, so that stdout holds only the JSON), else print
    ``text`` (default: one ``key: value`` line per entry of ``record``)."""
    if text is None:
        text = "\n".join(f"{key}: {value}" for key, value in record.items())
    if args.json_out is not None:
        write_json(args.json_out, record)
    if args.json:
        print(text, file=sys.stderr)
        print(json.dumps(record))
    else:
        print(text)
