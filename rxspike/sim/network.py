"""The one simulator interface: a network description and :func:`simulate`.

A :class:`Network` is LIF populations (:class:`Population`: constant normalised currents,
optionally one row per run of a batch) and exponential-synapse connections
(:class:`Connection`: dense weights or NEF low rank ``K D^T``, a synaptic time constant and a
delay). :func:`simulate` runs it exactly and event by event (no time grid) with one of two
implementations behind the same call and the same result:

* ``method="feedforward"`` (:mod:`rxspike.sim.feedforward`): sources (no incoming connection) in
  closed form, every other population fed by sources only; the whole future of each source is
  known up front, so the post populations are driven by the merged pre spikes and skip, by
  bounds, the intervals in which a neuron cannot fire. Batched.
* ``method="queue"`` (:mod:`rxspike.sim.queue`): a priority queue of predicted crossings and
  in-flight deliveries, for any graph (recurrent, delays). Batch elements run one after another.

``method="auto"`` takes the feed-forward path when the network has that shape. Both give the
same spikes (to the root-search tolerance; tested). All times in seconds, currents and voltages
normalised (threshold 1, reset 0). See docs/event-simulator.md.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from rxspike.errors import SimulationError
from rxspike.nef.connection import BuiltConnection
from rxspike.nef.dists import as_generator
from rxspike.nef.ensemble import BuiltEnsemble
from rxspike.sim.backend import kernels
from rxspike.sim.feedforward import feedforward_layer
from rxspike.sim.spikes import SpikeTrains, filtered_mean

__all__ = ["METHODS", "Connection", "Network", "Population", "SimulationResult", "simulate"]

METHODS = ("auto", "feedforward", "queue")
"""Implementations of :func:`simulate`."""


def _positive_time(value: float, what: str, *, allow_zero: bool = False) -> float:
    value = float(value)
    ok = np.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    if not ok:
        raise SimulationError(
            f"{what} must be finite and {'>= 0' if allow_zero else '> 0'}, got {value}"
        )
    return value


@dataclass(frozen=True, eq=False)
class Population:
    """LIF population with constant normalised currents.

    Attributes:
        name: unique name (used by connections, results and error messages).
        bias: constant normalised input current per neuron, shape ``(n,)``, or ``(b, n)``
            for a batch of ``b`` independent runs (row ``r`` is run ``r``'s current).
        tau_rc: membrane time constant (s), > 0.
        tau_ref: refractory period (s), >= 0.
    """

    name: str
    bias: np.ndarray
    tau_rc: float = 0.02
    tau_ref: float = 0.002

    def __post_init__(self) -> None:
        bias = np.asarray(self.bias, dtype=np.float64)
        if bias.ndim not in (1, 2) or bias.size == 0:
            raise SimulationError(
                f"population {self.name!r}: bias must have shape (n,) or (b, n) with n >= 1, "
                f"got {bias.shape}"
            )
        if not np.all(np.isfinite(bias)):
            raise SimulationError(f"population {self.name!r}: bias contains non-finite values")
        object.__setattr__(self, "bias", bias)
        object.__setattr__(
            self, "tau_rc", _positive_time(self.tau_rc, f"population {self.name!r}: tau_rc")
        )
        object.__setattr__(
            self,
            "tau_ref",
            _positive_time(self.tau_ref, f"population {self.name!r}: tau_ref", allow_zero=True),
        )

    @property
    def n(self) -> int:
        """Number of neurons."""
        return int(self.bias.shape[-1])

    @property
    def batch(self) -> int | None:
        """Runs given by a ``(b, n)`` bias, or None for an ``(n,)`` bias (shared by all runs)."""
        return self.bias.shape[0] if self.bias.ndim == 2 else None

    @classmethod
    def from_ensemble(
        cls, name: str, ens: BuiltEnsemble, x: np.ndarray | None = None
    ) -> Population:
        """A built NEF population under the constant user-domain input ``x``: shape ``(d,)``
        (one current for every run; default 0, i.e. the bare bias) or ``(b, d)`` (a batch).
        For a population fed by an NEF connection whose decoders have an offset, pass
        ``x = offset`` (that is ``BuiltConnection.post_bias``)."""
        x = np.zeros(ens.dimensions) if x is None else np.asarray(x, dtype=np.float64)
        batch = x.ndim == 2
        rows = x if batch else x.reshape(1, -1)
        if rows.shape[1] != ens.dimensions or rows.ndim != 2 or not np.all(np.isfinite(rows)):
            raise SimulationError(
                f"population {name!r}: input must be finite with shape ({ens.dimensions},) "
                f"or (b, {ens.dimensions}), got {x.shape}"
            )
        j = ens.lif.normalize_current(ens.currents(rows))
        return cls(name, j if batch else j[0], ens.lif.tau_rc, ens.lif.tau_ref)


@dataclass(frozen=True, eq=False)
class Connection:
    """Exponential-synapse connection ``pre -> post`` (normalised current per Hz of filtered
    pre activity).

    Give either ``weights`` (dense, ``(n_post, n_pre)``) or ``encoders`` ``K`` ``(n_post, k)``
    and ``decoders`` ``D`` ``(n_pre, k)`` (weights ``K D^T``, carried in decoded space).

    Attributes:
        pre, post: population names (``pre == post`` is a recurrent connection).
        tau_s: synaptic time constant (s), > 0 and different from the post ``tau_rc``.
        delay: transmission delay (s), >= 0.
    """

    pre: str
    post: str
    tau_s: float
    weights: np.ndarray | None = None
    encoders: np.ndarray | None = None
    decoders: np.ndarray | None = None
    delay: float = 0.0
    name: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        if not self.name:
            object.__setattr__(self, "name", f"{self.pre}->{self.post}")
        label = f"connection {self.name!r}"
        object.__setattr__(self, "tau_s", _positive_time(self.tau_s, f"{label}: tau_s"))
        object.__setattr__(
            self, "delay", _positive_time(self.delay, f"{label}: delay", allow_zero=True)
        )
        dense = self.weights is not None
        low = self.encoders is not None or self.decoders is not None
        if dense == low or (low and (self.encoders is None or self.decoders is None)):
            raise SimulationError(f"{label}: give either weights or both encoders and decoders")
        for attr in ("weights", "encoders", "decoders"):
            val = getattr(self, attr)
            if val is None:
                continue
            arr = np.asarray(val, dtype=np.float64)
            if arr.ndim != 2:
                raise SimulationError(f"{label}: {attr} must be 2-D, got shape {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise SimulationError(f"{label}: {attr} contain non-finite values")
            object.__setattr__(self, attr, arr)
        if (
            self.encoders is not None
            and self.decoders is not None
            and self.encoders.shape[1] != self.decoders.shape[1]
        ):
            raise SimulationError(
                f"{label}: encoders {self.encoders.shape} and decoders {self.decoders.shape} "
                "must have the same number k of columns"
            )

    @property
    def shape(self) -> tuple[int, int]:
        """``(n_post, n_pre)``."""
        if self.weights is not None:
            n_post, n_pre = self.weights.shape
        else:
            assert self.encoders is not None and self.decoders is not None  # __post_init__
            n_post, n_pre = self.encoders.shape[0], self.decoders.shape[0]
        return int(n_post), int(n_pre)

    @classmethod
    def from_nef(
        cls,
        conn: BuiltConnection,
        pre: str,
        post: str,
        tau_s: float,
        *,
        delay: float = 0.0,
    ) -> Connection:
        """Low-rank form of a built NEF connection: ``K = gain e / (scale span)`` of the post
        population and the pre decoders (their offset belongs to the post bias, see
        :meth:`Population.from_ensemble`)."""
        k = conn.drive_encoders / conn.post.lif.span
        return cls(pre, post, tau_s, encoders=k, decoders=conn.decoders.matrix, delay=delay)


class Network:
    """The network description (validated once): populations and connections.

    Args:
        populations: the populations (unique names). A ``(b, n)`` bias makes the network a
            batch of ``b`` independent runs; populations with an ``(n,)`` bias are the same
            in every run. All batched populations must agree on ``b``.
        connections: exponential-synapse connections between them (any graph, self-loops
            too); all connections into one population must share ``tau_s``.

    Raises:
        SimulationError: unknown or duplicate names, wrong weight shapes, ``tau_s`` equal to
            the post ``tau_rc``, mixed ``tau_s`` into one population, batch sizes that differ.
    """

    def __init__(
        self, populations: Sequence[Population], connections: Sequence[Connection] = ()
    ) -> None:
        pops = list(populations)
        if not pops:
            raise SimulationError("need at least one population")
        names: dict[str, int] = {}
        for p, pop in enumerate(pops):
            if not isinstance(pop, Population):
                raise SimulationError(f"populations[{p}] is not a Population: {type(pop).__name__}")
            if pop.name in names:
                raise SimulationError(f"duplicate population name {pop.name!r}")
            names[pop.name] = p
        batches = {pop.batch for pop in pops if pop.batch is not None}
        if len(batches) > 1:
            raise SimulationError(
                "batched populations disagree on the batch size: "
                + ", ".join(f"{pop.name!r}: {pop.batch}" for pop in pops if pop.batch)
            )
        self.batch = batches.pop() if batches else 1
        conns = list(connections)
        tau_s = np.array([2.0 * pop.tau_rc for pop in pops])
        fed: dict[int, Connection] = {}
        pre_of, post_of = [], []
        outgoing: list[list[int]] = [[] for _ in pops]
        for c, con in enumerate(conns):
            if not isinstance(con, Connection):
                raise SimulationError(f"connections[{c}] is not a Connection: {type(con).__name__}")
            for end in ("pre", "post"):
                if getattr(con, end) not in names:
                    raise SimulationError(
                        f"connection {con.name!r}: unknown {end} population {getattr(con, end)!r}"
                    )
            p, q = names[con.pre], names[con.post]
            if con.shape != (pops[q].n, pops[p].n):
                raise SimulationError(
                    f"connection {con.name!r}: weights must have shape (n_post, n_pre) = "
                    f"{(pops[q].n, pops[p].n)}, got {con.shape}"
                )
            if abs(con.tau_s - pops[q].tau_rc) <= 1e-9 * pops[q].tau_rc:
                raise SimulationError(
                    f"connection {con.name!r}: tau_s ({con.tau_s}) must differ from the tau_rc "
                    f"of population {con.post!r}"
                )
            if q in fed and fed[q].tau_s != con.tau_s:
                raise SimulationError(
                    f"population {con.post!r} receives tau_s = {fed[q].tau_s} "
                    f"({fed[q].name!r}) and {con.tau_s} ({con.name!r}); all connections into a "
                    "population must share one synaptic time constant"
                )
            fed[q] = con
            tau_s[q] = con.tau_s
            pre_of.append(p)
            post_of.append(q)
            outgoing[p].append(c)
        self.populations: tuple[Population, ...] = tuple(pops)
        self.connections: tuple[Connection, ...] = tuple(conns)
        self.index = names
        self.pre_of, self.post_of, self.outgoing = pre_of, post_of, outgoing
        self.tau_s = tau_s  # per population (placeholder 2 tau_rc if it receives nothing)
        self.offsets = np.zeros(len(pops) + 1, dtype=np.int64)  # global neuron offsets
        np.cumsum([pop.n for pop in pops], out=self.offsets[1:])

    @property
    def feedforward(self) -> bool:
        """Whether every connection leaves a source (a population without inputs) and ends
        elsewhere: the shape the feed-forward implementation runs."""
        fed = set(self.post_of)
        return all(p not in fed and p != q for p, q in zip(self.pre_of, self.post_of, strict=True))

    @classmethod
    def nef(
        cls,
        connection: BuiltConnection,
        inputs: np.ndarray,
        tau_s: float,
        *,
        pre: str = "pre",
        post: str = "post",
    ) -> Network:
        """A built NEF connection as a network: ``pre`` under the user-domain ``inputs``
        (``(b, d)``, one run per row) feeding ``post`` through the low-rank weights; the
        decoders' offset is constant drive of ``post``."""
        x = np.asarray(inputs, dtype=np.float64)
        if x.ndim == 1:
            x = x[:, None] if connection.pre.dimensions == 1 else x[None, :]
        offset = np.broadcast_to(
            connection.decoders.offset, (x.shape[0], connection.post.dimensions)
        )
        return cls(
            [
                Population.from_ensemble(pre, connection.pre, x),
                Population.from_ensemble(post, connection.post, offset),
            ],
            [Connection.from_nef(connection, pre, post, tau_s)],
        )

    # per-run views, for the queue
    def _run_view(self, b: int) -> _RunView:
        pops = [
            pop if pop.batch is None else Population(pop.name, pop.bias[b], pop.tau_rc, pop.tau_ref)
            for pop in self.populations
        ]
        return _RunView(
            pops,
            list(self.connections),
            self.post_of,
            self.pre_of,
            self.tau_s,
            self.offsets,
            self.outgoing,
        )


@dataclass
class _RunView:
    """One run of a network, in the layout the queue kernels read."""

    pops: list[Population]
    conns: list[Connection]
    post_of: list[int]
    pre_of: list[int]
    tau_s: np.ndarray
    offsets: np.ndarray
    outgoing: list[list[int]]


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Result of :func:`simulate` for a batch of ``b`` runs.

    Attributes:
        spikes: per population name, its spike trains ``(b, n)`` in ``[0, t_end)``.
        initial_voltage: per population name, normalised start voltages ``(b, n)``.
        n_spikes: spikes emitted; n_deliveries: spike arrivals at a target population (one
            per spike and outgoing connection, before ``t_end``); n_updates: exact neuron
            state checks (queue: state advances with a new prediction; feed-forward: the
            (neuron, interval) checks the bounds did not skip).
        t_end: simulated time (s); method: ``"feedforward"`` or ``"queue"``.
        activity: with ``readout=(t0, tau)``: per population the mean over ``[t0, t_end]`` of
            each neuron's spike train filtered by ``exp(-t/tau)/tau`` (Hz, exact), ``(b, n)``;
            else None.
    """

    spikes: dict[str, SpikeTrains]
    initial_voltage: dict[str, np.ndarray]
    n_spikes: int
    n_deliveries: int
    n_updates: int
    t_end: float
    method: str
    activity: dict[str, np.ndarray] | None = None

    @property
    def events(self) -> int:
        """Events processed: spikes plus deliveries."""
        return self.n_spikes + self.n_deliveries


def _initial_voltages(
    net: Network, seed: int | np.random.Generator | None, given: Mapping[str, np.ndarray] | None
) -> list[np.ndarray]:
    given = {} if given is None else dict(given)
    for name in given:
        if name not in net.index:
            raise SimulationError(f"initial_voltage given for unknown population {name!r}")
    rng = None  # drawn from only for populations without given voltages
    b = net.batch
    out = []
    for pop in net.populations:
        if pop.name in given:
            v = np.asarray(given[pop.name], dtype=np.float64)
            if v.shape == (pop.n,):
                v = np.broadcast_to(v, (b, pop.n))
            if v.shape != (b, pop.n) or not np.all((v >= 0) & (v < 1)):
                raise SimulationError(
                    f"initial_voltage for population {pop.name!r} must have shape ({pop.n},) "
                    f"or ({b}, {pop.n}) with values in [0, 1)"
                )
        else:
            rng = as_generator(seed) if rng is None else rng
            v = rng.uniform(0.0, 1.0, size=(b, pop.n))
        out.append(np.ascontiguousarray(v))
    return out


def simulate(
    network: Network,
    *,
    t_end: float,
    method: str = "auto",
    seed: int | np.random.Generator | None = None,
    initial_voltage: Mapping[str, np.ndarray] | None = None,
    tol: float = 1e-12,
    backend: str = "auto",
    max_events: int = 10_000_000,
    readout: tuple[float, float] | None = None,
) -> SimulationResult:
    """Simulate ``network`` on ``[0, t_end)`` exactly, event by event.

    Args:
        network: the description.
        t_end: end of each run (s).
        method: ``"feedforward"``, ``"queue"`` or ``"auto"`` (feed-forward when
            ``network.feedforward``); see the module docstring.
        seed: seed/Generator for the initial voltages, ``U(0, 1)`` of shape ``(b, n)`` per
            population in order (populations named in ``initial_voltage`` draw nothing).
        initial_voltage: start voltages in ``[0, 1)`` by population name, ``(n,)`` (every run)
            or ``(b, n)``.
        tol: tolerance (s) on every spike time (bracketed root search).
        backend: ``auto`` (numba if installed), ``numpy`` or ``numba``; same algorithm.
        max_events: queue only: raise SimulationError once more spikes plus deliveries than
            this were processed in a run (runaway recurrent excitation), instead of running on.
        readout: ``(t0, tau)``: also return each population's exact filtered mean activity
            over ``[t0, t_end]`` (``SimulationResult.activity``; ``tau = 0``: spike counts / s).

    Initial state: synapses empty, no neuron refractory.
    """
    if not isinstance(network, Network):
        raise SimulationError(f"simulate: expected a Network, got {type(network).__name__}")
    t_end = _positive_time(t_end, "t_end")
    if not (np.isfinite(tol) and tol > 0):
        raise SimulationError(f"tol must be a positive time, got {tol}")
    if int(max_events) < 1:
        raise SimulationError(f"max_events must be >= 1, got {max_events}")
    if method not in METHODS:
        raise SimulationError(f"method must be one of {METHODS}, got {method!r}")
    name, _ = kernels(backend)
    if method == "auto":
        method = "feedforward" if network.feedforward else "queue"
    if method == "feedforward" and not network.feedforward:
        raise SimulationError(
            "method='feedforward' needs every connection to leave a population without "
            "inputs and to end in another one; use method='queue' for this network"
        )
    if readout is not None:
        t0, tau = (float(v) for v in readout)
        if not (0.0 <= t0 < t_end and np.isfinite(tau) and tau >= 0):
            raise SimulationError(
                f"readout must be (t0, tau) with 0 <= t0 < t_end and tau >= 0, got {readout}"
            )
        readout = (t0, tau)
    v0 = _initial_voltages(network, seed, initial_voltage)
    if method == "feedforward":
        res = _run_feedforward(network, v0, t_end, float(tol), name, readout)
    else:
        res = _run_queue(network, v0, t_end, float(tol), int(max_events), name)
    if readout is not None and res.activity is None:
        t0, tau = readout
        res = replace(
            res,
            activity={k: filtered_mean(tr, t0, t_end, tau) for k, tr in res.spikes.items()},
        )
    return res


def _run_feedforward(
    net: Network,
    v0: list[np.ndarray],
    t_end: float,
    tol: float,
    backend: str,
    readout: tuple[float, float] | None,
) -> SimulationResult:
    _, kern = kernels(backend)
    b = net.batch
    spikes: dict[str, SpikeTrains] = {}
    fed = set(net.post_of)
    n_spikes = n_del = n_upd = 0
    activity: dict[str, np.ndarray] = {}
    for p, pop in enumerate(net.populations):  # sources: closed-form periodic trains
        if p in fed:
            continue
        bias = pop.bias if pop.bias.ndim == 2 else np.broadcast_to(pop.bias, (b, pop.n))
        j = bias.ravel()
        t0, tau = readout if readout is not None else (0.0, 0.0)
        times, counts, act = kern.constant_trains(
            np.ascontiguousarray(j), v0[p].ravel(), pop.tau_rc, pop.tau_ref, t_end, t0, tau
        )
        spikes[pop.name] = SpikeTrains.from_counts(times, counts.reshape(b, pop.n))
        activity[pop.name] = act.reshape(b, pop.n)
        n_spikes += int(counts.sum())
    for q, pop in enumerate(net.populations):  # one layer of posts driven by source spikes
        if q not in fed:
            continue
        blocks: list[np.ndarray] = []  # distinct encoder matrices: the decoded coordinates
        incoming = []
        for c, con in enumerate(net.connections):
            if net.post_of[c] != q:
                continue
            enc: np.ndarray
            dec: np.ndarray
            if con.weights is not None:
                enc, dec = con.weights, np.eye(con.shape[1])
            else:
                assert con.encoders is not None and con.decoders is not None  # __post_init__
                enc, dec = con.encoders, con.decoders
            k = next((i for i, e in enumerate(blocks) if e is enc or np.array_equal(e, enc)), None)
            if k is None:
                blocks.append(enc)
                k = len(blocks) - 1
            incoming.append((k, dec, con.delay, spikes[net.populations[net.pre_of[c]].name]))
        starts = np.concatenate(([0], np.cumsum([e.shape[1] for e in blocks])))
        k_enc = np.ascontiguousarray(np.concatenate(blocks, axis=1), dtype=np.float64)
        trains, checks, delivered, act = feedforward_layer(
            [(tr, dec, int(starts[k]), delay) for k, dec, delay, tr in incoming],
            k_enc,
            pop.bias if pop.bias.ndim == 2 else np.broadcast_to(pop.bias, (b, pop.n)),
            v0[q],
            pop.tau_rc,
            pop.tau_ref,
            float(net.tau_s[q]),
            t_end,
            tol=tol,
            backend=backend,
            readout=readout,
        )
        n_del += delivered
        spikes[pop.name] = trains
        if act is not None:  # there is a read-out
            activity[pop.name] = act
        n_spikes += trains.n_spikes
        n_upd += checks
    return SimulationResult(
        spikes={pop.name: spikes[pop.name] for pop in net.populations},
        initial_voltage={pop.name: v for pop, v in zip(net.populations, v0, strict=True)},
        n_spikes=n_spikes,
        n_deliveries=n_del,
        n_updates=n_upd,
        t_end=t_end,
        method="feedforward",
        activity=None if readout is None else {p.name: activity[p.name] for p in net.populations},
    )


def _run_queue(
    net: Network, v0: list[np.ndarray], t_end: float, tol: float, max_events: int, backend: str
) -> SimulationResult:
    from rxspike.sim import queue

    b = net.batch
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {p.name: [] for p in net.populations}
    totals = np.zeros(3, dtype=np.int64)
    for r in range(b):
        view = net._run_view(r)
        gids, times, counters = queue.run(view, [v[r] for v in v0], t_end, tol, max_events, backend)
        totals += counters
        for p, pop in enumerate(net.populations):
            lo, hi = net.offsets[p], net.offsets[p + 1]
            sel = (gids >= lo) & (gids < hi)
            local, t = gids[sel] - lo, times[sel]
            order = np.lexsort((t, local))
            parts[pop.name].append((t[order], np.bincount(local, minlength=pop.n)))
    spikes = {
        name: SpikeTrains.from_counts(
            np.concatenate([t for t, _ in rows]), np.stack([c for _, c in rows])
        )
        for name, rows in parts.items()
    }
    return SimulationResult(
        spikes=spikes,
        initial_voltage={pop.name: v for pop, v in zip(net.populations, v0, strict=True)},
        n_spikes=int(totals[0]),
        n_deliveries=int(totals[1]),
        n_updates=int(totals[2]),
        t_end=t_end,
        method="queue",
    )
