"""Addition node ``out = in1 + in2`` (all of dimension ``d``).

- ``out(m_in1, m_in2)``: distribution of the sum, ``N(m1 + m2, V1 + V2)``;
- ``in1(m_out, m_in2)``: ``N(m_out - m2, V_out + V2)``; ``in2`` symmetrically.

When one of the two messages has no moment form (partly flat or improper), the other one's
moments are used as a shift plus noise in canonical form (see
:func:`rxspike.rules.gaussian_node.convolve`). A flat operand gives a flat result. If neither
message has a moment form (and neither is flat) MessageError is raised.
"""

from __future__ import annotations

from rxspike.errors import MessageError
from rxspike.gaussian import Gaussian
from rxspike.rules.gaussian_node import convolve

__all__ = ["in1", "in2", "out"]


def _negate(msg: Gaussian) -> Gaussian:
    """Message of ``-x`` for ``x ~ msg`` (same covariance / precision)."""
    if msg.is_flat:
        return msg
    if msg.has_moments:
        return Gaussian.from_moments(-msg.mean, msg.cov, validate=False)
    return Gaussian.from_canonical(-msg.xi, msg.precision, validate=False)


def _sum(p: Gaussian, q: Gaussian, what: str) -> Gaussian:
    if p.dim != q.dim:
        raise MessageError(f"addition.{what}: message dimensions differ ({p.dim} and {q.dim})")
    if p.is_flat or q.is_flat:
        return Gaussian.flat(p.dim)
    if p.has_moments:
        return convolve(q, p.cov, p.mean)
    if q.has_moments:
        return convolve(p, q.cov, q.mean)
    raise MessageError(
        f"addition.{what}: neither inbound message has a moment form (both partly flat or "
        f"improper); the message is not representable"
    )


def out(m_in1: Gaussian, m_in2: Gaussian) -> Gaussian:
    """Message toward ``out`` = distribution of ``in1 + in2``."""
    return _sum(m_in1, m_in2, "out")


def in1(m_out: Gaussian, m_in2: Gaussian) -> Gaussian:
    """Message toward ``in1`` = distribution of ``out - in2``."""
    return _sum(m_out, _negate(m_in2), "in1")


def in2(m_out: Gaussian, m_in1: Gaussian) -> Gaussian:
    """Message toward ``in2`` = distribution of ``out - in1``."""
    return _sum(m_out, _negate(m_in1), "in2")
