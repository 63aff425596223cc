"""Values derived from read-only parameter arrays, kept exactly as long as those arrays live.

A node freezes (makes read-only) the parameter arrays it validated, so that what is computed from
them once (``Q^-1``, ``A^T Q^-1``, the fact that they were validated) holds for good. A
:class:`Derived` table remembers such a value under the identities of its arrays and holds the
arrays only weakly: when one of them is garbage collected (its graph was disposed), its entries go
with it. So the table never keeps a disposed graph's parameters alive, and its size is that of the
live parameters, however many distinct ones come and go. Slice-template copies share their
template's arrays, and with them the entries.

A value must not refer to its own arrays (a view of one, a tuple holding one): that would keep
them alive and the entry forever.
"""

from __future__ import annotations

import weakref
from typing import Any

import numpy as np

# dimensions up to which a module-level table shares one constant array per dimension (zeros,
# the flat message): ~0.7 MB for all of them; larger ones are made per use
SHARED_DIM = 64


class Derived:
    """A table ``(array[, array]) -> value`` for read-only arrays; an entry is dropped when one
    of its arrays is deallocated (its weak reference's callback runs before the array's id can
    be reused, so an entry's key of ids names exactly its arrays)."""

    __slots__ = ("_entries",)

    def __init__(self) -> None:
        self._entries: dict[tuple[int, int], tuple[tuple[weakref.ref[np.ndarray], ...], Any]] = {}

    def __len__(self) -> int:
        return len(self._entries)

    def get(self, first: np.ndarray, second: np.ndarray | None = None, default: Any = None) -> Any:
        """The value stored for these arrays (``second`` None: for ``first`` alone), else
        ``default``."""
        entry = self._entries.get((id(first), id(second)))
        return default if entry is None else entry[1]

    def put(self, value: Any, first: np.ndarray, second: np.ndarray | None = None) -> Any:
        """Store ``value`` for the read-only ``first`` (and ``second``) until one of them is
        collected; returns ``value``. Writable arrays could change under it: ValueError."""
        arrays = (first,) if second is None else (first, second)
        if any(array.flags.writeable for array in arrays):
            raise ValueError("Derived.put: the arrays must be read-only")
        key = (id(first), id(second))
        entries = self._entries

        def drop(_ref: weakref.ref[np.ndarray], key: tuple[int, int] = key) -> None:
            entries.pop(key, None)

        entries[key] = (tuple(weakref.ref(array, drop) for array in arrays), value)
        return value
