"""The spiking function as a plain reactivex operator (no graph).

``messages.pipe(spiking_forward(g))`` maps every item, a tuple of Gaussian input messages (one
per input of ``g``, e.g. ``(q(s_{t-1}), q(u_t))``), to the Gaussian message of ``g``'s output:
the unscented transform evaluates ``g`` at all sigma points in one batched call, i.e. one run of
the event-driven simulator whose spikes are simulated for this item (nothing is cached between
items). Errors (a wrong number of messages, a flat or improper input, a failing simulation)
reach ``on_error`` and end the stream, as for any reactivex ``map``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from reactivex import Observable
from reactivex import operators as ops

from rxspike.approx import Unscented
from rxspike.approx.base import Approximation
from rxspike.errors import MessageError
from rxspike.gaussian import Gaussian
from rxspike.rules import nonlinear
from rxspike.spiking.function import SpikingFunction

__all__ = ["spiking_forward"]


def spiking_forward(
    function: SpikingFunction, method: Approximation | None = None
) -> Callable[[Observable[Sequence[Gaussian] | Gaussian]], Observable[Gaussian]]:
    """Operator: input messages in, the forward message of ``function``'s output out.

    Args:
        function: A built spiking function (:func:`~rxspike.spiking.build_spiking_function`).
        method: The approximation (default ``Unscented()``: alpha = 1, beta = 2, kappa = 0).

    Each item is a sequence of :class:`~rxspike.gaussian.Gaussian` messages in the order of
    ``function.input_sizes`` (a single Gaussian for a one-input function); the output item is a
    Gaussian of dimension ``function.dim_out`` in moment form.
    """
    ut = method if method is not None else Unscented()
    sizes = function.input_sizes

    def forward(item: Sequence[Gaussian] | Gaussian) -> Gaussian:
        messages = (item,) if isinstance(item, Gaussian) else tuple(item)
        if len(messages) != len(sizes) or not all(isinstance(m, Gaussian) for m in messages):
            raise MessageError(
                f"spiking_forward({function.name!r}): each item must be {len(sizes)} Gaussian "
                f"messages of dimensions {sizes}, got {item!r}"
            )
        dims = tuple(m.dim for m in messages)
        if dims != sizes:
            raise MessageError(
                f"spiking_forward({function.name!r}): message dimensions {dims}, expected {sizes}"
            )
        return nonlinear.forward(nonlinear.statistics(ut, function, messages, function.dim_out))

    return ops.map(forward)
