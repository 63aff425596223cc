"""Equality (branching) node ``f(x_1, ..., x_n) = prod_i delta(x_1 - x_i)``.

The outbound message on one edge is the product of the inbound messages on all the other edges
(see :meth:`rxspike.gaussian.Gaussian.__mul__` for how mixed forms, point masses, flat and
improper messages multiply: improper inputs are allowed, natural parameters add).
"""

from __future__ import annotations

from rxspike.errors import MessageError
from rxspike.gaussian import Gaussian

__all__ = ["outbound"]


def outbound(*messages: Gaussian) -> Gaussian:
    """Product of the given messages (the inbound messages on all *other* edges).

    Raises MessageError if no message is given or dimensions differ.
    """
    if not messages:
        raise MessageError("equality.outbound needs at least one inbound message")
    out = messages[0]
    for msg in messages[1:]:
        out = out * msg
    return out
