"""Equality (branching) node ``f(x_1, ..., x_n) = prod_i delta(x_1 - x_i)``.

The outbound message on one edge is the product of the inbound messages on all the other edges
(see :meth:`rxspike.gaussian.Gaussian.__mul__` for how mixed forms, point masses, flat and
improper messages multiply: improper inputs are allowed, natural parameters add).
"""

from __future__ import annotations

from collections.abc import Sequence

from rxspike.errors import MessageError
from rxspike.gaussian import Gaussian

__all__ = ["leave_one_out", "outbound"]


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


def leave_one_out(messages: Sequence[Gaussian]) -> list[Gaussian]:
    """For inbound messages ``mu_0..mu_{n-1}``, return ``[prod_{j != i} mu_j for i in range(n)]``.

    Uses prefix and suffix products: ``3n - 6`` products for ``n >= 3`` instead of ``n (n - 2)``.
    With a single message, the only outbound message is flat.
    """
    n = len(messages)
    if n == 0:
        raise MessageError("equality.leave_one_out needs at least one inbound message")
    if n == 1:
        return [Gaussian.flat(messages[0].dim)]
    prefix = [messages[0]]  # prefix[i] = mu_0 * ... * mu_i
    for msg in messages[1:-1]:
        prefix.append(prefix[-1] * msg)
    suffix = [messages[-1]]  # suffix[k] = mu_{n-1-k} * ... * mu_{n-1}
    for msg in reversed(messages[1:-1]):
        suffix.append(suffix[-1] * msg)
    out = [suffix[n - 2]]
    for i in range(1, n - 1):
        out.append(prefix[i - 1] * suffix[n - 2 - i])
    out.append(prefix[n - 2])
    return out
