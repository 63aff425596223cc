"""NEF population: a description (:class:`Ensemble`) and its built form (:class:`BuiltEnsemble`).

Layers as in nengo: the description holds distributions and options, :func:`build_ensemble`
draws and solves everything once (seeded), and simulators only read the built arrays.

Input domain: the user's box ``[low, high]^d`` is mapped affinely into the unit ball,
``z = (x - center) / scale`` with ``center = (low + high) / 2`` and
``scale = (high - low) / 2 * sqrt(d)``, so the box corners lie on the unit sphere (for ``d = 1``
the interval maps exactly onto ``[-1, 1]``). Neuron ``i`` receives
``J_i = gain_i * e_i . z + bias_i``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from os import PathLike

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rxspike._npz import NpzContent, save_npz
from rxspike.errors import BuildError
from rxspike.nef.connection import Decoders, function_decoders
from rxspike.nef.dists import (
    as_generator,
    default_n_eval_points,
    sample_ball,
    sample_sphere,
    uniform,
)
from rxspike.nef.lif import LIFParams, gain_bias, rates
from rxspike.nef.solvers import LstsqL2

__all__ = ["BuiltEnsemble", "Ensemble", "build_ensemble"]


@dataclass(frozen=True, eq=False)
class Ensemble:
    """Description of a LIF population representing ``x`` in a box domain.

    Args:
        n_neurons: population size.
        dimensions: ``d``, the represented dimension.
        domain: ``(low, high)``, scalars or arrays of shape ``(d,)``; default ``(-1, 1)``.
        function: decoded function of the user-domain input, ``(m, d) -> (m,)`` or ``(m, k)``;
            None decodes ``x`` itself.
        remove_mean: decode ``f - mean(f)`` and add the mean back (see
            :func:`~rxspike.nef.connection.function_decoders`).
        lif: neuron constants.
        max_rates: ``(low, high)`` of the uniform draws of the maximum rates (Hz).
        intercepts: ``(low, high)`` of the uniform draws of the intercepts (unit-ball
            coordinates).
        n_eval_points: number of evaluation points (None: nengo's default rule).
        solver: decoder solver.
        encoders: fixed ``(n, d)`` encoders used instead of draws (normalised to unit
            length).
        gain: fixed ``(n,)`` gains used instead of draws (give gain and bias together).
        bias: fixed ``(n,)`` biases used instead of draws (give gain and bias together).
    """

    n_neurons: int
    dimensions: int = 1
    domain: tuple[ArrayLike, ArrayLike] = (-1.0, 1.0)
    function: Callable[[NDArray[np.float64]], NDArray[np.float64]] | None = None
    remove_mean: bool = False
    lif: LIFParams = field(default_factory=LIFParams)
    max_rates: tuple[float, float] = (200.0, 400.0)
    intercepts: tuple[float, float] = (-1.0, 0.9)
    n_eval_points: int | None = None
    solver: LstsqL2 = field(default_factory=LstsqL2)
    encoders: ArrayLike | None = None
    gain: ArrayLike | None = None
    bias: ArrayLike | None = None


@dataclass(frozen=True, eq=False)
class BuiltEnsemble:
    """Built population parameters (all arrays float64).

    Attributes:
        encoders: unit encoders ``e_i``, shape ``(n, d)``.
        gain, bias: shape ``(n,)``, current per unit of ``e . z`` and constant current.
        max_rates, intercepts: shape ``(n,)`` (Hz; unit-ball coordinates).
        eval_points: shape ``(m, d)``, in unit-ball coordinates.
        center, scale: shape ``(d,)``, the affine domain map ``x = center + scale * z``.
        decoders: :class:`~rxspike.nef.connection.Decoders` of the population's function.
        lif: neuron constants.
    """

    encoders: NDArray[np.float64]
    gain: NDArray[np.float64]
    bias: NDArray[np.float64]
    max_rates: NDArray[np.float64]
    intercepts: NDArray[np.float64]
    eval_points: NDArray[np.float64]
    center: NDArray[np.float64]
    scale: NDArray[np.float64]
    decoders: Decoders
    lif: LIFParams

    @property
    def n_neurons(self) -> int:
        return int(self.encoders.shape[0])

    @property
    def dimensions(self) -> int:
        return int(self.encoders.shape[1])

    @property
    def size_out(self) -> int:
        """Number of decoded outputs ``k``."""
        return int(self.decoders.matrix.shape[1])

    def to_unit(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """User-domain points ``(b, d)`` to unit-ball coordinates."""
        return (self._points(x) - self.center) / self.scale

    def from_unit(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        """Unit-ball coordinates ``(b, d)`` to user-domain points."""
        return self.center + self.scale * np.asarray(z, dtype=np.float64)

    @property
    def scaled_encoders(self) -> NDArray[np.float64]:
        """``gain_i e_i / scale``, shape ``(n, d)``: current per unit of the user's ``x``."""
        return self.encoders * self.gain[:, None] / self.scale[None, :]

    @property
    def effective_bias(self) -> NDArray[np.float64]:
        """Bias in user coordinates: ``J = scaled_encoders @ x + effective_bias``."""
        return self.bias - self.scaled_encoders @ self.center

    def currents_unit(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        """Input currents for unit-ball points ``z`` ``(b, d)``, shape ``(b, n)``."""
        drive: NDArray[np.float64] = np.asarray(z, dtype=np.float64) @ self.encoders.T
        return drive * self.gain + self.bias

    def currents(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Input currents for user-domain points ``x`` ``(b, d)``, shape ``(b, n)``."""
        return self.currents_unit(self.to_unit(x))

    def rates_unit(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        """Steady-state rates (Hz) at unit-ball points, shape ``(b, n)``."""
        return rates(self.currents_unit(z), self.lif)

    def rates(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Steady-state rates (Hz) at user-domain points, shape ``(b, n)``."""
        return rates(self.currents(x), self.lif)

    def decode(self, activities: NDArray[np.float64]) -> NDArray[np.float64]:
        """Decoded values ``activities @ D + offset``; activities ``(b, n)`` in Hz -> ``(b, k)``."""
        a = np.asarray(activities, dtype=np.float64)
        return a @ self.decoders.matrix + self.decoders.offset

    def decode_rates(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Static (rate-based, spike-free) decoded estimate at user-domain points, ``(b, k)``."""
        return self.decode(self.rates(x))

    def with_decoders(self, decoders: Decoders) -> BuiltEnsemble:
        """A copy reading out other decoders (e.g. from ``function_decoders``)."""
        if decoders.matrix.shape[0] != self.n_neurons:
            raise BuildError(
                f"decoders have {decoders.matrix.shape[0]} rows, population has {self.n_neurons}"
            )
        return replace(self, decoders=decoders)

    def _points(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        x = np.asarray(x, dtype=np.float64)
        if x.ndim == 1 and self.dimensions == 1:
            x = x[:, None]
        if x.ndim != 2 or x.shape[1] != self.dimensions:
            raise BuildError(
                f"inputs must have shape (batch, {self.dimensions}), got {np.shape(x)}"
            )
        return x

    def to_npz(self, path: str | PathLike[str]) -> None:
        """Save all arrays, the LIF constants and :data:`FORMAT_VERSION` to an ``.npz`` file
        (atomically, no pickle)."""
        lif = self.lif
        save_npz(
            path,
            format=np.array(FORMAT_VERSION),
            encoders=self.encoders,
            gain=self.gain,
            bias=self.bias,
            max_rates=self.max_rates,
            intercepts=self.intercepts,
            eval_points=self.eval_points,
            center=self.center,
            scale=self.scale,
            decoders=self.decoders.matrix,
            decoder_offset=self.decoders.offset,
            decoder_rmse=self.decoders.rmse,
            lif=np.array([lif.tau_rc, lif.tau_ref, lif.threshold, lif.reset]),
        )

    @classmethod
    def from_npz(cls, path: str | PathLike[str]) -> BuiltEnsemble:
        """Load a population saved by :meth:`to_npz` (checked; files written before the format
        version was stored load too).

        Raises:
            FileNotFoundError: no such file.
            FileFormatError: a damaged or inconsistent file, or an unknown format version.
        """
        c = NpzContent(path, "population")
        c.format_version(FORMAT_VERSION)
        dims = c.array("encoders", (None, None)).shape[1]
        outputs = c.array("decoders", (None, None)).shape[1]
        return ensemble_from_content(c, "", dims, outputs)


FORMAT_VERSION = 1
"""Format version of a saved population (:meth:`BuiltEnsemble.to_npz`)."""


def ensemble_from_content(c: NpzContent, prefix: str, dims: int, outputs: int) -> BuiltEnsemble:
    """The population of the arrays ``{prefix}encoders``, ... of ``c``, checked: ``dims``
    input coordinates, ``outputs`` decoded ones, finite arrays of consistent shapes, nonzero
    scales and valid LIF constants.

    Raises:
        FileFormatError: naming the file and the array.
    """
    enc = c.array(f"{prefix}encoders", (None, dims))
    n = enc.shape[0]
    if n == 0:
        raise c.error(f"population {prefix + 'encoders'!r} has no neurons")
    per = {k: c.array(f"{prefix}{k}", (n,)) for k in ("gain", "bias", "max_rates", "intercepts")}
    scale = c.array(f"{prefix}scale", (dims,))
    if np.any(scale == 0):
        raise c.error(f"array '{prefix}scale' has a zero entry")
    lif = c.array(f"{prefix}lif", (4,))
    try:
        params = LIFParams(*(float(v) for v in lif))
    except BuildError as exc:
        raise c.error(f"array '{prefix}lif': {exc}") from None
    return BuiltEnsemble(
        encoders=enc,
        **per,
        eval_points=c.array(f"{prefix}eval_points", (None, dims)),
        center=c.array(f"{prefix}center", (dims,)),
        scale=scale,
        decoders=Decoders(
            c.array(f"{prefix}decoders", (n, outputs)),
            c.array(f"{prefix}decoder_offset", (outputs,)),
            c.array(f"{prefix}decoder_rmse", (outputs,)),
        ),
        lif=params,
    )


def _domain(spec: Ensemble) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    d = spec.dimensions
    try:
        low, high = spec.domain
    except (TypeError, ValueError) as exc:
        raise BuildError("Ensemble.domain must be a pair (low, high)") from exc
    try:
        low = np.broadcast_to(np.asarray(low, dtype=np.float64), (d,)).copy()
        high = np.broadcast_to(np.asarray(high, dtype=np.float64), (d,)).copy()
    except ValueError as exc:
        raise BuildError(
            f"Ensemble.domain bounds must be scalars or have {d} entries (the dimensions), "
            f"got ({low!r}, {high!r})"
        ) from exc
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high > low)):
        raise BuildError(f"Ensemble.domain needs finite low < high, got ({low}, {high})")
    scale: NDArray[np.float64] = (high - low) / 2.0 * np.sqrt(d)
    return (low + high) / 2.0, scale


def _fixed(name: str, value: ArrayLike, shape: tuple[int, ...]) -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise BuildError(f"Ensemble.{name} must be finite with shape {shape}, got {arr.shape}")
    copy: NDArray[np.float64] = arr.copy()
    return copy


def build_ensemble(spec: Ensemble, seed: int | np.random.Generator | None = None) -> BuiltEnsemble:
    """Draw and solve the population once.

    Draw order (one Generator): evaluation points (uniform in the unit ball), encoders (uniform
    on the unit sphere), max rates, intercepts; then gain/bias from max rates and intercepts and
    the decoders of ``spec.function`` by ``spec.solver``. Fixed arrays in ``spec`` replace the
    corresponding draws (the draws still happen, so other parameters do not change).
    """
    n, d = int(spec.n_neurons), int(spec.dimensions)
    if n < 1 or d < 1:
        raise BuildError(f"Ensemble needs n_neurons >= 1 and dimensions >= 1, got {n}, {d}")
    rng = as_generator(seed)
    center, scale = _domain(spec)
    m = default_n_eval_points(n, d) if spec.n_eval_points is None else int(spec.n_eval_points)
    if m < 1:
        raise BuildError(f"Ensemble.n_eval_points must be >= 1, got {m}")
    eval_points = sample_ball(m, d, rng)
    encoders = sample_sphere(n, d, rng)
    max_rates = uniform(*spec.max_rates, n, rng)
    intercepts = uniform(*spec.intercepts, n, rng)
    if spec.encoders is not None:
        encoders = _fixed("encoders", spec.encoders, (n, d))
        norms = np.linalg.norm(encoders, axis=1, keepdims=True)
        if np.any(norms == 0):
            raise BuildError("Ensemble.encoders contains a zero vector")
        encoders = encoders / norms
    if (spec.gain is None) != (spec.bias is None):
        raise BuildError("Ensemble.gain and Ensemble.bias must be given together")
    if spec.gain is not None and spec.bias is not None:
        gain = _fixed("gain", spec.gain, (n,))
        bias = _fixed("bias", spec.bias, (n,))
        if np.any(gain <= 0):
            raise BuildError("Ensemble.gain must be positive")
        max_rates = rates(gain + bias, spec.lif)
        intercepts = (spec.lif.span - bias) / gain
    else:
        gain, bias = gain_bias(max_rates, intercepts, spec.lif)
    empty = Decoders(np.zeros((n, 0)), np.zeros(0), np.zeros(0))
    built = BuiltEnsemble(
        encoders=encoders,
        gain=gain,
        bias=bias,
        max_rates=max_rates,
        intercepts=intercepts,
        eval_points=eval_points,
        center=center,
        scale=scale,
        decoders=empty,
        lif=spec.lif,
    )
    decoders = function_decoders(
        built, spec.function, solver=spec.solver, remove_mean=spec.remove_mean
    )
    return replace(built, decoders=decoders)
