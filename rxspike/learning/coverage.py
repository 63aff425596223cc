"""How recorded inputs fill each population's input domain.

A population can only learn where the data are: inside its box but away from the data the
decoders extrapolate (regularised towards zero), and beyond the box the input is clipped, so
the term saturates at its boundary value (:meth:`~rxspike.spiking.SpikingFunction.route`).
:func:`coverage_report` counts, for every piece, the points it sees, how many of them are
clipped, the data's range against the box and the fraction of grid cells of the box holding at
least one point.
"""

from __future__ import annotations

from dataclasses import dataclass
from os import PathLike
from typing import Any

import numpy as np

from rxspike._plotting import figure, save_figure
from rxspike.spiking import SpikingFunction

__all__ = ["CoverageReport", "PieceCoverage", "coverage_report", "plot_coverage"]


@dataclass(frozen=True)
class PieceCoverage:
    """Coverage of one population (term ``term``, piece ``piece``).

    Attributes:
        low, high: its box ``(k,)``. points: inputs it sees. clipped: of those, outside the box
            (saturated). data_low, data_high: range of the seen inputs ``(k,)`` (NaN if none).
        fill: fraction of the ``bins**k`` cells of the box with at least one point.
        bins: cells per input dimension.
    """

    term: str
    piece: int
    low: np.ndarray
    high: np.ndarray
    points: int
    clipped: int
    data_low: np.ndarray
    data_high: np.ndarray
    fill: float
    bins: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        return {
            "term": self.term,
            "piece": self.piece,
            "low": self.low.tolist(),
            "high": self.high.tolist(),
            "points": self.points,
            "clipped": self.clipped,
            "data_low": self.data_low.tolist(),
            "data_high": self.data_high.tolist(),
            "fill": self.fill,
        }


@dataclass(frozen=True)
class CoverageReport:
    """One :class:`PieceCoverage` per population, terms then pieces."""

    pieces: tuple[PieceCoverage, ...]

    def to_dict(self) -> list[dict[str, Any]]:
        """JSON-ready list."""
        return [p.to_dict() for p in self.pieces]

    def summary(self) -> str:
        """One line per population: box, points, clipped, data range, fill."""
        lines = []
        for p in self.pieces:
            box = ", ".join(f"[{lo:.3g}, {hi:.3g}]" for lo, hi in zip(p.low, p.high, strict=True))
            seen = ", ".join(
                f"[{lo:.3g}, {hi:.3g}]" for lo, hi in zip(p.data_low, p.data_high, strict=True)
            )
            lines.append(
                f"{p.term}[{p.piece}] box {box}: {p.points} points, {p.clipped} clipped, "
                f"data {seen}, fill {100 * p.fill:.0f}% of {p.bins}^{p.low.size} cells"
            )
        return "\n".join(lines)


def coverage_report(
    sf: SpikingFunction, inputs: np.ndarray, bins: int | None = None
) -> CoverageReport:
    """Coverage of ``sf``'s populations by the stacked inputs ``(M, d)``.

    ``bins`` cells per input dimension (None: 10 for boxes of up to two inputs, 5 beyond).
    """
    x = np.asarray(inputs, dtype=np.float64)
    sel, sat, _ = sf.route(x)
    out = []
    for t, (name, cols, pieces) in enumerate(
        zip(sf.term_names, sf.term_inputs, sf.pieces, strict=True)
    ):
        sub = x[:, list(cols)]
        k = len(cols)
        b = (10 if k <= 2 else 5) if bins is None else int(bins)
        for i, p in enumerate(pieces):
            rows = sel[:, t] == i
            seen = sub[rows]
            inside = seen[~sat[rows, t]]
            if inside.shape[0]:
                cell = np.floor((inside - p.low) / (p.high - p.low) * b).astype(np.int64)
                cell = np.clip(cell, 0, b - 1)
                fill = np.unique(cell, axis=0).shape[0] / float(b**k)
            else:
                fill = 0.0
            nan = np.full(k, np.nan)
            out.append(
                PieceCoverage(
                    term=name,
                    piece=i,
                    low=p.low,
                    high=p.high,
                    points=int(rows.sum()),
                    clipped=int(sat[rows, t].sum()),
                    data_low=seen.min(axis=0) if seen.size else nan,
                    data_high=seen.max(axis=0) if seen.size else nan,
                    fill=float(fill),
                    bins=b,
                )
            )
    return CoverageReport(tuple(out))


def plot_coverage(sf: SpikingFunction, inputs: np.ndarray, path: str | PathLike[str]) -> None:
    """Save one panel per population: a histogram of its input (one input) or a scatter of
    its first two inputs, with the box drawn. Needs matplotlib (the ``plot`` extra)."""
    save_figure(_coverage_figure(sf, inputs), path)


def _coverage_figure(sf: SpikingFunction, inputs: np.ndarray) -> Any:
    """The figure of :func:`plot_coverage` (a matplotlib Figure)."""
    x = np.asarray(inputs, dtype=np.float64)
    sel, _, _ = sf.route(x)
    panels = [(t, i) for t, ps in enumerate(sf.pieces) for i in range(len(ps))]
    fig = figure(figsize=(3.2 * len(panels), 3.0), constrained_layout=True)
    from matplotlib.patches import Rectangle
    axes = np.atleast_1d(fig.subplots(1, len(panels)))
    for ax, (t, i) in zip(axes, panels, strict=True):
        p, cols = sf.pieces[t][i], sf.term_inputs[t]
        seen = x[sel[:, t] == i][:, list(cols)]
        if len(cols) == 1:
            ax.hist(seen[:, 0], bins=40, color="tab:blue")
            for edge in (p.low[0], p.high[0]):
                ax.axvline(edge, color="tab:red", linestyle="--")
            ax.set_xlabel(f"input {cols[0]}")
            ax.set_ylabel("points per bin")
        else:
            ax.plot(seen[:, 0], seen[:, 1], ".", markersize=1, color="tab:blue")
            ax.add_patch(
                Rectangle(
                    (p.low[0], p.low[1]),
                    p.high[0] - p.low[0],
                    p.high[1] - p.low[1],
                    fill=False,
                    edgecolor="tab:red",
                    linestyle="--",
                )
            )
            ax.set_xlabel(f"input {cols[0]}")
            ax.set_ylabel(f"input {cols[1]}")
        ax.set_title(f"{sf.term_names[t]}[{i}]")
    return fig
