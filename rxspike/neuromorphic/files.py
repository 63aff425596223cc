"""NIR files: atomic writes, and reads whose every failure names the file."""

from __future__ import annotations

import os
import tempfile
from os import PathLike
from pathlib import Path
from typing import Any

from rxspike._npz import describe_file
from rxspike.errors import BuildError
from rxspike.neuromorphic.export import to_nir
from rxspike.neuromorphic.importer import from_nir
from rxspike.neuromorphic.layout import require_nir
from rxspike.spiking.function import SpikingFunction

__all__ = ["load_nir_function", "read_nir", "save_nir_function", "write_nir"]


def write_nir(graph: Any, path: str | PathLike[str]) -> None:
    """Write ``graph`` to ``path`` (HDF5, ``nir.write``) through a temporary file in the same
    folder and a rename, so a reader never sees half a file."""
    nir = require_nir()
    target = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    try:
        nir.write(tmp, graph)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_nir(path: str | PathLike[str]) -> Any:
    """The :class:`nir.NIRGraph` in ``path``.

    Raises:
        BuildError: the file is missing, not HDF5, or not a NIR graph nir can build (names the
            file and says why).
    """
    nir = require_nir()

    try:
        kind = describe_file(path)
    except OSError as exc:
        raise BuildError(f"{path}: cannot read it ({exc.strerror or exc})") from exc
    if kind != "an HDF5 file":
        raise BuildError(f"{path}: not a NIR graph (.nir, an HDF5 file): it is {kind}")
    try:
        return nir.read(path)
    except (
        OSError, ValueError, KeyError, TypeError, AttributeError, AssertionError, RuntimeError
    ) as exc:  # h5py reports a damaged file's structure as a RuntimeError
        raise BuildError(f"{path}: not a readable NIR graph ({type(exc).__name__}: {exc})") from exc


def save_nir_function(sf: SpikingFunction, path: str | PathLike[str]) -> None:
    """Export ``sf`` (:func:`rxspike.neuromorphic.to_nir`) and write it to ``path``."""
    write_nir(to_nir(sf), path)


def load_nir_function(path: str | PathLike[str]) -> SpikingFunction:
    """The spiking function of the NIR file ``path`` (:func:`rxspike.neuromorphic.from_nir`);
    every error names the file."""
    return from_nir(read_nir(path), where=str(path))
