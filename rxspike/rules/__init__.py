"""Pure sum-product rules for Gaussian messages, one module per node type.

Every rule is a plain function of :class:`~rxspike.gaussian.Gaussian` messages and node
parameters (numpy arrays) that returns a Gaussian message; no streams are involved. Rules assume
their parameters were validated once (use :func:`rxspike.linalg.as_matrix`,
:func:`~rxspike.linalg.as_vector` and :func:`~rxspike.linalg.as_covariance` at node
construction) and build results with ``validate=False``.

Modules and their outbound functions:

- :mod:`~rxspike.rules.equality`: ``outbound(*messages)``
- :mod:`~rxspike.rules.gaussian_node` (``out ~ N(in, Sigma)``): ``forward``, ``backward``
- :mod:`~rxspike.rules.linear` (``out = A in + b``): ``forward``, ``backward``
- :mod:`~rxspike.rules.linear_gaussian` (``out ~ N(A in + b, Q)``): ``forward``, ``backward``
- :mod:`~rxspike.rules.addition` (``out = in1 + in2``): ``out``, ``in1``, ``in2``
- :mod:`~rxspike.rules.nonlinear` (``out = f(in_0, ...)``, by an approximation):
  ``statistics``, ``forward``, ``backward``, ``inverse``, ``energy``
- :mod:`~rxspike.rules.energy`: the free-energy terms ``(U, H)`` of each node type
"""

from __future__ import annotations

from rxspike.rules import (
    addition,
    energy,
    equality,
    gaussian_node,
    linear,
    linear_gaussian,
    nonlinear,
)

__all__ = [
    "addition",
    "energy",
    "equality",
    "gaussian_node",
    "linear",
    "linear_gaussian",
    "nonlinear",
]
