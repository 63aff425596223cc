"""Stream-composition API: reactivex operators (``Observable -> Observable``) for inference.

Example::

    posteriors = observations.pipe(kalman_filter(A, Q, C, R, prior))
    posteriors.subscribe(lambda q: print(q.mean))
    ukf = observations.pipe(nonlinear_filter(f, Q, h, R, prior))   # unscented Kalman filter

Each subscription builds its own graph (one time slice for the filter), so independent
subscribers do not share state; disposing the subscription disposes that graph. Errors of the
source stream, bad observations (MessageError) and failing rules (RuleError) reach ``on_error``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import reactivex
from reactivex import Observable, abc
from reactivex.disposable import CompositeDisposable, Disposable

from rxspike.approx.base import Approximation
from rxspike.errors import MessageError
from rxspike.gaussian import Gaussian
from rxspike.inference import FilterSlice, NonlinearFilterSlice, _model, smooth

__all__ = ["kalman_filter", "kalman_smoother", "nonlinear_filter", "rts_smoother"]


def _slice_operator(
    make: Callable[[], Any], step: Callable[[Any, int, Any], Gaussian]
) -> Callable[[Observable[Any]], Observable[Gaussian]]:
    """Operator running ``step(slice, t, observation)`` on a slice built per subscription."""

    def operator(source: Observable[Any]) -> Observable[Gaussian]:
        def subscribe(
            observer: abc.ObserverBase[Gaussian], scheduler: abc.SchedulerBase | None = None
        ) -> abc.DisposableBase:
            filt = make()
            stopped = False
            count = 0

            def on_next(observation: Any) -> None:
                nonlocal stopped, count
                if stopped:
                    return
                try:
                    posterior = step(filt, count, observation)
                except Exception as exc:
                    stopped = True
                    filt.dispose()
                    observer.on_error(exc)
                    return
                count += 1
                observer.on_next(posterior)

            def on_error(error: Exception) -> None:
                filt.dispose()
                observer.on_error(error)

            def on_completed() -> None:
                filt.dispose()
                observer.on_completed()

            upstream = source.subscribe(on_next, on_error, on_completed, scheduler=scheduler)
            return CompositeDisposable(upstream, Disposable(filt.dispose))

        return reactivex.create(subscribe)

    return operator


def kalman_filter(
    A: Any, Q: Any, C: Any, R: Any, prior: Gaussian
) -> Callable[[Observable[Any]], Observable[Gaussian]]:
    """Operator emitting the filtered posterior ``p(x_t | y_1..t)`` for every observation.

    Model: ``x_t ~ N(A x_{t-1}, Q)``, ``y_t ~ N(C x_t, R)``, ``x_0 ~ prior``. Observations are
    arrays ``(k,)`` (scalars for ``k = 1``) or None (missing: the prediction is emitted). One
    reactive time slice is built per subscription; each observation is one batch wave.
    """
    _model(A, Q, C, R, prior)
    return _slice_operator(lambda: FilterSlice(A, Q, C, R, prior), lambda filt, _t, y: filt.step(y))


def nonlinear_filter(
    f: Callable[..., np.ndarray],
    Q: Any,
    h: Callable[..., np.ndarray] | Any,
    R: Any,
    prior: Gaussian,
    *,
    method: Approximation | None = None,
    controls: Sequence[Any] | None = None,
) -> Callable[[Observable[Any]], Observable[Gaussian]]:
    """Operator emitting the filtered posterior of a nonlinear state-space model per observation.

    Model: ``x_t ~ N(f(x_{t-1}, u_t), Q)`` (``f(x_{t-1})`` without controls),
    ``y_t ~ N(h(x_t), R)`` for a callable ``h``, or ``N(C x_t, R)`` for a matrix ``h = C``;
    ``x_0 ~ prior``. ``f`` and ``h`` follow the calling protocol of :mod:`rxspike.approx.base`
    (batched if ``f.batched``). Shapes: state ``d`` (``prior.dim``), ``Q`` ``(d, d)``, ``R``
    ``(k, k)``, observations ``(k,)`` or None (missing: the prediction is emitted).

    Args:
        method: ``Unscented()`` (default, alpha=1, beta=2, kappa=0: the unscented Kalman filter)
            or ``Linearization()`` (the extended Kalman filter).
        controls: Optional sequence of ``u_1, u_2, ...``, one per observation: arrays ``(c,)``
            (known controls, point masses) or Gaussians (uncertain controls). When given, ``f``
            takes ``(x, u)``; a stream longer than ``controls`` ends with a MessageError.

    One reactive time slice (:class:`~rxspike.inference.NonlinearFilterSlice`) is built per
    subscription, not per step; each observation is one batch wave in which ``f`` and ``h`` are
    evaluated once each. A failing ``f`` or ``h`` reaches ``on_error`` as a RuleError naming the
    node (``'x.g'`` for ``f``, ``'y.h'`` for ``h``).
    """
    us: list[Gaussian] | None = None
    control_dim: int | None = None
    if controls is not None:
        us = [u if isinstance(u, Gaussian) else Gaussian.point(u) for u in controls]
        if not us:
            raise MessageError("nonlinear_filter: controls is empty (pass None for no controls)")
        control_dim = us[0].dim
        for t, u in enumerate(us):
            if u.dim != control_dim:
                raise MessageError(
                    f"nonlinear_filter: control {t} has dimension {u.dim}, control 0 has "
                    f"dimension {control_dim}"
                )

    def make() -> NonlinearFilterSlice:
        return NonlinearFilterSlice(f, Q, h, R, prior, method=method, control_dim=control_dim)

    make().dispose()  # validate the model now, at operator creation

    def step(filt: NonlinearFilterSlice, t: int, y: Any) -> Gaussian:
        if us is None:
            return filt.step(y)
        if t >= len(us):
            raise MessageError(
                f"nonlinear_filter: no control for observation {t} ({len(us)} controls given)"
            )
        return filt.step(y, us[t])

    return _slice_operator(make, step)


def rts_smoother(
    A: Any, Q: Any, C: Any, R: Any, prior: Gaussian
) -> Callable[[Observable[Any]], Observable[list[Gaussian]]]:
    """Operator collecting all observations and emitting, on completion, the list of
    RTS-smoothed posteriors ``p(x_t | y_1..N)`` (one wave on a chain graph, O(N)).

    Same model and observation convention as :func:`kalman_filter`. An empty source emits an
    empty list.
    """
    _model(A, Q, C, R, prior)

    def operator(source: Observable[Any]) -> Observable[list[Gaussian]]:
        def subscribe(
            observer: abc.ObserverBase[list[Gaussian]],
            scheduler: abc.SchedulerBase | None = None,
        ) -> abc.DisposableBase:
            collected: list[Any] = []

            def on_completed() -> None:
                try:
                    result = smooth(A, Q, C, R, prior, collected) if collected else []
                except Exception as exc:
                    observer.on_error(exc)
                    return
                observer.on_next(result)
                observer.on_completed()

            return source.subscribe(
                collected.append, observer.on_error, on_completed, scheduler=scheduler
            )

        return reactivex.create(subscribe)

    return operator


kalman_smoother = rts_smoother
