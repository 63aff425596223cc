"""Telling a Ctrl-C apart from a failure: numba (and other C code) may turn the
KeyboardInterrupt raised in it into another exception, with the interrupt as its cause or
context."""

from __future__ import annotations

__all__ = ["caused_by_interrupt"]


def caused_by_interrupt(exc: BaseException) -> bool:
    """Whether a KeyboardInterrupt is in the chain of causes and contexts of ``exc``."""
    seen: set[int] = set()
    stack: list[BaseException | None] = [exc]
    while stack:
        current = stack.pop()
        if current is None or id(current) in seen:
            continue
        if isinstance(current, KeyboardInterrupt):
            return True
        seen.add(id(current))
        stack += [current.__cause__, current.__context__]
    return False
