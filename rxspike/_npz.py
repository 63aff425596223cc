"""Saving arrays as ``.npz`` at exactly the path the user gave (no pickle, ever)."""

from __future__ import annotations

from os import PathLike
from pathlib import Path

import numpy as np

__all__ = ["save_npz"]


def save_npz(path: str | PathLike, **arrays: object) -> None:
    """``np.savez`` into ``path`` itself: numpy appends ``.npz`` to a bare file name, which
    would make ``np.load(path)`` of the same name fail; writing through a file handle does not.
    Object arrays are refused (they would need pickle to load)."""
    for name, value in arrays.items():
        if np.asarray(value).dtype == object:
            raise ValueError(f"save_npz: array {name!r} has dtype object (would need pickle)")
    with Path(path).open("wb") as handle:
        np.savez(handle, **arrays)
