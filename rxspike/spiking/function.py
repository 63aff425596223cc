"""Generic builder of spiking functions: any ``f: R^d -> R^m`` written as a sum of terms.

A spiking function computes::

    f(x) = linear @ x + combine @ z(x) + offset,     z(x) = sum_k term_k(x[inputs_k])

where each *term* depends on a subset of the stacked input coordinates and is realised by LIF
populations (NEF, :mod:`rxspike.nef`) whose spikes are simulated event by event
(:mod:`rxspike.sim`). ``z`` lives in a shared ``q``-dimensional *sum space* (for a transition whose
terms are forces, ``q = 1``: the velocity increment). A term may be split into several *pieces*,
each one population covering a box of the term's inputs (e.g. gravity for ``x < 0`` and ``x >= 0``).

Piece selection and saturation
    For every point and term, the piece whose box is nearest to the point is used (distance
    zero inside a box; ties go to the first piece listed), and the point is **clipped** to that
    box before it is encoded. So beyond the union of a term's boxes the term is flat: it keeps
    the value it has on the nearest boundary of the box (e.g. ``tanh(u)`` realised on
    ``[-3, 3]`` returns ``tanh(+-3)`` for any ``|u| > 3``). The other pieces of the term are
    *gated off* for that point (held silent, as by inhibition): they emit no spikes.

Two realisations (``form``)
    ``"network"`` (default; the paper's sec. 3.6): the populations project through the NEF
    weights ``w_ji = alpha_j e_j . d_i`` onto one *output population* representing ``z`` (its
    domain defaults to the range of ``z`` over the pieces' boxes); an input spike reaches the
    output only when its neuron fires, and only the output population is decoded (its
    filtered spikes). Cost: O(input spikes) for the shared decoded synaptic state plus a few
    exact checks per output spike (the simulator skips, by bounds, the intervals in which an
    output neuron cannot reach threshold; :mod:`rxspike.sim.feedforward`).
    ``"direct"`` (faster, not the paper's): each population's spikes are filtered
    (``exp(-t/tau_s)/tau_s``), averaged over the read-out window and decoded by its own
    function decoders; the decoded terms are summed into ``z``.
    Both build one :class:`rxspike.sim.Network` per evaluation and run it with
    :func:`rxspike.sim.simulate` (feed-forward implementation).

Nothing silent
    Every evaluation counts, per population, the points clipped to its box
    (:attr:`Evaluation.clipped`) and returns every population's spikes
    (:attr:`Evaluation.spikes`).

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
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from rxspike.errors import BuildError, SimulationError
from rxspike.nef import BuiltEnsemble, Decoders, Ensemble, LIFParams, LstsqL2, build_ensemble
from rxspike.sim import (
    Connection,
    Network,
    Population,
    SimulationResult,
    SpikeTrains,
    simulate,
)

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
"""The forms of a spiking function: ``"direct"`` (each population's decoded term, summed) and
``"network"`` (the paper's P -> Q form: the populations project onto an output population,
which is decoded)."""
_Job = tuple[int, int, np.ndarray, np.ndarray]
"""One population's share of an evaluation: (term, piece, rows of the points, clipped inputs)."""
_OUTPUT_MARGIN = 0.05  # default output domain: range of z widened by 5% of its span per side


@dataclass(frozen=True)
class Piece:
    """One population of a term, covering the box ``domain = (low, high)`` of the term's inputs
    (scalars or arrays of the term's input dimension) with ``n_neurons`` LIF neurons.

    ``remove_mean``: decode the term minus its mean over the box and add the mean back as a
    constant (cuts the error of a term with a large constant part, e.g. gravity for x >= 0).
    """

    domain: tuple[ArrayLike, ArrayLike]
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
    ``domain = (low, high)`` (None: the range of ``z`` over the pieces' boxes, widened by 5%),
    with maximum rates drawn from ``max_rates`` (Hz; None: the spec's ``max_rates``)."""

    n_neurons: int = 100
    domain: tuple[ArrayLike, ArrayLike] | None = None
    max_rates: tuple[float, float] | None = None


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
        lif: population parameter (see :class:`rxspike.nef.Ensemble`).
        max_rates: population parameter (see :class:`rxspike.nef.Ensemble`), Hz.
        intercepts: population parameter (see :class:`rxspike.nef.Ensemble`).
        n_eval_points: population parameter (see :class:`rxspike.nef.Ensemble`).
        solver: population parameter (see :class:`rxspike.nef.Ensemble`); the ridge
            ``LstsqL2(reg=0.02)`` is the default (nengo's 0.1 leaves up to 1.7% error on some
            seeds of a 100-neuron ``tanh``).
        name: label used in errors.
    """

    input_sizes: tuple[int, ...]
    terms: tuple[Term, ...]
    combine: np.ndarray
    linear: np.ndarray | None = None
    offset: np.ndarray | None = None
    output: OutputPopulation | None = field(default_factory=OutputPopulation)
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


OUTPUT_NAME = "output"
"""Population name of the network form's output population (in spike batches and traces)."""


@dataclass(frozen=True, eq=False)
class PopulationSpikes:
    """The spikes of one population in one evaluation of ``n`` points: ``trains``
    ``(n, n_neurons)``, row ``r`` for point ``r`` (empty for a point the population did not
    see: a gated-off piece)."""

    population: str
    trains: SpikeTrains


@dataclass(frozen=True, eq=False)
class Evaluation:
    """Result of :meth:`SpikingFunction.evaluate` for ``n`` points.

    Attributes:
        values: ``(n, m)`` the function's output.
        z: ``(n, q)`` the sum-space value used (direct: sum of ``terms``; network: decoded
            from the output population).
        terms: direct form: ``(n, n_terms, q)`` each term decoded from its population's
            spikes; network form: None (only the output population is decoded).
        pieces: ``(n, n_terms)`` index of the piece used per point and term.
        saturated: ``(n, n_terms)`` True where the point was clipped to the piece's box.
        clipped: per population (``"<term>[<piece>]"``), the points of this evaluation whose
            input was clipped to its domain (every population listed, zeros included).
        spikes: the spikes of every population that saw a point (term populations in order,
            then the output population in the network form).
        input_spikes: spikes of the term populations; ``output_spikes``: of the output
            population (0 in the direct form).
        deliveries: synaptic events, input spikes x output neurons (0 in the direct form).
        updates: exact (neuron, interval) checks done by the network kernel; the intervals in
            which a neuron provably cannot reach threshold are skipped (0 in the direct form).
    """

    values: np.ndarray
    z: np.ndarray
    terms: np.ndarray | None
    pieces: np.ndarray
    saturated: np.ndarray
    clipped: dict[str, int]
    spikes: tuple[PopulationSpikes, ...]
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
        return int(self.combine.shape[0])

    @property
    def dim_sum(self) -> int:
        """``q``: sum-space dimension."""
        return int(self.combine.shape[1])

    @property
    def n_neurons(self) -> int:
        """Neurons in all populations (the output population included, if built)."""
        n = sum(p.ensemble.n_neurons for ps in self.pieces for p in ps)
        return n + (self.output.n_neurons if self.output is not None else 0)

    def with_form(self, form: str) -> SpikingFunction:
        """The same populations evaluated by the other realisation (``direct``/``network``)."""
        return replace(self, form=form)

    def with_backend(self, backend: str) -> SpikingFunction:
        """The same function simulated by other kernels (``auto``, ``numpy``, ``numba``)."""
        return replace(self, backend=backend)

    def with_voltage_rng(self, rng: np.random.Generator | None) -> SpikingFunction:
        """A copy that redraws all initial voltages ``U(0, 1)`` per evaluation from ``rng``
        (None: back to the fixed build-time voltages). The copy uses ``rng`` itself, not a copy
        of it: two functions given the same Generator draw from one stream."""
        if rng is not None and not isinstance(rng, np.random.Generator):
            raise BuildError(f"{self.name}: voltage_rng must be a numpy Generator or None")
        return replace(self, voltage_rng=rng)

    def __call__(self, *inputs: np.ndarray) -> np.ndarray:
        """Batched evaluation: one array ``(n, d_k)`` per input (``(n,)`` if ``d_k = 1``),
        in the order of ``input_sizes``; returns ``(n, m)``."""
        return self.evaluate(self.stack_inputs(*inputs)).values

    def stack_inputs(self, *inputs: np.ndarray) -> np.ndarray:
        """The inputs of :meth:`__call__` stacked into points ``(n, d)`` (checked)."""
        if len(inputs) != len(self.input_sizes):
            raise SimulationError(
                f"{self.name}: expected {len(self.input_sizes)} inputs of sizes "
                f"{self.input_sizes}, got {len(inputs)}"
            )
        cols = []
        for k, (arr, size) in enumerate(zip(inputs, self.input_sizes, strict=True)):
            a = np.asarray(arr, dtype=np.float64)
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
        return np.concatenate(cols, axis=1)

    def make_node(self, name: str, inputs: Sequence[Any], out: Any, method: Any = None) -> Any:
        """The graph node evaluating this function: a :class:`rxspike.spiking.SpikingNode`
        (streams its spikes, counts clipped inputs). Used by the agent's graph builders."""
        from rxspike.spiking.node import SpikingNode

        return SpikingNode(name, inputs, out, self, method)

    def evaluate(self, points: np.ndarray) -> Evaluation:
        """Evaluate stacked input points ``(n, d)`` through the event simulator (one kernel call
        for all term populations; in the network form one more for the output population).

        Raises:
            SimulationError: wrong shape or a NaN/inf coordinate (named by point and column).
        """
        x = self._check_points(points)
        n = x.shape[0]
        sel, sat, jobs = self._route(x)
        plan = self._plan
        job_names = [plan.names[t][k] for t, k, _, _ in jobs]
        clipped = dict.fromkeys(plan.all_names, 0)
        for (t, _, rows, _), name in zip(jobs, job_names, strict=True):
            clipped[name] = int(np.count_nonzero(sat[rows, t]))
        run = self._simulate(jobs, job_names, n)
        activity = run.activity
        assert activity is not None  # _simulate asks for the read-out
        spikes = [PopulationSpikes(name, run.spikes[name]) for name in job_names]
        input_spikes = sum(p.trains.n_spikes for p in spikes)
        if self.form == "direct":
            terms = np.zeros((n, len(self.pieces), self.dim_sum))
            for (t, k, rows, _), name in zip(jobs, job_names, strict=True):
                act = activity[name][rows]
                terms[rows, t] = self.pieces[t][k].ensemble.decode(act)
            z, out_spikes, updates, deliveries = terms.sum(axis=1), 0, 0, 0
        else:
            terms = None
            out_trains = run.spikes[OUTPUT_NAME]
            output = self.output
            assert output is not None  # the network form has one (__post_init__)
            z = output.decode(activity[OUTPUT_NAME])
            spikes.append(PopulationSpikes(OUTPUT_NAME, out_trains))
            out_spikes, updates = out_trains.n_spikes, run.n_updates
            deliveries = input_spikes * output.n_neurons
        values = x @ self.linear.T + z @ self.combine.T + self.offset
        return Evaluation(
            values,
            z,
            terms,
            sel,
            sat,
            clipped,
            tuple(spikes),
            input_spikes,
            out_spikes,
            deliveries,
            updates,
        )

    def population_names(self) -> list[str]:
        """Names of the term populations (``"<term>[<piece>]"``), as in spike batches, clip
        counts and traces; the network form's output population is :data:`OUTPUT_NAME`."""
        return [
            f"{name}[{k}]"
            for name, ps in zip(self.term_names, self.pieces, strict=True)
            for k in range(len(ps))
        ]

    # -- internals ------------------------------------------------------------------------

    @cached_property
    def _plan(self) -> _Plan:
        """What every evaluation reuses, derived once from the build (names, the output
        population's drive matrices, the validated connections)."""
        names = []
        at = iter(self.population_names())
        for ps in self.pieces:
            names.append([next(at) for _ in ps])
        columns = [np.array(cols, dtype=np.intp) for cols in self.term_inputs]
        boxes = [
            (np.stack([p.low for p in ps])[None], np.stack([p.high for p in ps])[None])
            for ps in self.pieces
        ]
        flat = [n for ns in names for n in ns]
        if self.output is None:
            return _Plan(names, flat, columns, boxes, None, None, {})
        post = self.output
        k_enc = post.scaled_encoders / post.lif.span  # one array: the connections share s(t)
        conns = {
            (t, k): Connection(
                names[t][k],
                OUTPUT_NAME,
                self.readout.tau_s,
                encoders=k_enc,
                decoders=p.ensemble.decoders.matrix,
            )
            for t, ps in enumerate(self.pieces)
            for k, p in enumerate(ps)
        }
        return _Plan(
            names,
            flat,
            columns,
            boxes,
            post.effective_bias[None, :],
            np.ascontiguousarray(post.scaled_encoders.T),
            conns,
        )

    def _check_points(self, points: np.ndarray) -> np.ndarray:
        x = np.asarray(points, dtype=np.float64)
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
    ) -> tuple[np.ndarray, np.ndarray, list[_Job]]:
        """Which population sees which point, and with which (clipped) input.

        Args:
            points: stacked inputs ``(n, d)``, finite.

        Returns:
            ``(pieces, saturated, jobs)``: the piece index per point and term ``(n, n_terms)``,
            whether the point was clipped to that piece's box ``(n, n_terms)``, and one job
            ``(term, piece, rows, inputs)`` per population with at least one point: the point
            indices ``rows`` ``(r,)`` and their clipped term inputs ``(r, k)``.
        """
        return self._route(self._check_points(points))

    def _route(
        self, x: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int, np.ndarray, np.ndarray]]]:
        n = x.shape[0]
        plan = self._plan
        sel = np.zeros((n, len(self.pieces)), dtype=np.int64)
        sat = np.zeros((n, len(self.pieces)), dtype=bool)
        jobs: list[_Job] = []
        for t, (cols, pieces) in enumerate(zip(plan.columns, self.pieces, strict=True)):
            sub = x[:, cols]
            if len(pieces) > 1:  # distance to each piece's box, (n, pieces)
                lows, highs = plan.boxes[t]
                out = np.maximum(np.maximum(lows - sub[:, None], sub[:, None] - highs), 0.0)
                sel[:, t] = np.argmin(np.sqrt(np.add.reduce(out * out, axis=2)), axis=1)
                all_rows = [np.flatnonzero(sel[:, t] == k) for k in range(len(pieces))]
            else:
                all_rows = [np.arange(n)]
            for k, (p, rows) in enumerate(zip(pieces, all_rows, strict=True)):
                if rows.size == 0:
                    continue
                raw = sub[rows]
                clipped = np.minimum(np.maximum(raw, p.low), p.high)
                sat[rows, t] = (clipped != raw).any(axis=1)
                jobs.append((t, k, rows, clipped))
        return sel, sat, jobs

    def _voltages(self, n_rows: int, v0: np.ndarray) -> np.ndarray:
        if self.voltage_rng is None:
            return np.repeat(v0[None, :], n_rows, axis=0)
        return self.voltage_rng.uniform(0.0, 1.0, size=(n_rows, v0.shape[0]))

    def network(self, jobs: list[_Job], names: list[str], n: int) -> Network:
        """The simulator's description of one evaluation of ``n`` points (see :meth:`route`
        for ``jobs``): one source population per job, whose rows are the points (a point the
        job does not see gets no current: the piece is gated off for it), and in the network
        form the output population fed by all of them through ``K D_piece^T``, with the
        decoders' constant parts as constant drive."""
        pops = []
        for (t, k, rows, inputs), name in zip(jobs, names, strict=True):
            ens = self.pieces[t][k].ensemble
            bias = np.zeros((n, ens.n_neurons))
            bias[rows] = ens.lif.normalize_current(ens.currents(inputs))
            pops.append(Population(name, bias, ens.lif.tau_rc, ens.lif.tau_ref))
        if self.form == "direct":
            return Network(pops)
        plan = self._plan
        assert self.output is not None  # the network form has one (__post_init__)
        lif = self.output.lif
        const = np.zeros((n, self.dim_sum))
        for t, k, rows, _ in jobs:
            const[rows] += self.pieces[t][k].ensemble.decoders.offset
        assert plan.post_bias is not None and plan.post_encoders_t is not None  # network form
        beta = (plan.post_bias + const @ plan.post_encoders_t) / lif.span
        pops.append(Population(OUTPUT_NAME, beta, lif.tau_rc, lif.tau_ref))
        return Network(pops, [plan.connections[t, k] for t, k, _, _ in jobs])

    def _simulate(self, jobs: list[_Job], names: list[str], n: int) -> SimulationResult:
        v0 = {
            name: self._voltages(n, self.pieces[t][k].v0)
            for (t, k, _, _), name in zip(jobs, names, strict=True)
        }
        if self.form == "network":
            assert self.output_v0 is not None  # the network form has one (__post_init__)
            v0[OUTPUT_NAME] = self._voltages(n, self.output_v0)
        r = self.readout
        return simulate(
            self.network(jobs, names, n),
            t_end=r.settle + r.window,
            method="feedforward",
            initial_voltage=v0,
            backend=self.backend,
            readout=(r.settle, r.tau_s),
        )


@dataclass(frozen=True, eq=False)
class _Plan:
    """Per-build data of :class:`SpikingFunction`'s evaluations: population names per term
    and piece (and flat), per term its input columns and its pieces' boxes (low and high,
    ``(1, pieces, k)`` each), the output population's ``effective_bias`` ``(1, n)`` and its
    ``scaled_encoders.T`` ``(q, n)``, and the connection of each piece ``(term, piece)`` into
    it (network form only; else None and empty)."""

    names: list[list[str]]
    all_names: list[str]
    columns: list[np.ndarray]
    boxes: list[tuple[np.ndarray, np.ndarray]]
    post_bias: np.ndarray | None
    post_encoders_t: np.ndarray | None
    connections: dict[tuple[int, int], Connection]


# -- build ---------------------------------------------------------------------------------


def _box(term: Term, piece: Piece, k: int) -> tuple[np.ndarray, np.ndarray]:
    dim = len(term.inputs)
    try:
        low, high = piece.domain
    except (TypeError, ValueError) as exc:
        raise BuildError(f"term {term.name!r} piece {k}: domain must be (low, high)") from exc
    low = np.broadcast_to(np.asarray(low, dtype=np.float64), (dim,)).copy()
    high = np.broadcast_to(np.asarray(high, dtype=np.float64), (dim,)).copy()
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high > low)):
        raise BuildError(
            f"term {term.name!r} piece {k}: domain needs finite low < high, got ({low}, {high})"
        )
    return low, high


def _term_function(term: Term, q: int) -> Callable[[np.ndarray], np.ndarray]:
    function = term.function
    assert function is not None  # build_spiking_function checked

    def f(x: np.ndarray) -> np.ndarray:
        y = np.asarray(function(x), dtype=np.float64)
        if y.ndim == 1:
            y = y[:, None]
        if y.shape != (x.shape[0], q):
            raise BuildError(
                f"term {term.name!r}: function must return ({x.shape[0]},) or "
                f"({x.shape[0]}, {q}) values for {x.shape[0]} points, got {y.shape}"
            )
        return y

    return f


def _matrix(
    spec: SpikingFunctionSpec, what: str, value: object, shape: tuple[int, ...]
) -> np.ndarray:
    arr = np.zeros(shape) if value is None else np.array(value, dtype=np.float64)
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise BuildError(f"{spec.name}: {what} must be finite with shape {shape}, got {arr.shape}")
    arr.flags.writeable = False
    return arr


def _check_spec(spec: SpikingFunctionSpec) -> tuple[int, int, int]:
    sizes = tuple(int(s) for s in spec.input_sizes)
    if not sizes or min(sizes) < 1:
        raise BuildError(f"{spec.name}: input_sizes must be positive, got {spec.input_sizes}")
    d = sum(sizes)
    combine = np.asarray(spec.combine, dtype=np.float64)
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
    form: str = "network",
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
        pieces: list[BuiltPiece] = []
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
    for term, term_pieces in zip(spec.terms, built, strict=True):
        f = None if decoders is not None else _term_function(term, q)
        t_low, t_high = np.full(q, np.inf), np.full(q, -np.inf)
        for p in term_pieces:
            points = p.ensemble.from_unit(p.ensemble.eval_points).clip(p.low, p.high)
            values = p.ensemble.decode_rates(points) if f is None else f(points)
            t_low, t_high = np.minimum(t_low, values.min(0)), np.maximum(t_high, values.max(0))
        z_low, z_high = z_low + t_low, z_high + t_high
    output = output_v0 = None
    if spec.output is not None:
        domain: tuple[ArrayLike, ArrayLike]
        if spec.output.domain is None:
            pad = _OUTPUT_MARGIN * np.maximum(z_high - z_low, 1e-12)
            domain = (z_low - pad, z_high + pad)
        else:
            domain = spec.output.domain
        out_spec = (
            spec
            if spec.output.max_rates is None
            else replace(spec, max_rates=spec.output.max_rates)
        )
        output = build_ensemble(
            _ensemble(out_spec, spec.output.n_neurons, domain, None, False, q),
            np.random.default_rng(children[n_pieces]),
        )
        output_v0 = volt_rng.uniform(0.0, 1.0, size=output.n_neurons)
    return SpikingFunction(
        **_layout(spec, built, combine, linear, offset),
        output=output,
        output_v0=output_v0,
        form=form,
        backend=backend,
    )


def _layout(
    spec: SpikingFunctionSpec,
    built: list[tuple[BuiltPiece, ...]],
    combine: np.ndarray,
    linear: np.ndarray,
    offset: np.ndarray,
) -> dict[str, Any]:
    """The :class:`SpikingFunction` fields fixed by the spec and the built term pieces."""
    return {
        "input_sizes": tuple(int(s) for s in spec.input_sizes),
        "term_names": tuple(t.name for t in spec.terms),
        "term_inputs": tuple(tuple(int(c) for c in t.inputs) for t in spec.terms),
        "pieces": tuple(built),
        "combine": combine,
        "linear": linear,
        "offset": offset,
        "readout": spec.readout,
        "name": spec.name,
    }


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
        **_layout(spec, built, combine, linear, offset), output=None, output_v0=None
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
    domain: tuple[ArrayLike, ArrayLike],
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
