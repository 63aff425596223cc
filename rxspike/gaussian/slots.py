"""Message slots: a :class:`~rxspike.gaussian.Gaussian` in the flat float64 layout of
:mod:`rxspike._kernels` (``[kind, mom, can, native, m, V, xi, W]``), and one kernel rule run
on messages (:func:`_apply`). A message a kernel makes lives in a slot of a read-only arena
(``Gaussian._arena``, ``_base``) and makes its arrays as views of it on first use."""

from __future__ import annotations

from typing import Any

import numpy as np

from rxspike import _kernels as K
from rxspike.gaussian.forms import _PENDING, _POINT, _REGULAR, Gaussian

__all__: list[str] = []


def _load(arena: np.ndarray, base: int, g: Gaussian) -> None:
    """Write ``g``'s stored forms and flags into the slot at ``base`` of ``arena`` (the layout
    of :mod:`rxspike._kernels`); a message that lives in a slot is copied as one block."""
    d = g._d
    src = g._arena
    if src is not None:
        n = 4 + 2 * d + 2 * d * d
        start = g._base
        arena[base : base + n] = src[start : start + n]
        return
    flag = g._flag
    start = base + 4
    if flag == _POINT and g._Va is not None and g._mom is True:  # observed data: zero V
        arena[base : base + 4] = _POINT_HEADER
        arena[start : start + d] = g._ma
        arena[start + d : start + d + d * d] = 0.0
        return
    arena[base] = g._kind() if flag is None else flag
    V = g._Va
    if V is not None:
        arena[start : start + d] = g._ma
        arena[start + d : start + d + d * d] = V.ravel()
        arena[base + 1] = 1.0
    else:
        arena[base + 1] = -1.0 if g._mom is False else 0.0
    start += d + d * d
    W = g._Wa
    if W is not None:
        arena[start : start + d] = g._xia
        arena[start + d : start + d + d * d] = W.ravel()
        arena[base + 2] = 1.0
    else:
        arena[base + 2] = -1.0 if g._can is False else 0.0
    arena[base + 3] = 1.0 if g._native_moments else 0.0


def _view(arena: np.ndarray, base: int, d: int) -> Gaussian:
    """The message in the slot at ``base`` of the read-only ``arena`` (its flags from the
    slot's header); its forms' arrays are views of the slot, made on first use."""
    g = object.__new__(Gaussian)
    g._d, g._arena, g._base = d, arena, base
    _decode(g)
    return g


class _Unread(Gaussian):
    """A message in a slot whose flags are not read yet (:func:`_unread_view`): the first read
    of an unset slot decodes the header (:func:`_view`'s work) and makes it a plain
    :class:`Gaussian`, so only messages of this class pay for the lookup hook."""

    __slots__ = ()

    def __getattr__(self, name: str) -> Any:
        if name == "_arena" or name not in _DECODED:
            raise AttributeError(f"'Gaussian' object has no attribute {name!r}")
        _read(self)
        return getattr(self, name)

    def __reduce_ex__(self, protocol: Any) -> Any:  # copy and pickle see a plain Gaussian
        _read(self)
        return self.__reduce_ex__(protocol)


def _read(g: Gaussian) -> None:
    """Decode an :class:`_Unread` message and make it a plain :class:`Gaussian`."""
    _decode(g)
    object.__setattr__(g, "__class__", Gaussian)


_DECODED = frozenset(Gaussian.__slots__) - {"_d", "_base", "_arena"}


def _unread_view(arena: np.ndarray, base: int, d: int) -> Gaussian:
    """:func:`_view` of a message that may never be read (one that only node interfaces
    receive): its dimension and slot only, the rest decoded on first read. Loading it into
    another arena is a block copy either way."""
    g = object.__new__(_Unread)
    g._d, g._arena, g._base = d, arena, base
    return g


def _decode(g: Gaussian) -> None:
    """Set the flags of a message in a slot from the slot's header."""
    arena = g._arena
    assert arena is not None  # a message in a slot
    base = g._base
    kind, mom, can, native = arena[base : base + 4].tolist()
    g._L = None
    if mom == 1.0:
        g._ma = g._Va = _PENDING
        g._mom = g._proper = True
    else:
        g._ma = g._Va = None
        g._mom = None if mom == 0.0 else False
        g._proper = True if kind != _REGULAR else None
    if can == 1.0:
        g._xia = g._Wa = _PENDING
        g._can = True
    else:
        g._xia = g._Wa = None
        g._can = None if can == 0.0 else False
    g._native_moments = native == 1.0
    g._flag = int(kind)


_POINT_HEADER = np.array([_POINT, 1.0, -1.0, 1.0])  # a point mass's slot header
_NONE = np.zeros(0)
_NONE.setflags(write=False)
_NO_PARAMS = np.zeros(1)
_NO_PARAMS.setflags(write=False)


def _convert(g: Gaussian, want: int) -> bool | None:
    """Make the form ``want`` (``K.MOM``, ``K.CAN``) of ``g``, a message in a slot, by the
    kernel: whether it exists, the message then living in a new slot that holds both forms
    (or in its own, where a rule that read it made the form there already); None where numpy
    decides (nothing changed)."""
    arena = g._arena
    assert arena is not None  # a message in a slot
    if arena[g._base + want] == 1.0:  # made there already (by a rule that read the message)
        _decode(g)
        return True
    d = g._d
    out = np.empty(4 + 2 * d + 2 * d * d)
    done = K.convert(out, arena, g._base, d, want)
    if done == -1:
        return None
    if done == 0:
        if want == K.MOM:
            g._mom = False
        else:
            g._can = False
        return False
    out.setflags(write=False)
    g._base = 0  # (before the arena: a message with an arena has its base)
    g._arena = out
    _decode(g)
    return True


def _apply(
    op: int,
    a: Gaussian,
    b: Gaussian | None,
    d_out: int,
    params: np.ndarray = _NO_PARAMS,
    p: int = 0,
    flags: int = 0,
) -> Gaussian | None:
    """The kernel rule ``op`` of :mod:`rxspike._kernels` on the message ``a`` (and ``b``: the
    product's or the sum's second message), with a node's read-only parameters ``params[p:]``
    (:func:`rxspike._kernels.apply`): the message of dimension ``d_out`` it makes, or None
    where the kernel defers (the numpy rule decides). The result lives in a slot of a new,
    read-only arena: its arrays are views of it."""
    d = a._d
    size = 4 + 2 * d + 2 * d * d
    arena = np.empty(2 * size + 4 + 2 * d_out + 2 * d_out * d_out)
    # a message in a slot is copied by the kernel; any other is written into its slot of
    # ``arena`` here, and that slot becomes its own once the rule succeeded
    slot_a, base_a = a._arena, 0
    if slot_a is None:
        _load(arena, 0, a)
        slot_a = _NONE
    else:
        base_a = a._base
    slot_b: np.ndarray = _NONE
    base_b = 0
    if b is not None:
        if b._arena is None:
            _load(arena, size, b)
        else:
            slot_b, base_b = b._arena, b._base
    if not K.apply(op, arena, slot_a, base_a, slot_b, base_b, d, d_out, p, flags, params):
        return None
    arena.setflags(write=False)
    if slot_a is _NONE:
        a._base = 0  # (before the arena: a message with an arena has its base)
        a._arena = arena
    if b is not None and slot_b is _NONE:
        b._base = size
        b._arena = arena
    return _view(arena, 2 * size, d_out)
