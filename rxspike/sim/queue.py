"""The queue implementation of :func:`rxspike.sim.simulate`: any graph of LIF populations with
exponential synapses (recurrent, delays).

Unlike the feed-forward implementation (every presynaptic event is known up front), the future
here is not known: a priority queue holds each neuron's predicted next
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
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np

from rxspike.errors import SimulationError
from rxspike.sim import _queue_numpy as qnp

if TYPE_CHECKING:
    from rxspike.sim.network import Connection, Population

_queue_numba: ModuleType | None
try:
    from rxspike.sim import _queue_numba
except ImportError:  # pragma: no cover - numba missing
    _queue_numba = None

__all__ = ["run"]


def run(
    net: Any, v0: list[np.ndarray], t_end: float, tol: float, max_events: int, backend: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One run of a network (its per-run view, see :class:`rxspike.sim.network.Network`) from
    start voltages ``v0`` (one ``(n,)`` array per population): the emitted spikes as global
    neuron ids and times (emission order) and the counters (spikes, deliveries, updates)."""
    if backend == "numba" and _queue_numba is not None:
        out: tuple[np.ndarray, np.ndarray, np.ndarray] = _queue_numba.run(
            net, v0, t_end, float(tol), int(max_events)
        )
        return out
    return _run_numpy(net, v0, t_end, float(tol), int(max_events))


def kick_matrix(con: Connection) -> tuple[np.ndarray, np.ndarray | None]:
    """Per-spike drive increments: dense ``(W / tau_s)^T`` ``(n_pre, n_post)`` and None, or
    low rank ``D / tau_s`` ``(n_pre, k)`` and ``K`` ``(n_post, k)``."""
    if con.weights is not None:
        return np.ascontiguousarray(con.weights.T / con.tau_s), None
    assert con.encoders is not None and con.decoders is not None  # Connection.__post_init__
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
    net: Any, v0: list[np.ndarray], t_end: float, tol: float, max_events: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference event loop: heapq of (time, kind, key, ...) entries.

    kind 0: a population's earliest predicted crossing ``(t, 0, global neuron, version, p)``,
    lazily invalidated by the population's version (its neurons are re-predicted together on
    every delivery, so the population keeps the minimum); kind 1: a delayed delivery
    ``(t, 1, seq, connection, pre neuron)``.
    """
    states = [_PopState(pop, v, ts) for pop, v, ts in zip(net.pops, v0, net.tau_s, strict=True)]
    kicks = [kick_matrix(con) for con in net.conns]
    heap: list[tuple[float, int, int, int, int]] = []  # (time, kind, key, ..., ...)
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
    return np.array(out_g, dtype=np.int64), np.array(out_t, dtype=np.float64), counters
