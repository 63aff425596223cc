"""Argument types shared by the command-line subcommands."""

from __future__ import annotations

import argparse

__all__ = ["non_negative_int", "plot_path"]


def non_negative_int(text: str) -> int:
    """An integer >= 0 (seeds, counts); argparse reports anything else as a usage error."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {value}")
    return value


def plot_path(text: str) -> str:
    """An image path whose suffix matplotlib can write (checked before any work is done)."""
    from pathlib import Path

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
