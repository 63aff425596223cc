"""Atomic file writes: a temporary file in the target's folder, then ``os.replace``.

A process killed while writing leaves either the old file or the new one, never half of one
(``os.replace`` is atomic on POSIX within one file system, hence the temporary file next to
the target). Append-only files (sweep rows, traces) are written a whole line at a time instead;
their readers drop a torn last line with a warning.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from os import PathLike
from pathlib import Path
from typing import IO, Any

__all__ = ["atomic_open", "atomic_write_text"]


@contextlib.contextmanager
def atomic_open(path: str | PathLike[str], mode: str = "w", **options: Any) -> Iterator[IO[Any]]:
    """Open a temporary file next to ``path`` for writing (``mode`` ``"w"`` or ``"wb"``, the
    ``options`` of :func:`open`); on a clean exit it is flushed, synced and renamed to
    ``path``, on an exception it is removed and ``path`` is left as it was."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open: mode must be 'w' or 'wb', got {mode!r}")
    target = Path(path)
    # the name shortened, so that a target name near the file system's limit still has a
    # temporary name within it
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name[:64]}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode, **options) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_open`)."""
    with atomic_open(path, "w", encoding="utf-8") as fh:
        fh.write(text)


def _read_umask() -> int:
    """The process's umask, read once at import (``os.umask`` can only be read by setting
    it, which is not thread-safe): ``mkstemp`` creates files 0600, and a written file gets
    the mode ``open`` would give it."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _read_umask()
