"""Prior node ``f(out) = N(out; m, V)``: its only outbound message is the prior itself."""

from __future__ import annotations

from typing import Any

from rxspike.errors import MessageError
from rxspike.gaussian import Gaussian

__all__ = ["out"]


def out(mean: Gaussian | Any, cov: Any = None, *, name: str = "prior") -> Gaussian:
    """The prior message, from a :class:`Gaussian` or from ``mean`` ``(d,)`` and ``cov``
    ``(d, d)`` (validated; a MessageError names the prior node ``name`` and the failed check)."""
    if isinstance(mean, Gaussian):
        if cov is not None:
            raise MessageError(f"prior {name!r}: pass either a Gaussian or (mean, cov), not both")
        return mean
    if cov is None:
        raise MessageError(f"prior {name!r}: a covariance is required with a mean")
    try:
        return Gaussian(mean, cov)
    except MessageError as exc:
        raise MessageError(f"prior {name!r}: {exc}") from None
