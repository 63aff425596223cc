"""The spiking function as a plain reactivex operator (no graph).

``messages.pipe(spiking_forward(g))`` maps every item, a tuple of Gaussian input messages (one
per input of ``g``, e.g. ``(q(s_{t-1}), q(u_t))``), to the Gaussian message of ``g``'s output:
the unscented transform evaluates ``g`` at all sigma points in one batched call, i.e. one run of
the event-driven simulator whose spikes are simulated for this item (nothing is cached between
items). Errors (a wrong number of messages, a flat or improper input, a failing simulation)
reach ``on_error`` and end the stream, as for any reactivex ``map`` (``errors="terminate"``);
with ``errors="skip"`` the operator is a stateless map that skips a failed item: nothing is
emitted for it, ``on_fault(index, error)`` is told (``index`` counts the items from 0), and the
next item is mapped as usual.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import reactivex
from reactivex import Observable, abc
from reactivex import operators as ops

from rxspike.approx import Unscented
from rxspike.approx.base import Approximation
from rxspike.errors import MessageError
from rxspike.gaussian import Gaussian
from rxspike.rules import nonlinear
from rxspike.spiking.function import SpikingFunction

__all__ = ["spiking_forward"]


def spiking_forward(
    function: SpikingFunction,
    method: Approximation | None = None,
    *,
    errors: str = "terminate",
    on_fault: Callable[[int, Exception], None] | None = None,
) -> Callable[[Observable[Sequence[Gaussian] | Gaussian]], Observable[Gaussian]]:
    """Operator: input messages in, the forward message of ``function``'s output out.

    Args:
        function: A built spiking function (:func:`~rxspike.spiking.build_spiking_function`).
        method: The approximation (default ``Unscented()``: alpha = 1, beta = 2, kappa = 0).
        errors: ``"terminate"`` (a failed item ends the stream) or ``"skip"`` (it is skipped and
            reported to ``on_fault``; see the module docstring).
        on_fault: ``on_fault(index, error)`` for each skipped item.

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

    if errors == "terminate":
        return ops.map(forward)
    if errors != "skip":
        raise MessageError(f"spiking_forward: errors must be 'terminate' or 'skip', got {errors!r}")

    def skipping(source: Observable[Sequence[Gaussian] | Gaussian]) -> Observable[Gaussian]:
        def subscribe(
            observer: abc.ObserverBase[Gaussian], scheduler: abc.SchedulerBase | None = None
        ) -> abc.DisposableBase:
            index = 0

            def on_next(item: Sequence[Gaussian] | Gaussian) -> None:
                nonlocal index
                index += 1
                try:
                    message = forward(item)
                except Exception as exc:
                    if on_fault is not None:
                        on_fault(index - 1, exc)
                    return
                observer.on_next(message)

            return source.subscribe(
                on_next, observer.on_error, observer.on_completed, scheduler=scheduler
            )

        return reactivex.create(subscribe)

    return skipping
