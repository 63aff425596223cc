"""The paper's spiking realisation of the Mountain Car transition g(s, u).

Only a configuration of the generic builder (:mod:`rxspike.spiking.function`): three terms in a
one-dimensional sum space (the velocity increment ``dv``), summed as the paper's g::

    dv = F_g(x) + F_f(v) + F_a(u)
    g(s, u) = [x + v + dv, v + dv]      (linear = [[1, 1, 0], [0, 1, 0]], combine = [[1], [1]])

Populations (paper, section 4.2): F_g by two populations of ``N_g = 300`` selected by the sign
of ``x``, F_f by ``N_f = 100``, F_a by ``N_a = 100`` with ``F_lim = 0.04``. Default domains (see
docs/spiking-node.md for the reasoning):

====================  ================  ==============================================
term                  domain            beyond the domain (inputs are clipped)
====================  ================  ==============================================
F_g, x >= 0           [0, 1.2]          F_g(1.2) = -0.0270 (true F_g(1.5) = -0.0327)
F_g, x < 0            [-2, 0]           F_g(-2) = 0.15 (linear growth is cut off)
F_f                   [-0.4, 0.4]       -0.1 * clip(v)
F_a                   [-3, 3]           F_lim tanh(+-3) = +-0.0398 (true limit 0.04)
====================  ================  ==============================================

The x >= 0 gravity population decodes F_g minus its mean (4x smaller error). The network form's
output population (``N_out``, default 100) represents dv on the range of the summed terms.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rxspike.mountain_car.physics import (
    ENGINE_FORCE_LIMIT,
    engine_force,
    friction_force,
    gravity_force,
)
from rxspike.nef import LIFParams
from rxspike.spiking.function import (
    OutputPopulation,
    Piece,
    Readout,
    SpikingFunction,
    SpikingFunctionSpec,
    Term,
    build_spiking_function,
)

__all__ = [
    "ENGINE_DOMAIN",
    "FRICTION_DOMAIN",
    "GRAVITY_NEGATIVE_DOMAIN",
    "GRAVITY_POSITIVE_DOMAIN",
    "build_mountain_car",
    "mountain_car_spec",
]

GRAVITY_POSITIVE_DOMAIN = (0.0, 1.2)
"""``(low, high)`` of the position ``x`` the ``x >= 0`` gravity population represents."""
GRAVITY_NEGATIVE_DOMAIN = (-2.0, 0.0)
"""``(low, high)`` of the position ``x`` the ``x < 0`` gravity population represents."""
FRICTION_DOMAIN = (-0.4, 0.4)
"""``(low, high)`` of the velocity ``v`` (position per step) the friction population represents."""
ENGINE_DOMAIN = (-3.0, 3.0)
"""``(low, high)`` of the control ``u`` the engine population represents."""


def mountain_car_spec(
    *,
    n_gravity: int = 300,
    n_friction: int = 100,
    n_engine: int = 100,
    n_output: int = 100,
    force_limit: float = ENGINE_FORCE_LIMIT,
    gravity_positive: tuple[float, float] = GRAVITY_POSITIVE_DOMAIN,
    gravity_negative: tuple[float, float] = GRAVITY_NEGATIVE_DOMAIN,
    friction: tuple[float, float] = FRICTION_DOMAIN,
    engine: tuple[float, float] = ENGINE_DOMAIN,
    readout: Readout | None = None,
    tau_ref: float = LIFParams().tau_ref,
) -> SpikingFunctionSpec:
    """Spec of the spiking g for inputs ``(s, u)`` with ``s = (x, v)`` (sizes ``(2, 1)``).

    Population sizes default to the paper's; domains to the table in the module docstring.
    The gravity piece for ``x >= 0`` is listed first, so ``x = 0`` uses it (F_g is continuous
    there: both give -0.05). ``tau_ref`` is every population's refractory period (s);
    ``tau_ref=0`` gives a function NIR can represent exactly (docs/neuromorphic.md).
    """
    terms = (
        Term(
            name="gravity",
            inputs=(0,),
            function=lambda x: gravity_force(x[:, 0]),
            pieces=(
                Piece(gravity_positive, n_gravity, remove_mean=True),
                Piece(gravity_negative, n_gravity),
            ),
        ),
        Term("friction", (1,), lambda v: friction_force(v[:, 0]), (Piece(friction, n_friction),)),
        Term(
            "engine",
            (2,),
            lambda u: engine_force(u[:, 0], force_limit),
            (Piece(engine, n_engine),),
        ),
    )
    return SpikingFunctionSpec(
        input_sizes=(2, 1),
        terms=terms,
        combine=np.array([[1.0], [1.0]]),
        linear=np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 0.0]]),
        output=OutputPopulation(n_output),
        readout=Readout() if readout is None else readout,
        lif=LIFParams(tau_ref=tau_ref),
        name="mountain car g",
    )


def build_mountain_car(
    seed: int | None = 0, *, form: str = "network", backend: str = "auto", **spec_options: Any
) -> SpikingFunction:
    """Build the spiking g (``spec_options`` go to :func:`mountain_car_spec`).

    Returns a batched :class:`~rxspike.spiking.function.SpikingFunction`: ``g(s, u)`` with
    ``s`` ``(n, 2)`` and ``u`` ``(n, 1)`` returns the next states ``(n, 2)``.
    """
    return build_spiking_function(
        mountain_car_spec(**spec_options), seed, form=form, backend=backend
    )
