"""Cached index layout of a delta node's stacked inputs (shared by the approximations)."""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["block_layout"]


@functools.lru_cache(maxsize=64)
def block_layout(
    sizes: tuple[int, ...],
) -> tuple[np.ndarray, np.ndarray, tuple[slice, ...], np.ndarray, np.ndarray]:
    """Cached, read-only layout arrays for input sizes ``(d_1, ..., d_N)`` (``d = sum``):
    the ``(N, d)`` 0/1 membership matrix, the ``(d,)`` block index of every stacked coordinate,
    the blocks' slices, the ``(2d+1,)`` owner of the unscented factor rows (block index, then
    ``-1``) and ``(2d+1,)`` unit signs."""
    index = np.repeat(np.arange(len(sizes)), sizes)
    member = (index[None, :] == np.arange(len(sizes))[:, None]).astype(float)
    ends = np.cumsum(sizes)
    slices = tuple(slice(int(e - s), int(e)) for s, e in zip(sizes, ends, strict=True))
    owner = np.concatenate([index, np.full(index.shape[0] + 1, -1)])
    signs = np.ones(owner.shape[0])
    for arr in (index, member, owner, signs):
        arr.flags.writeable = False
    return member, index, slices, owner, signs
