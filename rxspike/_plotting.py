"""matplotlib, as an optional dependency (the ``plot`` extra)."""

from __future__ import annotations

from typing import Any

__all__ = ["figure"]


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
