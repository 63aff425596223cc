"""What the NIR export and import share: the format tag, the population node names, and the
import of the optional ``nir`` package."""

from __future__ import annotations

from typing import Any

__all__ = ["FORMAT", "METADATA_KEY", "node_name", "require_nir"]

FORMAT = "rxspike-nir/1"
"""Value of ``format`` in a graph's ``rxspike`` metadata."""

METADATA_KEY = "rxspike"
"""The graph metadata key that holds rxspike's JSON description."""


def node_name(population: str) -> str:
    """The NIR node name of a population: ``gravity[0]`` -> ``gravity_0``."""
    return population.replace("[", "_").replace("]", "")


def require_nir() -> Any:
    """The ``nir`` module, or an ImportError saying how to install it."""
    try:
        import nir
    except ImportError as exc:
        raise ImportError("NIR files need the `nir` package: pip install 'rxspike[nir]'") from exc
    return nir
