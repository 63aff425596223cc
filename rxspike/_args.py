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
from pathlib import Path
from typing import Any

from rxspike._atomic import atomic_write_text

__all__ = [
    "add_json_flags",
    "emit_json",
    "non_negative_float",
    "non_negative_int",
    "output_path",
    "plot_path",
    "positive_float",
    "positive_int",
    "trace_path",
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


def output_path(text: str) -> str:
    """A file path that can be written: not a directory, in an existing writable directory."""
    path = Path(text)
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"cannot write {text!r}: it is a directory")
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(f"cannot write {text!r}: no directory {str(parent)!r}")
    if not os.access(parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise argparse.ArgumentTypeError(f"cannot write {text!r}: permission denied")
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


def emit_json(args: argparse.Namespace, record: dict[str, Any], text: str | None = None) -> None:
    """Write ``record`` to ``--json-out``; print it with ``--json`` (then the human-readable
    ``text`` goes to stderr, so that stdout holds only the JSON), else print ``text`` (default:
    one ``key: value`` line per entry of ``record``)."""
    if text is None:
        text = "\n".join(f"{key}: {value}" for key, value in record.items())
    if args.json_out is not None:
        atomic_write_text(args.json_out, json.dumps(record, indent=1) + "\n")
    if args.json:
        print(text, file=sys.stderr)
        print(json.dumps(record))
    else:
        print(text)
