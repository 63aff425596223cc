"""Stream-composition API: reactivex operators (``Observable -> Observable``) for inference.

Example::

    posteriors = observations.pipe(kalman_filter(A, Q, C, R, prior))
    posteriors.subscribe(lambda q: print(q.mean))

Each subscription builds its own graph (one time slice for the filter), so independent
subscribers do not share state; disposing the subscription disposes that graph. Errors of the
source stream, bad observations (MessageError) and failing rules (RuleError) reach ``on_error``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import reactivex
from reactivex import Observable, abc
from reactivex.disposable import CompositeDisposable, Disposable

from rxspike.gaussian import Gaussian
from rxspike.inference import FilterSlice, _model, smooth

__all__ = ["kalman_filter", "kalman_smoother", "rts_smoother"]


def kalman_filter(
    A: Any, Q: Any, C: Any, R: Any, prior: Gaussian
) -> Callable[[Observable[Any]], Observable[Gaussian]]:
    """Operator emitting the filtered posterior ``p(x_t | y_1..t)`` for every observation.

    Model: ``x_t ~ N(A x_{t-1}, Q)``, ``y_t ~ N(C x_t, R)``, ``x_0 ~ prior``. Observations are
    arrays ``(k,)`` (scalars for ``k = 1``) or None (missing: the prediction is emitted). One
    reactive time slice is built per subscription; each observation is one batch wave.
    """
    _model(A, Q, C, R, prior)

    def operator(source: Observable[Any]) -> Observable[Gaussian]:
        def subscribe(
            observer: abc.ObserverBase[Gaussian], scheduler: abc.SchedulerBase | None = None
        ) -> abc.DisposableBase:
            filt = FilterSlice(A, Q, C, R, prior)
            stopped = False

            def on_next(observation: Any) -> None:
                nonlocal stopped
                if stopped:
                    return
                try:
                    posterior = filt.step(observation)
                except Exception as exc:
                    stopped = True
                    filt.dispose()
                    observer.on_error(exc)
                    return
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
