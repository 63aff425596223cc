"""Spike-train storage and exact read-outs of exponentially filtered spike trains."""

from __future__ import annotations

from dataclasses import dataclass
from os import PathLike

import numpy as np

from rxspike._npz import NpzContent, save_npz

__all__ = ["SpikeTrains", "filtered_mean"]


@dataclass(frozen=True, eq=False)
class SpikeTrains:
    """Spike times of ``batch x n_neurons`` neurons, stored flat (CSR layout).

    ``times[offsets[r]:offsets[r + 1]]`` are the spike times (s, increasing) of row
    ``r = b * n_neurons + i`` (batch element ``b``, neuron ``i``).
    """

    times: np.ndarray
    offsets: np.ndarray
    batch: int
    n_neurons: int

    @classmethod
    def from_counts(cls, times: np.ndarray, counts: np.ndarray) -> SpikeTrains:
        """Wrap flat ``times`` sorted by (batch, neuron, time); ``counts`` has shape ``(b, n)``."""
        counts = np.asarray(counts)
        offsets = np.zeros(counts.size + 1, dtype=np.int64)
        np.cumsum(counts.ravel(), out=offsets[1:])
        return cls(np.asarray(times, dtype=np.float64), offsets, counts.shape[0], counts.shape[1])

    @property
    def counts(self) -> np.ndarray:
        """Spikes per neuron, shape ``(batch, n_neurons)``."""
        return np.diff(self.offsets).reshape(self.batch, self.n_neurons)

    @property
    def n_spikes(self) -> int:
        return int(self.offsets[-1])

    def neuron(self, b: int, i: int) -> np.ndarray:
        """Spike times of neuron ``i`` in batch element ``b``."""
        r = b * self.n_neurons + i
        return self.times[self.offsets[r] : self.offsets[r + 1]]

    def count_between(self, t0: float, t1: float) -> np.ndarray:
        """Spikes in ``[t0, t1)`` per neuron, shape ``(batch, n_neurons)``."""
        rows = np.repeat(np.arange(self.batch * self.n_neurons), np.diff(self.offsets))
        inside = (self.times >= t0) & (self.times < t1)
        out = np.bincount(rows[inside], minlength=self.batch * self.n_neurons)
        return out.reshape(self.batch, self.n_neurons)

    def in_time_order(self, b: int) -> tuple[np.ndarray, np.ndarray]:
        """Events of batch element ``b`` in time order: ``(times, neuron_indices)``.

        Draining a priority queue of the neurons' next spikes gives the same sequence; a stable
        sort of the merged trains produces it in one call (ties keep the lower neuron first).
        """
        lo, hi = self.offsets[b * self.n_neurons], self.offsets[(b + 1) * self.n_neurons]
        times = self.times[lo:hi]
        neurons = np.repeat(
            np.arange(self.n_neurons),
            np.diff(self.offsets[b * self.n_neurons : (b + 1) * self.n_neurons + 1]),
        )
        order = np.argsort(times, kind="stable")
        return times[order], neurons[order]

    def to_npz(self, path: str | PathLike[str]) -> None:
        """Save to ``.npz`` with :data:`FORMAT_VERSION` (atomically, no pickle)."""
        save_npz(
            path,
            format=np.array(FORMAT_VERSION),
            times=self.times,
            offsets=self.offsets,
            shape=[self.batch, self.n_neurons],
        )

    @classmethod
    def from_npz(cls, path: str | PathLike[str]) -> SpikeTrains:
        """Load trains saved by :meth:`to_npz` (checked; files written before the format
        version was stored load too).

        Raises:
            FileNotFoundError: no such file.
            FileFormatError: a damaged or inconsistent file, or an unknown format version.
        """
        c = NpzContent(path, "spike trains")
        c.format_version(FORMAT_VERSION)
        return trains_from_content(c, c.array("shape", (2,), kind="int"))


FORMAT_VERSION = 1
"""Format version of saved spike trains (:meth:`SpikeTrains.to_npz`)."""


def trains_from_content(c: NpzContent, shape: np.ndarray) -> SpikeTrains:
    """The trains in the arrays ``times`` and ``offsets`` of ``c``, of ``shape`` (batch,
    neurons), checked: offsets from 0 to ``len(times)``, non-decreasing, finite times.

    Raises:
        FileFormatError: naming the file and the array.
    """
    b, n = (int(v) for v in shape)
    if b < 0 or n < 0:
        raise c.error(f"array 'shape' has a negative size ({b}, {n})")
    times = c.array("times", (None,))
    offsets = c.array("offsets", (b * n + 1,), kind="int")
    if offsets[0] != 0 or offsets[-1] != times.size or np.any(np.diff(offsets) < 0):
        raise c.error(
            f"array 'offsets' must rise from 0 to the {times.size} spike times without "
            "decreasing"
        )
    return SpikeTrains(times, offsets, b, n)


def filtered_mean(trains: SpikeTrains, t0: float, t1: float, tau: float) -> np.ndarray:
    """Time average over ``[t0, t1]`` of each neuron's filtered spike train (Hz), ``(b, n)``.

    The filter is ``k(t) = exp(-t / tau) / tau`` (unit area; ``tau = 0`` is the spike train
    itself, i.e. the count in the window over its length). Exact: a spike at ``s`` contributes
    ``(exp(-max(t0 - s, 0) / tau) - exp(-(t1 - s) / tau)) / (t1 - t0)`` for ``s < t1``.
    """
    s = trains.times
    if tau == 0:
        contrib = ((s >= t0) & (s < t1)).astype(float)
    else:
        before = np.exp(-np.maximum(t0 - s, 0.0) / tau)
        contrib = np.where(s < t1, before - np.exp(-np.maximum(t1 - s, 0.0) / tau), 0.0)
    rows = np.repeat(np.arange(trains.batch * trains.n_neurons), np.diff(trains.offsets))
    total = np.bincount(rows, weights=contrib, minlength=trains.batch * trains.n_neurons)
    return total.reshape(trains.batch, trains.n_neurons) / (t1 - t0)
