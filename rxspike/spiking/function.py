"""Generic builder of spiking functions: any ``f: R^d -> R^m`` written as a sum of terms.

A spiking function computes::

    f(x) = linear @ x + combine @ z(x) + offset,     z(x) = sum_k term_k(x[inputs_k])

where each *term* depends on a subset of the stacked input coordinates and is realised by LIF
populations (NEF, :mod:`rxspike.nef`) whose spikes are simulated event by event
(:mod:`rxspike.sim`). ``z`` lives in a shared ``q``-dimensional *sum space* (for the Mountain Car
``q = 1``: the velocity increment). A term may be split into several *pieces*, each one
population covering a box of the term's inputs (e.g. gravity for ``x < 0`` and ``x >= 0``).

Piece selection and saturation
    For every point and term, the piece whose box is nearest to the point is used (distance
    zero inside a box; ties go to the first piece listed), and the point is **clipped** to that
    box before it is encoded. So beyond the union of a term's boxes the term is flat: it keeps
    the value it has on the nearest boundary of the box (e.g. ``tanh(u)`` realised on
    ``[-3, 3]`` returns ``tanh(+-3)`` for any ``|u| > 3``). The other pieces of the term are
    *gated off* for that point (held silent, as by inhibition): they emit no spikes.

Two realisations (``form``)
    ``"direct"`` (default): each population's spikes are filtered (``exp(-t/tau_s)/tau_s``),
    averaged over the read-out window and decoded by its own function decoders; the decoded
    terms are summed into ``z``.
    ``"network"``: the populations project through the NEF weights ``w_ji = alpha_j e_j . d_i``
    onto one *output population* representing ``z`` (its domain defaults to the range of ``z``
    over the pieces' boxes); every input spike changes the synaptic current of every output
    neuron, and ``z`` is decoded from the output population's filtered spikes. Input spikes
    reach the output only when input neurons fire. Cost: (input spikes) x (output neurons)
    exact interval updates per point, less the output neurons that provably stay below
    threshold for the whole run (skipped exactly).

Reproducibility
    A build with a given seed is bit-identical across runs and processes (one
    ``numpy.random.SeedSequence`` spawns a child per population, then the initial voltages).
    By default the initial voltages drawn at build are reused for every evaluation, so the
    spiking function is a fixed deterministic function of its inputs (consistent sigma-point
    evaluations in the unscented transform). :meth:`SpikingFunction.with_voltage_rng` gives a
    copy that redraws them per evaluation from a numpy Generator.

Calling protocol
    :class:`SpikingFunction` is *batched* (``batched = True``, the protocol of
    :mod:`rxspike.approx.base`): ``sf(*inputs)`` takes one array ``(n, d_k)`` per input and
    returns ``(n, m)``, evaluating all ``n`` points in one simulator call.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from rxspike.errors import BuildError, SimulationError
from rxspike.nef import BuiltEnsemble, Decoders, Ensemble, LIFParams, LstsqL2, build_ensemble
from rxspike.sim import SpikeTrains, decoded_state, filtered_mean, simulate_constant
from rxspike.sim.backend import kernels

__all__ = [
    "FORMS",
    "BuiltPiece",
    "DecoderHook",
    "Evaluation",
    "OutputPopulation",
    "Piece",
    "Readout",
    "SpikingFunction",
    "SpikingFunctionSpec",
    "Term",
    "build_spiking_function",
]

FORMS = ("direct", "network")
_OUTPUT_MARGIN = 0.05  # default output domain: range of z widened by 5% of its span per side


@dataclass(frozen=True)
class Piece:
    """One population of a term, covering the box ``domain = (low, high)`` of the term's inputs
    (scalars or arrays of the term's input dimension) with ``n_neurons`` LIF neurons.

    ``remove_mean``: decode the term minus its mean over the box and add the mean back as a
    constant (cuts the error of a term with a large constant part, e.g. gravity for x >= 0).
    """

    domain: tuple
    n_neurons: int
    remove_mean: bool = False


@dataclass(frozen=True)
class Term:
    """A summand of ``z``: ``function(x[:, inputs])`` realised by ``pieces``.

    Args:
        name: label used in errors and results.
        inputs: indices of the stacked input coordinates the term reads.
        function: ``(n, len(inputs)) -> (n,)`` or ``(n, q)``: the term's value in sum space;
            vectorised, finite on every piece's box. None: the term is learned, its decoders
            come from data (the ``decoders`` hook of :func:`build_spiking_function`, used by
            :func:`rxspike.learning.fit_spiking_function`).
        pieces: one or more :class:`Piece` (selected per point as in the module docstring).
    """

    name: str
    inputs: tuple[int, ...]
    function: Callable[[np.ndarray], np.ndarray] | None
    pieces: tuple[Piece, ...]


@dataclass(frozen=True)
class OutputPopulation:
    """The output population of the network form: ``n_neurons`` neurons representing ``z`` on
    ``domain = (low, high)`` (None: the range of ``z`` over the pieces' boxes, widened by 5%)."""

    n_neurons: int = 100
    domain: tuple | None = None


@dataclass(frozen=True)
class Readout:
    """Spike read-out (seconds): each evaluation simulates ``[0, settle + window)`` and decodes
    the mean over ``[settle, settle + window]`` of the spike trains filtered by
    ``exp(-t/tau_s)/tau_s`` (``tau_s`` is also the synaptic time constant of the network form).
    """

    settle: float = 0.02
    window: float = 0.05
    tau_s: float = 0.005


@dataclass(frozen=True)
class SpikingFunctionSpec:
    """Description of a spiking function ``f(x) = linear @ x + combine @ z(x) + offset``.

    Args:
        input_sizes: dimension of each input, in calling order (e.g. ``(2, 1)`` for ``(s, u)``);
            the stacked input ``x`` has ``d = sum(input_sizes)`` coordinates.
        terms: the summands of ``z``.
        combine: ``(m, q)`` matrix from sum space to the output.
        linear: ``(m, d)`` exact linear pass-through of the inputs (None: zero).
        offset: ``(m,)`` constant (None: zero).
        output: output population of the network form (needed for ``form="network"``).
        readout: spike read-out times.
        lif, max_rates, intercepts, n_eval_points, solver: population parameters (see
            :class:`rxspike.nef.Ensemble`); the ridge ``LstsqL2(reg=0.02)`` is the default
            (nengo's 0.1 leaves up to 1.7% error on some seeds of a 100-neuron ``tanh``).
        name: label used in errors.
    """

    input_sizes: tuple[int, ...]
    terms: tuple[Term, ...]
    combine: np.ndarray
    linear: np.ndarray | None = None
    offset: np.ndarray | None = None
    output: OutputPopulation | None = None
    readout: Readout = field(default_factory=Readout)
    lif: LIFParams = field(default_factory=LIFParams)
    max_rates: tuple[float, float] = (200.0, 400.0)
    intercepts: tuple[float, float] = (-1.0, 0.9)
    n_eval_points: int | None = None
    solver: LstsqL2 = field(default_factory=lambda: LstsqL2(reg=0.02))
    name: str = "spiking function"


@dataclass(frozen=True, eq=False)
class BuiltPiece:
    """A built piece: the population, its box ``low``/``high`` ``(k,)`` and its initial
    voltages ``v0`` ``(n_neurons,)`` (normalised, in ``[0, 1)``)."""

    ensemble: BuiltEnsemble
    low: np.ndarray
    high: np.ndarray
    v0: np.ndarray


@dataclass(frozen=True, eq=False)
class Evaluation:
    """Result of :meth:`SpikingFunction.evaluate` for ``n`` points.

    Attributes:
        values: ``(n, m)`` the function's output.
        z: ``(n, q)`` the sum-space value used (direct: sum of ``terms``; network: decoded
            from the output population).
        terms: ``(n, n_terms, q)`` each term decoded directly from its population's spikes.
        pieces: ``(n, n_terms)`` index of the piece used per point and term.
        saturated: ``(n, n_terms)`` True where the point was clipped to the piece's box.
        input_spikes: spikes of the term populations; ``output_spikes``: of the output
            population (0 in the direct form).
        deliveries: synaptic events, input spikes x output neurons (0 in the direct form).
        updates: exact interval updates done by the network kernel: input spikes x output
            neurons that can reach threshold (the others are skipped exactly; 0 if direct).
    """

    values: np.ndarray
    z: np.ndarray
    terms: np.ndarray
    pieces: np.ndarray
    saturated: np.ndarray
    input_spikes: int
    output_spikes: int
    deliveries: int
    updates: int

    @property
    def events(self) -> int:
        """Spike events simulated (input plus output spikes)."""
        return self.input_spikes + self.output_spikes


@dataclass(frozen=True, eq=False)
class SpikingFunction:
    """A built spiking function (see the module docstring). Immutable; evaluate with
    ``sf(*inputs)`` (batched protocol) or :meth:`evaluate` on stacked points.

    Attributes:
        input_sizes, term_names, term_inputs: structure of the stacked input and the terms.
        pieces: per term, its :class:`BuiltPiece` tuple.
        combine ``(m, q)``, linear ``(m, d)``, offset ``(m,)``: the output map.
        output, output_v0: the output population of the network form and its initial voltages
            (None if not built).
        readout: read-out times. form: ``"direct"`` or ``"network"``. backend: simulator
            kernels (``auto``, ``numpy``, ``numba``). voltage_rng: None (fixed initial
            voltages) or the Generator that redraws them per evaluation. name: label.
    """

    input_sizes: tuple[int, ...]
    term_names: tuple[str, ...]
    term_inputs: tuple[tuple[int, ...], ...]
    pieces: tuple[tuple[BuiltPiece, ...], ...]
    combine: np.ndarray
    linear: np.ndarray
    offset: np.ndarray
    output: BuiltEnsemble | None
    output_v0: np.ndarray | None
    readout: Readout
    form: str = "direct"
    backend: str = "auto"
    voltage_rng: np.random.Generator | None = None
    name: str = "spiking function"
    tracer: Any = field(default=None, compare=False, repr=False)

    batched = True
    """Calling protocol flag of :mod:`rxspike.approx.base`: one call evaluates all points."""

    def __post_init__(self) -> None:
        if self.form not in FORMS:
            raise BuildError(f"{self.name}: form must be one of {FORMS}, got {self.form!r}")
        if self.form == "network" and self.output is None:
            raise BuildError(
                f"{self.name}: form='network' needs an output population (give "
                f"SpikingFunctionSpec.output when building)"
            )

    def __repr__(self) -> str:
        return (
            f"SpikingFunction({self.name!r}, form={self.form!r}, inputs={self.input_sizes}, "
            f"terms={self.term_names}, neurons={self.n_neurons})"
        )

    @property
    def dim_in(self) -> int:
        """``d``: coordinates of the stacked input."""
        return int(sum(self.input_sizes))

    @property
    def dim_out(self) -> int:
        """``m``: output dimension."""
        return self.combine.shape[0]

    @property
    def dim_sum(self) -> int:
        """``q``: sum-space dimension."""
        return self.combine.shape[1]

    @property
    def n_neurons(self) -> int:
        """Neurons in all populations (the output population included, if built)."""
        n = sum(p.ensemble.n_neurons for ps in self.pieces for p in ps)
        return n + (self.output.n_neurons if self.output is not None else 0)

    def with_form(self, form: str) -> SpikingFunction:
        """The same populations evaluated by the other realisation (``direct``/``network``)."""
        return replace(self, form=form, tracer=None)

    def with_backend(self, backend: str) -> SpikingFunction:
        """The same function simulated by other kernels (``auto``, ``numpy``, ``numba``)."""
        return replace(self, backend=backend, tracer=None)

    def with_voltage_rng(self, rng: np.random.Generator | None) -> SpikingFunction:
        """A copy that redraws all initial voltages ``U(0, 1)`` per evaluation from ``rng``
        (None: back to the fixed build-time voltages). The copy uses ``rng`` itself, not a copy
        of it: two functions given the same Generator draw from one stream.

        Copies made by the ``with_*`` methods start without a tracer."""
        if rng is not None and not isinstance(rng, np.random.Generator):
            raise BuildError(f"{self.name}: voltage_rng must be a numpy Generator or None")
        return replace(self, voltage_rng=rng, tracer=None)

    def __call__(self, *inputs: np.ndarray) -> np.ndarray:
        """Batched evaluation: one array ``(n, d_k)`` per input (``(n,)`` if ``d_k = 1``),
        in the order of ``input_sizes``; returns ``(n, m)``."""
        if len(inputs) != len(self.input_sizes):
            raise SimulationError(
                f"{self.name}: expected {len(self.input_sizes)} inputs of sizes "
                f"{self.input_sizes}, got {len(inputs)}"
            )
        cols = []
        for k, (arr, size) in enumerate(zip(inputs, self.input_sizes, strict=True)):
            a = np.asarray(arr, dtype=float)
            if a.ndim == 1 and size == 1:
                a = a[:, None]
            if a.ndim != 2 or a.shape[1] != size:
                raise SimulationError(
                    f"{self.name}: input {k} must have shape (n, {size}), got {np.shape(arr)}"
                )
            cols.append(a)
        if len({c.shape[0] for c in cols}) != 1:
            raise SimulationError(
                f"{self.name}: inputs have different numbers of points {[c.shape[0] for c in cols]}"
            )
        return self.evaluate(np.concatenate(cols, axis=1)).values

    def evaluate(self, points: np.ndarray) -> Evaluation:
        """Evaluate stacked input points ``(n, d)`` through the event simulator (one kernel call
        for all term populations; in the network form one more for the output population).

        Raises:
            SimulationError: wrong shape or a NaN/inf coordinate (named by point and column).
        """
        x = self._check_points(points)
        n = x.shape[0]
        sel, sat, jobs = self.route(x)
        results = self._simulate_terms(jobs)
        if self.tracer is not None:
            self._trace(jobs, results)
        terms = np.zeros((n, len(self.pieces), self.dim_sum))
        for (t, _, rows, _), res in zip(jobs, results, strict=True):
            terms[rows, t] = res.decoded
        input_spikes = sum(r.events for r in results)
        if self.form == "direct":
            z, out_spikes, updates, deliveries = terms.sum(axis=1), 0, 0, 0
        else:
            z, out_spikes, updates = self._network(sel, jobs, results, n)
            deliveries = input_spikes * self.output.n_neurons
        values = x @ self.linear.T + z @ self.combine.T + self.offset
        return Evaluation(values, z, terms, sel, sat, input_spikes, out_spikes, deliveries, updates)

    def set_tracer(self, tracer: Any) -> None:
        """Record the spikes of every evaluation into ``tracer`` (None: stop): populations
        are named ``"<term>[<piece>]"``, batch indices are the evaluated points."""
        object.__setattr__(self, "tracer", tracer)

    def population_names(self) -> list[str]:
        """Names of the term populations, as used in traces."""
        return [
            f"{name}[{k}]"
            for name, ps in zip(self.term_names, self.pieces, strict=True)
            for k in range(len(ps))
        ]

    # -- internals ------------------------------------------------------------------------

    def _trace(self, jobs: list, results: list) -> None:
        evaluation = self.tracer.next_evaluation()
        for (t, k, rows, _), res in zip(jobs, results, strict=True):
            self.tracer.spike_trains(
                f"{self.term_names[t]}[{k}]", res.spikes, evaluation=evaluation, batch_ids=rows
            )

    def _check_points(self, points: np.ndarray) -> np.ndarray:
        x = np.asarray(points, dtype=float)
        if x.ndim != 2 or x.shape[1] != self.dim_in:
            raise SimulationError(
                f"{self.name}: points must have shape (n, {self.dim_in}), got {np.shape(points)}"
            )
        bad = ~np.isfinite(x)
        if bad.any():
            i, j = (int(v[0]) for v in np.nonzero(bad))
            raise SimulationError(
                f"{self.name}: input point {i} has a non-finite coordinate {j} ({x[i, j]})"
            )
        return x

    def route(
        self, points: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int, np.ndarray, np.ndarray]]]:
        """Which population sees which point, and with which (clipped) input.

        Args:
            points: stacked inputs ``(n, d)``, finite.

        Returns:
            ``(pieces, saturated, jobs)``: the piece index per point and term ``(n, n_terms)``,
            whether the point was clipped to that piece's box ``(n, n_terms)``, and one job
            ``(term, piece, rows, inputs)`` per population with at least one point: the point
            indices ``rows`` ``(r,)`` and their clipped term inputs ``(r, k)``.
        """
        x = self._check_points(points)
        n = x.shape[0]
        sel = np.zeros((n, len(self.pieces)), dtype=np.int64)
        sat = np.zeros((n, len(self.pieces)), dtype=bool)
        jobs = []
        for t, (cols, pieces) in enumerate(zip(self.term_inputs, self.pieces, strict=True)):
            sub = x[:, list(cols)]
            if len(pieces) > 1:
                dist = np.stack(
                    [
                        np.linalg.norm(
                            np.maximum(np.maximum(p.low - sub, sub - p.high), 0.0), axis=1
                        )
                        for p in pieces
                    ],
                    axis=1,
                )
                sel[:, t] = np.argmin(dist, axis=1)
            for k, p in enumerate(pieces):
                rows = np.flatnonzero(sel[:, t] == k)
                if rows.size == 0:
                    continue
                raw = sub[rows]
                clipped = np.clip(raw, p.low, p.high)
                sat[rows, t] = np.any(clipped != raw, axis=1)
                jobs.append((t, k, rows, clipped))
        return sel, sat, jobs

    def _voltages(self, n_rows: int, v0: np.ndarray) -> np.ndarray:
        if self.voltage_rng is None:
            return np.broadcast_to(v0, (n_rows, v0.shape[0]))
        return self.voltage_rng.uniform(0.0, 1.0, size=(n_rows, v0.shape[0]))

    def _simulate_terms(self, jobs: list) -> list:
        if not jobs:
            return []
        ens = [self.pieces[t][k].ensemble for t, k, _, _ in jobs]
        v0 = [self._voltages(rows.size, self.pieces[t][k].v0) for t, k, rows, _ in jobs]
        r = self.readout
        return simulate_constant(
            ens,
            [c for _, _, _, c in jobs],
            window=r.window,
            settle=r.settle,
            tau_s=r.tau_s,
            initial_voltage=v0,
            backend=self.backend,
        )

    def _network(
        self, sel: np.ndarray, jobs: list, results: list, n: int
    ) -> tuple[np.ndarray, int, int]:
        """Output-population read-out of ``z`` driven by the term populations' spikes:
        ``(z (n, q), output spikes, kernel interval updates)``."""
        post, r = self.output, self.readout
        lif = post.lif
        tau_s, t_end = r.tau_s, r.settle + r.window
        # per point: merged input events in time order and the decoded synaptic state
        parts_t: list[list[np.ndarray]] = [[] for _ in range(n)]
        parts_d: list[list[np.ndarray]] = [[] for _ in range(n)]
        const = np.zeros((n, self.dim_sum))
        for (t, k, rows, _), res in zip(jobs, results, strict=True):
            ens = self.pieces[t][k].ensemble
            trains = res.spikes
            const[rows] += ens.decoders.offset
            for b, row in enumerate(rows):
                lo = trains.offsets[b * trains.n_neurons]
                hi = trains.offsets[(b + 1) * trains.n_neurons]
                counts = trains.counts[b]
                parts_t[row].append(trains.times[lo:hi])
                parts_d[row].append(ens.decoders.matrix[np.repeat(np.arange(counts.size), counts)])
        ev_t, states = [], []
        for row in range(n):
            t_all = np.concatenate(parts_t[row])
            order = np.argsort(t_all, kind="stable")
            ev_t.append(t_all[order])
            states.append(decoded_state(t_all[order], np.concatenate(parts_d[row])[order], tau_s))
        k_enc = post.scaled_encoders / lif.span
        v0_all = self._voltages(n, self.output_v0)
        # the mean-removed offsets of the active pieces are constant drive: group points by it
        z = np.zeros((n, self.dim_sum))
        out_spikes = updates = 0
        groups = np.unique(sel, axis=0, return_inverse=True)[1].reshape(-1)
        for g in np.unique(groups):
            rows = np.flatnonzero(groups == g)
            beta = (post.effective_bias + post.scaled_encoders @ const[rows[0]]) / lif.span
            # exact pruning: the drive K_j . s(t) peaks right after an event (it decays between
            # events), so a neuron whose current stays below threshold never fires
            s_hi = np.max([states[i].max(axis=0, initial=0.0) for i in rows], axis=0)
            s_lo = np.min([states[i].min(axis=0, initial=0.0) for i in rows], axis=0)
            peak = beta + np.maximum(k_enc * s_hi, k_enc * s_lo).sum(axis=1)
            live = np.flatnonzero(peak >= 1.0)
            counts = np.zeros((rows.size, post.n_neurons), dtype=np.int64)
            times, counts[:, live] = _post_spikes(
                self.backend,
                [ev_t[i] for i in rows],
                [states[i] for i in rows],
                np.ascontiguousarray(k_enc[live]),
                np.ascontiguousarray(beta[live]),
                np.ascontiguousarray(v0_all[np.ix_(rows, live)]),
                lif,
                tau_s,
                t_end,
            )
            trains = SpikeTrains.from_counts(times, counts)
            z[rows] = post.decode(filtered_mean(trains, r.settle, t_end, tau_s))
            out_spikes += trains.n_spikes
            updates += live.size * sum(ev_t[i].size for i in rows)
        return z, out_spikes, updates


_TOL = 1e-12  # seconds: tolerance on each output spike time


def _post_spikes(
    backend: str,
    ev_t: list[np.ndarray],
    states: list[np.ndarray],
    k_enc: np.ndarray,
    beta: np.ndarray,
    v0: np.ndarray,
    lif: LIFParams,
    tau_s: float,
    t_end: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Output spikes (flat times sorted by batch, neuron, time; counts ``(b, n)``) through the
    simulator's network kernels (the same calls as :func:`rxspike.sim.simulate_network`, which
    takes a single pre population, random initial voltages and one post bias for the batch)."""
    name, kern = kernels(backend)
    if name == "numpy":
        drives = [s @ k_enc.T for s in states]
        return kern.network_post(
            ev_t, drives, beta, v0, lif.tau_rc, lif.tau_ref, tau_s, t_end, _TOL
        )
    ev_off = np.zeros(len(ev_t) + 1, dtype=np.int64)
    np.cumsum([t.size for t in ev_t], out=ev_off[1:])
    flat_t = np.concatenate(ev_t)
    flat_s = np.ascontiguousarray(np.concatenate(states))
    cap = int(t_end / max(lif.tau_ref, 1e-4)) + 2
    while True:
        out, counts, overflow = kern.network_post(
            flat_t,
            ev_off,
            flat_s,
            np.ascontiguousarray(k_enc),
            beta,
            v0,
            lif.tau_rc,
            lif.tau_ref,
            tau_s,
            t_end,
            _TOL,
            cap,
        )
        if not overflow:
            break
        cap *= 4
    mask = np.arange(cap)[None, None, :] < counts[:, :, None]
    return out[mask], counts


# -- build ---------------------------------------------------------------------------------


def _box(term: Term, piece: Piece, k: int) -> tuple[np.ndarray, np.ndarray]:
    dim = len(term.inputs)
    try:
        low, high = piece.domain
    except (TypeError, ValueError) as exc:
        raise BuildError(f"term {term.name!r} piece {k}: domain must be (low, high)") from exc
    low = np.broadcast_to(np.asarray(low, dtype=float), (dim,)).copy()
    high = np.broadcast_to(np.asarray(high, dtype=float), (dim,)).copy()
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high > low)):
        raise BuildError(
            f"term {term.name!r} piece {k}: domain needs finite low < high, got ({low}, {high})"
        )
    return low, high


def _term_function(term: Term, q: int) -> Callable[[np.ndarray], np.ndarray]:
    def f(x: np.ndarray) -> np.ndarray:
        y = np.asarray(term.function(x), dtype=float)
        if y.ndim == 1:
            y = y[:, None]
        if y.shape != (x.shape[0], q):
            raise BuildError(
                f"term {term.name!r}: function must return ({x.shape[0]},) or "
                f"({x.shape[0]}, {q}) values for {x.shape[0]} points, got {y.shape}"
            )
        return y

    return f


def _matrix(spec: SpikingFunctionSpec, what: str, value: object, shape: tuple) -> np.ndarray:
    arr = np.zeros(shape) if value is None else np.array(value, dtype=float)
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise BuildError(f"{spec.name}: {what} must be finite with shape {shape}, got {arr.shape}")
    arr.flags.writeable = False
    return arr


def _check_spec(spec: SpikingFunctionSpec) -> tuple[int, int, int]:
    sizes = tuple(int(s) for s in spec.input_sizes)
    if not sizes or min(sizes) < 1:
        raise BuildError(f"{spec.name}: input_sizes must be positive, got {spec.input_sizes}")
    d = sum(sizes)
    combine = np.asarray(spec.combine, dtype=float)
    if combine.ndim != 2:
        raise BuildError(f"{spec.name}: combine must be an (m, q) matrix, got {combine.shape}")
    if not spec.terms:
        raise BuildError(f"{spec.name}: needs at least one term")
    for term in spec.terms:
        cols = tuple(term.inputs)
        if not cols or any(not 0 <= int(c) < d for c in cols) or len(set(cols)) != len(cols):
            raise BuildError(
                f"{spec.name}: term {term.name!r} inputs {cols} must be distinct indices in "
                f"[0, {d})"
            )
        if not term.pieces:
            raise BuildError(f"{spec.name}: term {term.name!r} needs at least one piece")
        for k, piece in enumerate(term.pieces):
            if int(piece.n_neurons) < 1:
                raise BuildError(f"{spec.name}: term {term.name!r} piece {k} needs n_neurons >= 1")
    r = spec.readout
    for what, val, ok in (
        ("readout.settle", r.settle, r.settle >= 0),
        ("readout.window", r.window, r.window > 0),
        ("readout.tau_s", r.tau_s, r.tau_s > 0),
    ):
        if not (np.isfinite(val) and ok):
            raise BuildError(f"{spec.name}: {what} out of range: {val}")
    if abs(r.tau_s - spec.lif.tau_rc) <= 1e-9 * spec.lif.tau_rc:
        raise BuildError(f"{spec.name}: readout.tau_s must differ from lif.tau_rc")
    return d, combine.shape[0], combine.shape[1]


DecoderHook = Callable[[SpikingFunction], Sequence[Sequence[Decoders]]]
"""``hook(draft) -> decoders``: term decoders solved some other way than from the terms'
functions (e.g. from data). ``draft`` is the direct-form function of the built term populations
(no output population; its decoders are placeholders, only its populations and :meth:`route`
are meant to be used); the result holds one :class:`~rxspike.nef.Decoders` with ``q`` outputs
per piece, nested as ``draft.pieces``."""


def build_spiking_function(
    spec: SpikingFunctionSpec,
    seed: int | None = None,
    *,
    form: str = "direct",
    backend: str = "auto",
    decoders: DecoderHook | None = None,
) -> SpikingFunction:
    """Build every population of ``spec`` once: encoders, gains, biases, decoders and the fixed
    initial voltages.

    ``decoders``: solve the term decoders with this hook instead of from the terms' functions
    (which may then be None); it runs after the term populations are built and before the
    output population, whose default domain is then the range of the decoded terms at the
    pieces' evaluation points.

    Seeding: ``numpy.random.SeedSequence(seed)`` spawns one child per piece (terms in order,
    pieces in order), one for the output population and one for the initial voltages, so the
    build is bit-identical for the same seed and adding the output population does not change
    the term populations. ``seed=None`` draws fresh OS entropy.

    Raises:
        BuildError: a malformed spec (names the term and piece) or a failed decoder solve.
    """
    d, m, q = _check_spec(spec)
    combine = _matrix(spec, "combine", spec.combine, (m, q))
    linear = _matrix(spec, "linear", spec.linear, (m, d))
    offset = _matrix(spec, "offset", spec.offset, (m,))
    n_pieces = sum(len(t.pieces) for t in spec.terms)
    children = np.random.SeedSequence(seed).spawn(n_pieces + 2)
    volt_rng = np.random.default_rng(children[-1])
    built: list[tuple[BuiltPiece, ...]] = []
    child = 0
    for term in spec.terms:
        if term.function is None and decoders is None:
            raise BuildError(
                f"{spec.name}: term {term.name!r} has no function; give one, or fit its "
                f"decoders from data (rxspike.learning.fit_spiking_function)"
            )
        f = None if decoders is not None else _term_function(term, q)
        pieces = []
        for k, piece in enumerate(term.pieces):
            low, high = _box(term, piece, k)
            mean = piece.remove_mean and f is not None
            ens = build_ensemble(
                _ensemble(spec, piece.n_neurons, (low, high), f, mean),
                np.random.default_rng(children[child]),
            )
            child += 1
            v0 = volt_rng.uniform(0.0, 1.0, size=ens.n_neurons)
            pieces.append(BuiltPiece(ens, low, high, v0))
        built.append(tuple(pieces))
    if decoders is not None:
        built = _hook_decoders(spec, decoders, built, combine, linear, offset, q)
    z_low, z_high = np.zeros(q), np.zeros(q)
    for term, pieces in zip(spec.terms, built, strict=True):
        f = None if decoders is not None else _term_function(term, q)
        t_low, t_high = np.full(q, np.inf), np.full(q, -np.inf)
        for p in pieces:
            points = p.ensemble.from_unit(p.ensemble.eval_points).clip(p.low, p.high)
            values = p.ensemble.decode_rates(points) if f is None else f(points)
            t_low, t_high = np.minimum(t_low, values.min(0)), np.maximum(t_high, values.max(0))
        z_low, z_high = z_low + t_low, z_high + t_high
    output = output_v0 = None
    if spec.output is not None:
        if spec.output.domain is None:
            pad = _OUTPUT_MARGIN * np.maximum(z_high - z_low, 1e-12)
            domain = (z_low - pad, z_high + pad)
        else:
            domain = spec.output.domain
        output = build_ensemble(
            _ensemble(spec, spec.output.n_neurons, domain, None, False, q),
            np.random.default_rng(children[n_pieces]),
        )
        output_v0 = volt_rng.uniform(0.0, 1.0, size=output.n_neurons)
    return SpikingFunction(
        input_sizes=tuple(int(s) for s in spec.input_sizes),
        term_names=tuple(t.name for t in spec.terms),
        term_inputs=tuple(tuple(int(c) for c in t.inputs) for t in spec.terms),
        pieces=tuple(built),
        combine=combine,
        linear=linear,
        offset=offset,
        output=output,
        output_v0=output_v0,
        readout=spec.readout,
        form=form,
        backend=backend,
        name=spec.name,
    )


def _hook_decoders(
    spec: SpikingFunctionSpec,
    hook: DecoderHook,
    built: list[tuple[BuiltPiece, ...]],
    combine: np.ndarray,
    linear: np.ndarray,
    offset: np.ndarray,
    q: int,
) -> list[tuple[BuiltPiece, ...]]:
    draft = SpikingFunction(
        input_sizes=tuple(int(s) for s in spec.input_sizes),
        term_names=tuple(t.name for t in spec.terms),
        term_inputs=tuple(tuple(int(c) for c in t.inputs) for t in spec.terms),
        pieces=tuple(built),
        combine=combine,
        linear=linear,
        offset=offset,
        output=None,
        output_v0=None,
        readout=spec.readout,
        name=spec.name,
    )
    solved = hook(draft)
    out = []
    for term, pieces, decs in zip(spec.terms, built, solved, strict=True):
        if len(decs) != len(pieces):
            raise BuildError(
                f"{spec.name}: decoders hook gave {len(decs)} decoders for the "
                f"{len(pieces)} pieces of term {term.name!r}"
            )
        row = []
        for k, (p, dec) in enumerate(zip(pieces, decs, strict=True)):
            shape = (p.ensemble.n_neurons, q)
            ok = dec.matrix.shape == shape and dec.offset.shape == (q,)
            if not (ok and np.all(np.isfinite(dec.matrix)) and np.all(np.isfinite(dec.offset))):
                raise BuildError(
                    f"{spec.name}: term {term.name!r} piece {k}: hook decoders must be finite "
                    f"with matrix {shape} and offset ({q},), got {dec.matrix.shape}, "
                    f"{dec.offset.shape}"
                )
            row.append(replace(p, ensemble=p.ensemble.with_decoders(dec)))
        out.append(tuple(row))
    return out


def _ensemble(
    spec: SpikingFunctionSpec,
    n: int,
    domain: tuple,
    function: Callable[[np.ndarray], np.ndarray] | None,
    remove_mean: bool,
    dimensions: int | None = None,
) -> Ensemble:
    dims = len(np.atleast_1d(domain[0])) if dimensions is None else dimensions
    return Ensemble(
        n_neurons=int(n),
        dimensions=dims,
        domain=domain,
        function=function,
        remove_mean=remove_mean,
        lif=spec.lif,
        max_rates=spec.max_rates,
        intercepts=spec.intercepts,
        n_eval_points=spec.n_eval_points,
        solver=spec.solver,
    )
