"""Event-driven pre -> post NEF network with exponential synapses, propagated in decoded space.

The pre population runs under constant inputs (:func:`simulate_constant`); its spikes, merged in
time order, are the events. A pre spike of neuron ``i`` adds ``d_i / tau_s`` to the
``k``-dimensional decoded synaptic state ``s`` (all dimensions share ``tau_s``), which decays as
``exp(-t / tau_s)`` between events; post neuron ``j`` receives
``J_j(t) = bias'_j + K_j . s(t)`` with ``K_j = alpha_j e_j / scale``, equal to
``bias'_j + sum_i w_ji a_i(t)`` for the dense weights ``W = K D^T`` (never formed). Between two
events each post voltage is ``V(t) = beta + c e^{-t/tau_s} + d e^{-t/tau_rc}``, whose threshold
crossings are found exactly up to ``tol`` seconds (see docs/event-simulator.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from os import PathLike

import numpy as np

from rxspike._npz import save_npz
from rxspike.errors import SimulationError
from rxspike.nef.connection import BuiltConnection
from rxspike.nef.dists import as_generator
from rxspike.nef.lif import LIFParams
from rxspike.sim.backend import kernels
from rxspike.sim.constant import ConstantResult, check_times, simulate_constant
from rxspike.sim.spikes import SpikeTrains, filtered_mean

__all__ = ["NetworkResult", "decoded_state", "feedforward_post", "merge_events", "simulate_network"]

_MAX_TAUS = 600.0  # longest run, in post tau_rc, of the closed-form read-out
_BLOCK_TAUS = 20.0  # time span (in tau_s) of one exponent-shifted cumulative-sum block


@dataclass(frozen=True, eq=False)
class NetworkResult:
    """Result of :func:`simulate_network` for a batch of ``b`` inputs.

    Attributes:
        pre: the pre population's result (spikes, activity, its own decoded read-out).
        post_spikes: post spike times in ``[0, settle + window)``.
        post_activity: mean filtered post activity over the window (Hz), ``(b, n_post)``.
        decoded: post read-out ``post_activity @ D_post + offset``, ``(b, k_post)``.
        post_initial_voltage: normalised post start voltages, ``(b, n_post)``.
    """

    pre: ConstantResult
    post_spikes: SpikeTrains
    post_activity: np.ndarray
    decoded: np.ndarray
    post_initial_voltage: np.ndarray

    @property
    def events(self) -> int:
        """Spike events simulated: pre spikes (delivered to all post neurons) plus post spikes."""
        return self.pre.events + self.post_spikes.n_spikes

    def to_npz(self, path: str | PathLike) -> None:
        """Save the post arrays and the pre spikes to ``.npz`` (no pickle)."""
        save_npz(
            path,
            pre_times=self.pre.spikes.times,
            pre_offsets=self.pre.spikes.offsets,
            post_times=self.post_spikes.times,
            post_offsets=self.post_spikes.offsets,
            post_activity=self.post_activity,
            decoded=self.decoded,
            post_initial_voltage=self.post_initial_voltage,
        )


def decoded_state(times: np.ndarray, vectors: np.ndarray, tau_s: float) -> np.ndarray:
    """Synaptic state right after each event: ``s_k = sum_{n<=k} e^{-(t_k-t_n)/tau_s} v_n/tau_s``.

    ``times`` sorted, shape ``(K,)``; ``vectors`` ``(K, k)``. Computed with cumulative sums in
    blocks of ``20 tau_s`` (exponents shifted per block, so nothing overflows).
    """
    out = np.empty_like(vectors, dtype=float)
    if times.size == 0:
        return out
    block = np.floor((times - times[0]) / (_BLOCK_TAUS * tau_s)).astype(np.int64)
    cuts = np.flatnonzero(np.diff(block)) + 1
    carry, t_carry = np.zeros(vectors.shape[1]), times[0]
    for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, times.size], strict=True):
        t0 = times[lo]
        w = np.exp((times[lo:hi] - t0) / tau_s)[:, None]
        acc = np.cumsum(w * vectors[lo:hi], axis=0) / tau_s
        acc += carry * np.exp(-(t0 - t_carry) / tau_s)
        out[lo:hi] = acc / w
        carry, t_carry = out[hi - 1], times[hi - 1]
    return out


def simulate_network(
    connection: BuiltConnection,
    inputs: np.ndarray,
    *,
    window: float = 0.05,
    settle: float = 0.05,
    tau_s: float = 0.005,
    decode_tau: float | None = None,
    seed: int | np.random.Generator | None = None,
    tol: float = 1e-12,
    backend: str = "auto",
    pre_voltage: np.ndarray | None = None,
    post_voltage: np.ndarray | None = None,
) -> NetworkResult:
    """Simulate pre (constant input) -> exponential synapses -> post, exactly, for a batch.

    Args:
        connection: built pre -> post connection (pre decoders of ``f``, post encoding).
        inputs: pre inputs in the user's domain, shape ``(b, d_pre)``.
        window, settle: read-out window (s) after a settling time (s); run ``[0, settle+window)``.
        tau_s: synaptic time constant (s), > 0 and different from the post ``tau_rc``.
        decode_tau: read-out filter of the post spikes (s); default ``tau_s``.
        seed: seed/Generator; pre then post initial voltages are drawn ``U(0, 1)``.
        tol: tolerance (s) on each post spike time (root bracketed, then Newton/bisection).
        backend: ``auto``, ``numpy`` or ``numba``.
        pre_voltage, post_voltage: normalised start voltages in ``[0, 1)``, shapes
            ``(b, n_pre)`` and ``(b, n_post)``, instead of random draws.
    """
    check_times(window, settle, tau_s)
    decode_tau = tau_s if decode_tau is None else float(decode_tau)
    check_times(window, settle, decode_tau)
    post = connection.post
    lif = post.lif
    if tau_s == 0 or abs(tau_s - lif.tau_rc) <= 1e-9 * lif.tau_rc:
        raise SimulationError(
            f"tau_s must be > 0 and differ from the post tau_rc ({lif.tau_rc}), got {tau_s}"
        )
    if not (np.isfinite(tol) and tol > 0):
        raise SimulationError(f"tol must be a positive time, got {tol}")
    name, _ = kernels(backend)
    rng = as_generator(seed)
    pre_res = simulate_constant(
        connection.pre,
        inputs,
        window=window,
        settle=settle,
        tau_s=tau_s,
        seed=rng,
        backend=name,
        initial_voltage=pre_voltage,
    )
    nb, n_post = pre_res.activity.shape[0], post.n_neurons
    if post_voltage is None:
        v0 = rng.uniform(0.0, 1.0, size=(nb, n_post))
    else:
        v0 = np.asarray(post_voltage, dtype=float)
        if v0.shape != (nb, n_post) or not np.all((v0 >= 0) & (v0 < 1)):
            raise SimulationError(f"post_voltage must have shape {(nb, n_post)} in [0, 1)")
    k_enc = connection.drive_encoders / lif.span
    beta = np.broadcast_to(connection.post_bias / lif.span, (nb, n_post))
    dec = connection.decoders.matrix
    t_end = settle + window
    times = pre_res.spikes.times
    rows = np.repeat(np.arange(nb * connection.pre.n_neurons), np.diff(pre_res.spikes.offsets))
    order, ev_off = merge_events(times, rows // connection.pre.n_neurons, nb, name)
    ev_times, ev_vectors = times[order], dec[(rows % connection.pre.n_neurons)[order]]
    trains, _ = feedforward_post(
        ev_times, ev_vectors, ev_off, k_enc, beta, v0, lif, tau_s, t_end, tol=tol, backend=name
    )
    act = filtered_mean(trains, settle, t_end, decode_tau)
    return NetworkResult(
        pre=pre_res,
        post_spikes=trains,
        post_activity=act,
        decoded=post.decode(act),
        post_initial_voltage=v0,
    )


def feedforward_post(
    ev_times: np.ndarray,
    ev_vectors: np.ndarray,
    ev_offsets: np.ndarray,
    k_enc: np.ndarray,
    beta: np.ndarray,
    v0: np.ndarray,
    lif: LIFParams,
    tau_s: float,
    t_end: float,
    *,
    tol: float = 1e-12,
    backend: str = "auto",
) -> tuple[SpikeTrains, int]:
    """Spikes of a post population driven by known input events, exactly, for a batch.

    Args:
        ev_times: the input spike times (s), flat, sorted within each batch element; batch
            element ``b`` owns ``ev_times[ev_offsets[b]:ev_offsets[b + 1]]``.
        ev_vectors: ``(K, k)`` the decoded increment ``d_i`` carried by each event: the
            synaptic state ``s`` jumps by ``d_i / tau_s`` and decays with ``tau_s``; post
            neuron ``j`` receives the normalised current ``beta_j + k_enc_j . s(t)``.
        ev_offsets: ``(b + 1,)`` event offsets per batch element.
        k_enc: ``(n, k)`` normalised drive encoders (``alpha_j e_j / (scale span)``).
        beta: ``(b, n)`` constant normalised post currents; v0: ``(b, n)`` start voltages.
        lif: post LIF constants; tau_s: synaptic time constant (s), != ``lif.tau_rc``.
        t_end: end of the run (s), at most 600 ``tau_rc``; tol: tolerance (s) on spike times.
        backend: ``numba`` (skips by bounds, see :func:`rxspike.sim._numba_kernels.network_post`)
            or ``numpy`` (the reference: every interval of every neuron checked).

    Returns:
        ``(trains, checks)``: the post spike trains ``(b, n)`` in ``[0, t_end)`` and the exact
        (neuron, interval) checks done.
    """
    name, kern = kernels(backend)
    nb, n = v0.shape
    if t_end > _MAX_TAUS * lif.tau_rc:
        raise SimulationError(
            f"t_end = {t_end} s exceeds {_MAX_TAUS:g} tau_rc ({lif.tau_rc} s): too long a run "
            "for the closed-form membrane read-out"
        )
    ev_times = np.ascontiguousarray(ev_times, dtype=float)
    k = k_enc.shape[1]
    ev_vectors = np.ascontiguousarray(ev_vectors, dtype=float).reshape(-1, k)
    ev_offsets = np.asarray(ev_offsets, dtype=np.int64)
    if name == "numpy":
        parts = [slice(ev_offsets[b], ev_offsets[b + 1]) for b in range(nb)]
        times_b = [ev_times[p] for p in parts]
        drives = [decoded_state(ev_times[p], ev_vectors[p], tau_s) @ k_enc.T for p in parts]
        times, counts = kern.network_post(
            times_b, drives, beta, v0, lif.tau_rc, lif.tau_ref, tau_s, t_end, tol
        )
        return SpikeTrains.from_counts(times, counts), int((ev_times.size + nb) * n)
    # interval lengths: per batch element from 0 to its first event, ..., its last to t_end
    h = np.insert(ev_times, ev_offsets[1:], t_end) - np.insert(ev_times, ev_offsets[:-1], 0.0)
    cap = int(t_end / max(lif.tau_ref, 1e-4)) + 2
    while True:
        out, counts, overflow, checks = kern.network_post(
            ev_times,
            ev_offsets,
            ev_vectors,
            np.exp(-h / tau_s),
            np.exp(-h / lif.tau_rc),
            np.ascontiguousarray(k_enc, dtype=float),
            np.ascontiguousarray(beta, dtype=float),
            np.ascontiguousarray(v0, dtype=float),
            float(lif.tau_rc),
            float(lif.tau_ref),
            float(tau_s),
            float(t_end),
            float(tol),
            cap,
        )
        if not overflow:
            break
        cap *= 4
    mask = np.arange(cap)[None, None, :] < counts[:, :, None]
    return SpikeTrains.from_counts(out[mask], counts), int(checks)


def merge_events(
    times: np.ndarray, group: np.ndarray, n_groups: int, backend: str = "auto"
) -> tuple[np.ndarray, np.ndarray]:
    """Stable order sorting events by ``(group, time)`` and the ``(n_groups + 1,)`` group
    offsets; ``times`` ``(K,)`` finite and >= 0, ``group`` ``(K,)`` integers in
    ``[0, n_groups)``. numba: a counting sort, O(K); numpy: ``lexsort``."""
    times = np.ascontiguousarray(times, dtype=float)
    group = np.ascontiguousarray(group, dtype=np.int64)
    name, kern = kernels(backend)
    if name == "numba" and times.size:
        return kern.merge_order(
            times, group, int(n_groups), float(times.max()) * (1 + 1e-12) + 1e-300
        )
    offsets = np.zeros(n_groups + 1, dtype=np.int64)
    np.cumsum(np.bincount(group, minlength=n_groups), out=offsets[1:])
    return np.lexsort((times, group)), offsets
