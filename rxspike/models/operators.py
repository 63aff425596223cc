"""Stream-composition API: reactivex operators (``Observable -> Observable``) for inference.

Example::

    posteriors = observations.pipe(kalman_filter(A, Q, C, R, prior))
    posteriors.subscribe(lambda q: print(q.mean))
    ukf = observations.pipe(nonlinear_filter(f, Q, h, R, prior))   # unscented Kalman filter

Each subscription builds its own graph (one time slice for the filter), so independent
subscribers do not share state; disposing the subscription disposes that graph. Errors of the
source stream reach ``on_error``. What a failed step does is the filter's ``errors`` policy:

* ``"terminate"`` (default, Rx semantics): a bad observation (MessageError) or a failing rule
  (RuleError naming the node) ends the output stream through ``on_error``.
* ``"skip"``: the step is skipped and reported to ``on_fault(t, error)`` (``t`` counts the
  observations from 0): nothing is emitted for it, the filter keeps its previous belief, and
  the step's prediction and update are not made (its graph rolls the failed wave back, see
  :class:`~rxspike.engine.FactorGraph`). The next observation is predicted from that belief,
  as if the failed one had not arrived.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import reactivex
from reactivex import Observable, abc
from reactivex.disposable import CompositeDisposable, Disposable

from rxspike.approx.base import Approximation
from rxspike.errors import GraphError, MessageError, RuleError
from rxspike.gaussian import Gaussian
from rxspike.models.state_space import FilterSlice, NonlinearFilterSlice, _model, smooth

__all__ = ["FaultHandler", "kalman_filter", "kalman_smoother", "nonlinear_filter", "rts_smoother"]


FaultHandler = Callable[[int, Exception], None]
"""``on_fault(t, error)``: called for each skipped step ``t`` (0-based) with its error."""

_STEP_POLICIES = ("terminate", "skip")


def _graph_policy(errors: str) -> str:
    """The slice graph's error policy for a filter's step policy (GraphError if unknown)."""
    if errors not in _STEP_POLICIES:
        raise GraphError(f"errors must be one of {_STEP_POLICIES}, got {errors!r}")
    return "rollback" if errors == "skip" else "terminate"


def _slice_operator(
    make: Callable[[], Any],
    step: Callable[[Any, int, Any], Gaussian],
    skip: bool = False,
    on_fault: FaultHandler | None = None,
) -> Callable[[Observable[Any]], Observable[Gaussian]]:
    """Operator running ``step(slice, t, observation)`` on a slice built per subscription.

    With ``skip``, a step that raises MessageError (bad data, nothing was pushed) or RuleError
    (a failed wave, rolled back) is reported to ``on_fault`` and emits nothing."""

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
                except (MessageError, RuleError) as exc:
                    if not skip:
                        stopped = True
                        filt.dispose()
                        observer.on_error(exc)
                        return
                    count += 1
                    if on_fault is not None:
                        on_fault(count - 1, exc)
                    return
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
    A: Any,
    Q: Any,
    C: Any,
    R: Any,
    prior: Gaussian,
    *,
    errors: str = "terminate",
    on_fault: FaultHandler | None = None,
) -> Callable[[Observable[Any]], Observable[Gaussian]]:
    """Operator emitting the filtered posterior ``p(x_t | y_1..t)`` for every observation.

    Model: ``x_t ~ N(A x_{t-1}, Q)``, ``y_t ~ N(C x_t, R)``, ``x_0 ~ prior``. Observations are
    arrays ``(k,)`` (scalars for ``k = 1``) or None (missing: the prediction is emitted). One
    reactive time slice is built per subscription; each observation is one batch wave.
    ``errors`` (``"terminate"`` or ``"skip"``) and ``on_fault``: see the module docstring.
    """
    _model(A, Q, C, R, prior)
    policy = _graph_policy(errors)
    return _slice_operator(
        lambda: FilterSlice(A, Q, C, R, prior, errors=policy),
        lambda filt, _t, y: filt.step(y),
        errors == "skip",
        on_fault,
    )


def nonlinear_filter(
    f: Callable[..., np.ndarray],
    Q: Any,
    h: Callable[..., np.ndarray] | Any,
    R: Any,
    prior: Gaussian,
    *,
    method: Approximation | None = None,
    controls: Sequence[Any] | None = None,
    errors: str = "terminate",
    on_fault: FaultHandler | None = None,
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
        errors: What a failed step does, ``"terminate"`` or ``"skip"`` (see the module
            docstring); with ``"skip"`` a step whose ``f`` or ``h`` raises is skipped, and its
            control ``u_t`` with it.
        on_fault: With ``"skip"``: called as ``on_fault(t, error)`` for each skipped step ``t``
            (0-based).

    One reactive time slice (:class:`~rxspike.models.state_space.NonlinearFilterSlice`) is built per
    subscription, not per step; each observation is one batch wave in which ``f`` and ``h`` are
    evaluated once each. A failing ``f`` or ``h`` is a RuleError naming the node (``'x.g'`` for
    ``f``, ``'y.h'`` for ``h``).
    """
    policy = _graph_policy(errors)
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
        return NonlinearFilterSlice(
            f, Q, h, R, prior, method=method, control_dim=control_dim, errors=policy
        )

    make().dispose()  # validate the model now, at operator creation

    def step(filt: NonlinearFilterSlice, t: int, y: Any) -> Gaussian:
        if us is None:
            return filt.step(y)
        if t >= len(us):
            raise MessageError(
                f"nonlinear_filter: no control for observation {t} ({len(us)} controls given)"
            )
        return filt.step(y, us[t])

    return _slice_operator(make, step, errors == "skip", on_fault)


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
"""An alias of :func:`rts_smoother` (the Kalman smoother of the LGSSM literature)."""
