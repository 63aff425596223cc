"""Event-driven simulation of NEF populations under constant inputs (the hot path).

Each neuron receives a constant current, so its spike train is periodic with a closed-form
first spike and period; no time grid is used. Decoded values are the time average over the
window ``[settle, settle + window]`` of the spike trains filtered by ``exp(-t/tau_s)/tau_s``,
computed exactly from the spike times, multiplied by the decoders.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from os import PathLike

import numpy as np
from numpy.typing import ArrayLike

from rxspike._npz import NpzContent, save_npz
from rxspike.errors import SimulationError
from rxspike.nef.dists import as_generator
from rxspike.nef.ensemble import BuiltEnsemble
from rxspike.sim.backend import kernels
from rxspike.sim.spikes import SpikeTrains, trains_from_content

__all__ = ["ConstantResult", "check_times", "simulate_constant"]


@dataclass(frozen=True, eq=False)
class ConstantResult:
    """Result for one population and a batch of ``b`` constant inputs.

    Attributes:
        spikes: spike times of every (input, neuron) in ``[0, settle + window)``.
        activity: mean filtered activity over the window, Hz, shape ``(b, n)``.
        decoded: ``activity @ decoders + offset``, shape ``(b, k)``.
        initial_voltage: normalised start voltages, shape ``(b, n)``.
        settle, window, tau_s: the read-out settings (s).
    """

    spikes: SpikeTrains
    activity: np.ndarray
    decoded: np.ndarray
    initial_voltage: np.ndarray
    settle: float
    window: float
    tau_s: float

    @property
    def counts(self) -> np.ndarray:
        """Spikes per neuron over the whole run, shape ``(b, n)``."""
        return self.spikes.counts

    @property
    def window_counts(self) -> np.ndarray:
        """Spikes per neuron inside the averaging window, shape ``(b, n)``."""
        return self.spikes.count_between(self.settle, self.settle + self.window)

    @property
    def events(self) -> int:
        """Number of spike events simulated."""
        return self.spikes.n_spikes

    def to_npz(self, path: str | PathLike[str]) -> None:
        """Save all arrays with :data:`FORMAT_VERSION` to ``.npz`` (atomically, no pickle)."""
        save_npz(
            path,
            format=np.array(FORMAT_VERSION),
            times=self.spikes.times,
            offsets=self.spikes.offsets,
            activity=self.activity,
            decoded=self.decoded,
            initial_voltage=self.initial_voltage,
            settings=np.array([self.settle, self.window, self.tau_s]),
        )

    @classmethod
    def from_npz(cls, path: str | PathLike[str]) -> ConstantResult:
        """Load a result saved by :meth:`to_npz` (checked; files written before the format
        version was stored load too).

        Raises:
            FileNotFoundError: no such file.
            FileFormatError: a damaged or inconsistent file, or an unknown format version.
        """
        c = NpzContent(path, "simulation result")
        c.format_version(FORMAT_VERSION)
        act = c.array("activity", (None, None))
        b, n = act.shape
        settle, window, tau_s = (float(v) for v in c.array("settings", (3,)))
        try:
            check_times(window, settle, tau_s)
        except SimulationError as exc:
            raise c.error(f"array 'settings': {exc}") from None
        return cls(
            trains_from_content(c, np.array([b, n])),
            act,
            c.array("decoded", (b, None)),
            c.array("initial_voltage", (b, n)),
            settle,
            window,
            tau_s,
        )


FORMAT_VERSION = 1
"""Format version of a saved result (:meth:`ConstantResult.to_npz`)."""


def check_times(window: float, settle: float, tau_s: float) -> None:
    """Raise SimulationError unless ``window > 0``, ``settle >= 0``, ``tau_s >= 0`` (finite)."""
    for name, val, ok, rule in (
        ("window", window, window > 0, "> 0"),
        ("settle", settle, settle >= 0, ">= 0"),
        ("tau_s", tau_s, tau_s >= 0, ">= 0"),
    ):
        if not (np.isfinite(val) and ok):
            raise SimulationError(f"{name} must be finite and {rule}, got {val}")


def _inputs(ens: BuiltEnsemble, inputs: ArrayLike, which: int) -> np.ndarray:
    x = np.asarray(inputs, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None] if ens.dimensions == 1 else x[None, :]
    if x.ndim != 2 or x.shape[1] != ens.dimensions:
        raise SimulationError(
            f"inputs for population {which} must have shape (batch, {ens.dimensions}), "
            f"got {np.shape(x)}"
        )
    if not np.all(np.isfinite(x)):
        raise SimulationError(f"inputs for population {which} contain non-finite values")
    return x


def simulate_constant(
    ensembles: BuiltEnsemble | Sequence[BuiltEnsemble],
    inputs: np.ndarray | Sequence[np.ndarray],
    *,
    window: float = 0.05,
    settle: float = 0.05,
    tau_s: float = 0.005,
    seed: int | np.random.Generator | None = None,
    initial_voltage: np.ndarray | Sequence[np.ndarray] | None = None,
    backend: str = "auto",
) -> ConstantResult | list[ConstantResult]:
    """Simulate populations driven by constant inputs, exactly and event by event.

    Args:
        ensembles: one built population, or several (simulated in one kernel call).
        inputs: user-domain inputs, shape ``(b, d)`` per population (``(b,)`` when ``d = 1``).
        window: averaging window (s) after ``settle`` (s); the run covers
            ``[0, settle + window)``.
        tau_s: time constant (s) of the exponential read-out filter (0: spike counts).
        seed: seed or Generator for the initial voltages, ``U(0, 1)`` of the threshold (as
            nengo), drawn per population in order, shape ``(b, n)`` each.
        initial_voltage: normalised start voltages in ``[0, 1)`` instead of random ones.
        backend: ``auto`` (numba if installed), ``numpy`` or ``numba``.

    Returns:
        A :class:`ConstantResult` (a list of them when ``ensembles`` is a sequence).
    """
    check_times(window, settle, tau_s)
    single = isinstance(ensembles, BuiltEnsemble)
    ens_list = [ensembles] if isinstance(ensembles, BuiltEnsemble) else list(ensembles)
    in_list: list[ArrayLike] = [inputs] if single else list(inputs)
    if len(in_list) != len(ens_list):
        raise SimulationError(f"got {len(in_list)} input arrays for {len(ens_list)} populations")
    if initial_voltage is not None:
        v_list = [initial_voltage] if single else list(initial_voltage)
        if len(v_list) != len(ens_list):
            raise SimulationError("initial_voltage needs one array per population")
    rng = as_generator(seed) if initial_voltage is None else None
    currents, volts, shapes = [], [], []
    for p, (ens, x) in enumerate(zip(ens_list, in_list, strict=True)):
        x = _inputs(ens, x, p)
        shape = (x.shape[0], ens.n_neurons)
        if rng is not None:
            v0 = rng.uniform(0.0, 1.0, size=shape)
        else:
            v0 = np.asarray(v_list[p], dtype=np.float64)
            if v0.shape != shape or not np.all((v0 >= 0) & (v0 < 1)):
                raise SimulationError(
                    f"initial_voltage for population {p} must have shape {shape} in [0, 1)"
                )
        currents.append(ens.lif.normalize_current(ens.currents(x)).ravel())
        volts.append(v0.ravel())
        shapes.append(shape)
    lifs = {(e.lif.tau_rc, e.lif.tau_ref) for e in ens_list}
    _, kern = kernels(backend)
    t_end = settle + window
    if len(lifs) == 1:
        tau_rc, tau_ref = lifs.pop()
        groups = [(list(range(len(ens_list))), tau_rc, tau_ref)]
    else:
        groups = [([p], e.lif.tau_rc, e.lif.tau_ref) for p, e in enumerate(ens_list)]
    out: dict[int, ConstantResult] = {}
    for members, tau_rc, tau_ref in groups:
        j = np.concatenate([currents[p] for p in members])
        v0 = np.concatenate([volts[p] for p in members])
        times, counts, act = kern.constant_trains(
            j, v0, float(tau_rc), float(tau_ref), float(t_end), float(settle), float(tau_s)
        )
        row0, spk0 = 0, 0
        for p in members:
            rows = shapes[p][0] * shapes[p][1]
            c = counts[row0 : row0 + rows]
            nspk = int(c.sum())
            trains = SpikeTrains.from_counts(times[spk0 : spk0 + nspk], c.reshape(shapes[p]))
            a = act[row0 : row0 + rows].reshape(shapes[p])
            out[p] = ConstantResult(
                spikes=trains,
                activity=a,
                decoded=ens_list[p].decode(a),
                initial_voltage=v0[row0 : row0 + rows].reshape(shapes[p]),
                settle=float(settle),
                window=float(window),
                tau_s=float(tau_s),
            )
            row0 += rows
            spk0 += nspk
    results = [out[p] for p in range(len(ens_list))]
    return results[0] if single else results
