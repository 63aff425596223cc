"""matplotlib, as an optional dependency (the ``plot`` extra)."""

from __future__ import annotations

from os import PathLike
from pathlib import Path
from typing import Any

from rxspike._atomic import atomic_open

__all__ = ["figure", "save_figure"]


def figure(**kwargs: Any) -> Any:
    """A new ``matplotlib.figure.Figure(**kwargs)`` (no pyplot, no display needed).

    Raises:
        ImportError: matplotlib is missing; the message says how to install it.
    """
    try:
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise ImportError(
            "plotting needs matplotlib: install it with `pip install rxspike[plot]`"
        ) from exc
    return Figure(**kwargs)


def save_figure(fig: Any, path: str | PathLike[str]) -> None:
    """``fig.savefig`` into ``path`` atomically; the format is the path's suffix (``.png``,
    ``.svg``, ``.pdf``...; matplotlib's default without one)."""
    suffix = Path(path).suffix.lstrip(".").lower()
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, format=suffix or None)
