"""General event-queue LIF simulator: recurrent networks with exponential synapses.

Unlike :func:`~rxspike.sim.simulate_network` (feed-forward: every presynaptic event is known up
front), the future here is not known: a priority queue holds each neuron's predicted next
threshold crossing and the in-flight (delayed) spike deliveries. Popping a crossing emits a
spike; delivering a spike advances the target population's neurons analytically to the
delivery time, adds the synaptic kick to their drive and re-predicts their next crossings
(exactly: bracketed root search to ``tol`` seconds). A spike causes work only in its targets.

Model (normalised units: threshold 1, reset 0, times in s): population ``p`` has LIF constants
``tau_rc``, ``tau_ref`` and a constant current ``beta_j``; a connection ``pre -> post`` with
synaptic time constant ``tau_s`` and delay ``delta`` adds ``W[:, i] / tau_s`` to the post drive
``u`` when pre neuron ``i``'s spike arrives (``delta`` after it was emitted), i.e. the post
current is ``beta_j + sum_i W_ji (h * spikes_i)(t)`` with ``h(t) = e^{-t/tau_s}/tau_s``.
``W`` is dense ``(n_post, n_pre)`` or NEF low rank ``K D^T`` (never formed; a kick costs
``O(n_post k)``). All connections into one population must share ``tau_s`` (then ``u`` decays
as one exponential and ``V`` has at most one extremum between events). See
docs/event-simulator.md, section 3.
"""

from __future__ import annotations

import heapq
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from rxspike.errors import SimulationError
from rxspike.nef.connection import BuiltConnection
from rxspike.nef.dists import as_generator
from rxspike.nef.ensemble import BuiltEnsemble
from rxspike.sim import _queue_numpy as qnp
from rxspike.sim.backend import BACKENDS
from rxspike.sim.spikes import SpikeTrains

try:
    from rxspike.sim import _queue_numba
except ImportError:  # pragma: no cover - numba missing
    _queue_numba = None

__all__ = ["Connection", "Population", "QueueResult", "simulate_queue"]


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
        bias: constant normalised input current per neuron, shape ``(n,)``.
        tau_rc: membrane time constant (s), > 0.
        tau_ref: refractory period (s), >= 0.
    """

    name: str
    bias: np.ndarray
    tau_rc: float = 0.02
    tau_ref: float = 0.002

    def __post_init__(self) -> None:
        bias = np.asarray(self.bias, dtype=float)
        if bias.ndim != 1 or bias.size == 0:
            raise SimulationError(
                f"population {self.name!r}: bias must have shape (n,) with n >= 1, got {bias.shape}"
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
        return self.bias.size

    @classmethod
    def from_ensemble(
        cls, name: str, ens: BuiltEnsemble, x: np.ndarray | None = None
    ) -> Population:
        """A built NEF population under the constant user-domain input ``x`` (shape ``(d,)``;
        default 0, i.e. the bare bias). For a population fed by an NEF connection whose decoders
        have an offset, pass ``x = offset`` (that is ``BuiltConnection.post_bias``)."""
        x = np.zeros(ens.dimensions) if x is None else np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (ens.dimensions,) or not np.all(np.isfinite(x)):
            raise SimulationError(
                f"population {name!r}: input must be finite with shape ({ens.dimensions},)"
            )
        j = ens.lif.normalize_current(ens.currents(x[None, :]))[0]
        return cls(name, j, ens.lif.tau_rc, ens.lif.tau_ref)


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
            arr = np.asarray(val, dtype=float)
            if arr.ndim != 2:
                raise SimulationError(f"{label}: {attr} must be 2-D, got shape {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise SimulationError(f"{label}: {attr} contain non-finite values")
            object.__setattr__(self, attr, arr)
        if low and self.encoders.shape[1] != self.decoders.shape[1]:
            raise SimulationError(
                f"{label}: encoders {self.encoders.shape} and decoders {self.decoders.shape} "
                "must have the same number k of columns"
            )

    @property
    def shape(self) -> tuple[int, int]:
        """``(n_post, n_pre)``."""
        if self.weights is not None:
            return self.weights.shape
        return self.encoders.shape[0], self.decoders.shape[0]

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


@dataclass(frozen=True, eq=False)
class QueueResult:
    """Result of :func:`simulate_queue`.

    Attributes:
        spikes: per population name, its spike times in ``[0, t_end)`` (batch 1).
        initial_voltage: per population name, normalised start voltages ``(n,)``.
        n_spikes: spikes emitted; n_deliveries: spike arrivals at a target population (one
            per spike and outgoing connection); n_updates: neuron state advances with a new
            crossing prediction (a delivery updates every neuron of its target).
        t_end: simulated time (s).
    """

    spikes: dict[str, SpikeTrains]
    initial_voltage: dict[str, np.ndarray]
    n_spikes: int
    n_deliveries: int
    n_updates: int
    t_end: float

    @property
    def events(self) -> int:
        """Queue events processed: spikes plus deliveries."""
        return self.n_spikes + self.n_deliveries


@dataclass
class _Net:
    """Validated, indexed network."""

    pops: list[Population]
    conns: list[Connection]
    post_of: list[int]
    pre_of: list[int]
    tau_s: np.ndarray  # per population (placeholder 2 tau_rc if it receives nothing)
    offsets: np.ndarray  # global neuron index offsets, (P + 1,)
    outgoing: list[list[int]]


def _index(populations: Sequence[Population], connections: Sequence[Connection]) -> _Net:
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
    offsets = np.zeros(len(pops) + 1, dtype=np.int64)
    np.cumsum([pop.n for pop in pops], out=offsets[1:])
    return _Net(pops, conns, post_of, pre_of, tau_s, offsets, outgoing)


def _initial_voltages(
    net: _Net, seed: int | np.random.Generator | None, given: Mapping[str, np.ndarray] | None
) -> list[np.ndarray]:
    given = {} if given is None else dict(given)
    known = {pop.name for pop in net.pops}
    for name in given:
        if name not in known:
            raise SimulationError(f"initial_voltage given for unknown population {name!r}")
    rng = as_generator(seed)
    out = []
    for pop in net.pops:
        if pop.name in given:
            v = np.asarray(given[pop.name], dtype=float)
            if v.shape != (pop.n,) or not np.all((v >= 0) & (v < 1)):
                raise SimulationError(
                    f"initial_voltage for population {pop.name!r} must have shape ({pop.n},) "
                    "with values in [0, 1)"
                )
        else:
            v = rng.uniform(0.0, 1.0, size=pop.n)
        out.append(v)
    return out


def simulate_queue(
    populations: Sequence[Population],
    connections: Sequence[Connection] = (),
    *,
    t_end: float,
    seed: int | np.random.Generator | None = None,
    initial_voltage: Mapping[str, np.ndarray] | None = None,
    tol: float = 1e-12,
    backend: str = "auto",
    max_events: int = 10_000_000,
) -> QueueResult:
    """Simulate a (possibly recurrent) LIF network on ``[0, t_end)`` with an event queue.

    Args:
        populations: the populations (unique names).
        connections: exponential-synapse connections between them (any graph, self-loops too).
        t_end: end of the run (s).
        seed: seed/Generator for the initial voltages, ``U(0, 1)`` per population in order
            (populations named in ``initial_voltage`` draw nothing).
        initial_voltage: optional start voltages in ``[0, 1)`` by population name, ``(n,)``.
        tol: tolerance (s) on every spike time (bracketed safeguarded Newton).
        backend: ``auto`` (numba if installed), ``numpy`` or ``numba``; same algorithm and
            event order.
        max_events: raise SimulationError once more spikes plus deliveries than this were
            processed (runaway recurrent excitation), instead of running on.

    Initial state: drives 0, no neuron refractory. Ties: a spike's zero-delay deliveries are
    applied as part of that spike, before any other crossing at the same time; otherwise, at
    equal times, crossings go before delayed deliveries, crossings in order of (population,
    neuron), deliveries in order of emission.
    """
    t_end = _positive_time(t_end, "t_end")
    if not (np.isfinite(tol) and tol > 0):
        raise SimulationError(f"tol must be a positive time, got {tol}")
    if int(max_events) < 1:
        raise SimulationError(f"max_events must be >= 1, got {max_events}")
    if backend not in BACKENDS:
        raise SimulationError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "numba" and _queue_numba is None:
        raise SimulationError("backend='numba' requested but numba is not installed")
    if backend == "auto":
        backend = "numba" if _queue_numba is not None else "numpy"
    net = _index(populations, connections)
    v0 = _initial_voltages(net, seed, initial_voltage)
    if backend == "numba":
        gids, times, counters = _queue_numba.run(net, v0, t_end, float(tol), int(max_events))
    else:
        gids, times, counters = _run_numpy(net, v0, t_end, float(tol), int(max_events))
    spikes = {}
    for p, pop in enumerate(net.pops):
        lo, hi = net.offsets[p], net.offsets[p + 1]
        sel = (gids >= lo) & (gids < hi)
        local, t = gids[sel] - lo, times[sel]
        order = np.lexsort((t, local))
        counts = np.bincount(local, minlength=pop.n).reshape(1, pop.n)
        spikes[pop.name] = SpikeTrains.from_counts(t[order], counts)
    return QueueResult(
        spikes=spikes,
        initial_voltage={pop.name: v for pop, v in zip(net.pops, v0, strict=True)},
        n_spikes=int(counters[0]),
        n_deliveries=int(counters[1]),
        n_updates=int(counters[2]),
        t_end=t_end,
    )


def kick_matrix(con: Connection) -> tuple[np.ndarray, np.ndarray | None]:
    """Per-spike drive increments: dense ``(W / tau_s)^T`` ``(n_pre, n_post)`` and None, or
    low rank ``D / tau_s`` ``(n_pre, k)`` and ``K`` ``(n_post, k)``."""
    if con.weights is not None:
        return np.ascontiguousarray(con.weights.T / con.tau_s), None
    return np.ascontiguousarray(con.decoders / con.tau_s), np.ascontiguousarray(con.encoders)


class _PopState:
    """Per-neuron state of one population (numpy path)."""

    def __init__(self, pop: Population, v0: np.ndarray, tau_s: float) -> None:
        self.beta, self.tau_rc, self.tau_ref, self.tau_s = pop.bias, pop.tau_rc, pop.tau_ref, tau_s
        n = pop.n
        self.t, self.v, self.u, self.ref = np.zeros(n), v0.copy(), np.zeros(n), np.zeros(n)
        self.pred = np.full(n, np.inf)
        self.version = 0


def _run_numpy(
    net: _Net, v0: list[np.ndarray], t_end: float, tol: float, max_events: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference event loop: heapq of (time, kind, key, ...) entries.

    kind 0: a population's earliest predicted crossing ``(t, 0, global neuron, version, p)``,
    lazily invalidated by the population's version (its neurons are re-predicted together on
    every delivery, so the population keeps the minimum); kind 1: a delayed delivery
    ``(t, 1, seq, connection, pre neuron)``.
    """
    states = [_PopState(pop, v, ts) for pop, v, ts in zip(net.pops, v0, net.tau_s, strict=True)]
    kicks = [kick_matrix(con) for con in net.conns]
    heap: list[tuple] = []
    out_g: list[int] = []
    out_t: list[float] = []
    n_del = n_upd = seq = 0

    def refresh(p: int) -> None:
        st = states[p]
        st.version += 1
        j = int(np.argmin(st.pred))
        if st.pred[j] < t_end:
            heapq.heappush(heap, (float(st.pred[j]), 0, int(net.offsets[p]) + j, st.version, p))

    def deliver(c: int, i: int, t: float) -> None:
        nonlocal n_del, n_upd
        q = net.post_of[c]
        st = states[q]
        st.v, st.u = qnp.advance(st.t, st.v, st.u, st.ref, t, st.beta, st.tau_rc, st.tau_s)
        st.t[:] = t
        a, k = kicks[c]
        st.u = st.u + (a[i] if k is None else k @ a[i])
        st.pred = qnp.predict(
            st.t, st.v, st.u, st.ref, st.beta, st.tau_rc, st.tau_s, t_end, tol, st.pred
        )
        n_del += 1
        n_upd += st.beta.size
        refresh(q)

    for p in range(len(states)):
        st = states[p]
        st.pred = qnp.predict(st.t, st.v, st.u, st.ref, st.beta, st.tau_rc, st.tau_s, t_end, tol)
        n_upd += st.beta.size
        refresh(p)
    while heap:
        entry = heapq.heappop(heap)
        t = entry[0]
        if t >= t_end:
            break
        if entry[1] == 1:
            deliver(entry[3], entry[4], t)
        else:
            p = entry[4]
            st = states[p]
            if entry[3] != st.version:
                continue
            j = entry[2] - int(net.offsets[p])
            out_g.append(entry[2])
            out_t.append(t)
            st.u[j] *= np.exp(-(t - st.t[j]) / st.tau_s)
            st.t[j], st.v[j], st.ref[j] = t, 0.0, t + st.tau_ref
            self_fed = False
            for c in net.outgoing[p]:
                if net.conns[c].delay == 0.0:
                    deliver(c, j, t)
                    self_fed |= net.post_of[c] == p
                else:
                    seq += 1
                    heapq.heappush(heap, (t + net.conns[c].delay, 1, seq, c, j))
            if not self_fed:
                sl = slice(j, j + 1)
                st.pred[sl] = qnp.predict(
                    st.t[sl],
                    st.v[sl],
                    st.u[sl],
                    st.ref[sl],
                    st.beta[sl],
                    st.tau_rc,
                    st.tau_s,
                    t_end,
                    tol,
                )
                n_upd += 1
                refresh(p)
        if len(out_g) + n_del > max_events:
            raise SimulationError(
                f"more than max_events = {max_events} spikes + deliveries before t = {t:.6g} s "
                "(runaway recurrent excitation?)"
            )
    counters = np.array([len(out_g), n_del, n_upd], dtype=np.int64)
    return np.array(out_g, dtype=np.int64), np.array(out_t, dtype=float), counters
