"""Leaky integrate-and-fire (LIF) neuron parameters and their steady-state rate algebra.

The membrane obeys ``tau_rc dV/dt = -(V - reset) + J`` with the input current ``J`` in voltage
units; a spike is emitted when ``V`` reaches ``threshold``, after which ``V`` is held at ``reset``
for ``tau_ref`` seconds. All times are in seconds, rates in Hz.

Internally every formula uses the normalised voltage ``v = (V - reset) / (threshold - reset)``
and current ``j = J / (threshold - reset)``, for which the threshold is 1 and the reset 0 (the
nengo convention, and the default here).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rxspike.errors import BuildError

__all__ = ["LIFParams", "gain_bias", "isi", "max_rates_intercepts", "rates"]


@dataclass(frozen=True)
class LIFParams:
    """LIF constants: membrane time constant ``tau_rc`` (s), refractory period ``tau_ref`` (s),
    spike ``threshold`` and ``reset`` voltage (the reset is also the resting potential)."""

    tau_rc: float = 0.02
    tau_ref: float = 0.002
    threshold: float = 1.0
    reset: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.tau_rc) and self.tau_rc > 0):
            raise BuildError(f"LIFParams.tau_rc must be a positive finite time, got {self.tau_rc}")
        if not (np.isfinite(self.tau_ref) and self.tau_ref >= 0):
            raise BuildError(f"LIFParams.tau_ref must be >= 0 and finite, got {self.tau_ref}")
        if not (np.isfinite(self.threshold) and np.isfinite(self.reset)):
            raise BuildError("LIFParams.threshold and reset must be finite")
        if self.threshold <= self.reset:
            raise BuildError(
                f"LIFParams.threshold ({self.threshold}) must exceed reset ({self.reset})"
            )

    @property
    def span(self) -> float:
        """``threshold - reset``: the current that holds the membrane exactly at threshold."""
        return self.threshold - self.reset

    def normalize_current(self, current: NDArray[np.float64]) -> NDArray[np.float64]:
        """Current in normalised units (threshold 1, reset 0)."""
        return np.asarray(current, dtype=np.float64) / self.span

    @property
    def max_rate(self) -> float:
        """Supremum of the firing rate, ``1 / tau_ref`` (inf when ``tau_ref == 0``)."""
        return np.inf if self.tau_ref == 0 else 1.0 / self.tau_ref


def isi(current: NDArray[np.float64], params: LIFParams = LIFParams()) -> NDArray[np.float64]:
    """Interspike interval (s) under a constant ``current``; ``inf`` where ``j <= 1``.

    ``T = tau_ref + tau_rc * log1p(1 / (j - 1))`` with ``j`` the normalised current.
    """
    j = params.normalize_current(current)
    out = np.full(j.shape, np.inf)
    on = j > 1.0
    out[on] = params.tau_ref + params.tau_rc * np.log1p(1.0 / (j[on] - 1.0))
    return out


def rates(current: NDArray[np.float64], params: LIFParams = LIFParams()) -> NDArray[np.float64]:
    """Steady-state firing rate (Hz) for a constant input ``current`` (any shape): ``1 / isi``."""
    j = params.normalize_current(current)
    out = np.zeros(j.shape)
    on = j > 1.0
    out[on] = 1.0 / (params.tau_ref + params.tau_rc * np.log1p(1.0 / (j[on] - 1.0)))
    return out


def gain_bias(
    max_rates: NDArray[np.float64], intercepts: NDArray[np.float64], params: LIFParams = LIFParams()
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Gain and bias such that ``J(x) = gain * x + bias`` reaches threshold at ``x = intercept``
    and fires at ``max_rate`` for ``x = 1`` (the relation used by nengo's LIF).

    Raises BuildError if a max rate is not in ``(0, 1/tau_ref)`` or an intercept is not < 1.
    """
    max_rates = np.asarray(max_rates, dtype=np.float64)
    intercepts = np.asarray(intercepts, dtype=np.float64)
    if max_rates.shape != intercepts.shape:
        raise BuildError(
            f"max_rates shape {max_rates.shape} differs from intercepts shape {intercepts.shape}"
        )
    if not np.all(np.isfinite(max_rates)) or np.any(max_rates <= 0):
        raise BuildError("max_rates must be positive and finite")
    if np.any(max_rates >= params.max_rate):
        raise BuildError(
            f"max_rates must be below 1/tau_ref = {params.max_rate:g} Hz, "
            f"got max {max_rates.max():g}"
        )
    if not np.all(np.isfinite(intercepts)) or np.any(intercepts >= 1.0):
        raise BuildError("intercepts must be finite and < 1 (the edge of the unit ball)")
    # normalised current at which the neuron fires at max_rate
    j_max = 1.0 / -np.expm1((params.tau_ref - 1.0 / max_rates) / params.tau_rc)
    gain = params.span * (j_max - 1.0) / (1.0 - intercepts)
    bias = params.span - gain * intercepts
    return gain, bias


def max_rates_intercepts(
    gain: NDArray[np.float64], bias: NDArray[np.float64], params: LIFParams = LIFParams()
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Inverse of :func:`gain_bias`: the max rate (at ``x = 1``) and intercept of each neuron."""
    gain = np.asarray(gain, dtype=np.float64)
    bias = np.asarray(bias, dtype=np.float64)
    if np.any(gain <= 0):
        raise BuildError("gain must be positive to define intercepts")
    intercepts = (params.span - bias) / gain
    return rates(gain + bias, params), intercepts
