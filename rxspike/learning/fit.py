"""Spiking transition functions whose decoders are fitted to recorded transitions.

A learned transition is a :class:`~rxspike.spiking.SpikingFunction` like a built one: the same
term populations (encoders, gains, biases drawn from the seed), the same network form (its
weights ``w_ij = alpha_j e_j . d_i`` come from the fitted decoders), the same npz file. Only the
decoders differ: instead of ``f`` at evaluation points they solve, jointly for all terms,

    D = argmin ||A D - Z||^2 + M (reg max(A))^2 ||D||^2      (nengo's LstsqL2; reg = 0.1)

where ``A`` ``(M, neurons)`` stacks the steady-state rates of every population at the observed
inputs (each point seen by its term's nearest piece, clipped to the box, as in evaluation; zero
for the other pieces) and ``Z`` ``(M, q)`` is the residual the terms must explain,
``Z = pinv(combine) (s_{t+1} - linear @ (s_t, u_t) - offset)``: what the known linear part does
not. No callable of the environment is used.

Two ways to say what is learned:

- structured (:func:`fit_spiking_function` with a spec whose terms carry ``function=None``):
  the user names each term's inputs and domains and the known linear part;
- unstructured (:func:`unstructured_spec`): one population over all inputs (state and control)
  per state component, learning the increment ``s_{t+1} - s_t``.

The transition noise ``Q`` is the covariance of the residuals of the fitted (spiking) function on
held-out transitions (:func:`learn_transition`).
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from os import PathLike
from typing import Any

import numpy as np

from rxspike._npz import NpzContent
from rxspike.errors import BuildError
from rxspike.learning.data import Transitions
from rxspike.nef import Decoders, LstsqL2
from rxspike.spiking import (
    OutputPopulation,
    Piece,
    SpikingFunction,
    SpikingFunctionSpec,
    Term,
    build_spiking_function,
    save_spiking_function,
)
from rxspike.spiking.io import function_from_content

__all__ = [
    "LearnedTransition",
    "activity_matrix",
    "data_box",
    "fit_spiking_function",
    "learn_transition",
    "load_learned",
    "rate_values",
    "save_learned",
    "sum_space_targets",
    "unstructured_spec",
    "with_term_decoders",
]


def sum_space_targets(sf: SpikingFunction, inputs: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """``Z = pinv(combine) (targets - linear @ inputs - offset)``: shape ``(M, q)``, the part
    of the targets ``(M, m)`` the terms must explain (least squares if ``combine`` is tall)."""
    residual = targets - inputs @ sf.linear.T - sf.offset
    z: np.ndarray = residual @ np.linalg.pinv(sf.combine).T
    return z


def activity_matrix(sf: SpikingFunction, inputs: np.ndarray) -> tuple[np.ndarray, list[slice]]:
    """Rates (Hz) of every term population at the inputs ``(M, d)``, as routed in evaluation.

    Returns ``(A, columns)``: ``A`` ``(M, neurons)`` (zero where a piece does not see the
    point), and ``columns[i]`` the slice of piece ``i`` (terms then pieces, in order).
    """
    _, _, jobs = sf.route(inputs)
    columns: list[slice] = []
    start = 0
    index: dict[tuple[int, int], int] = {}
    for t, pieces in enumerate(sf.pieces):
        for k, p in enumerate(pieces):
            index[t, k] = len(columns)
            columns.append(slice(start, start + p.ensemble.n_neurons))
            start += p.ensemble.n_neurons
    a = np.zeros((inputs.shape[0], start))
    for t, k, rows, clipped in jobs:
        a[rows, columns[index[t, k]]] = sf.pieces[t][k].ensemble.rates(clipped)
    return a, columns


def rate_values(sf: SpikingFunction, inputs: np.ndarray) -> np.ndarray:
    """The function's NEF rate model (decoded steady-state rates, no spikes) at ``(M, d)``:
    ``linear @ x + combine @ z_rates + offset``, shape ``(M, m)``."""
    x = np.asarray(inputs, dtype=np.float64)
    a, _ = activity_matrix(sf, x)
    decoders = [p.ensemble.decoders for ps in sf.pieces for p in ps]
    z = a @ np.concatenate([d.matrix for d in decoders])
    sel, _, _ = sf.route(x)
    for t, ps in enumerate(sf.pieces):
        for k, p in enumerate(ps):
            z[sel[:, t] == k] += p.ensemble.decoders.offset
    values: np.ndarray = x @ sf.linear.T + z @ sf.combine.T + sf.offset
    return values


def _term_columns(
    sf: SpikingFunction, term_outputs: Sequence[Sequence[int]] | None
) -> list[tuple[int, ...]]:
    q = sf.dim_sum
    if term_outputs is None:
        return [tuple(range(q))] * len(sf.pieces)
    outs = [tuple(int(j) for j in cols) for cols in term_outputs]
    if len(outs) != len(sf.pieces) or any(not 0 <= j < q for c in outs for j in c):
        raise BuildError(
            f"{sf.name}: term_outputs must name sum-space columns in [0, {q}) for each of the "
            f"{len(sf.pieces)} terms, got {term_outputs!r}"
        )
    return outs


def fit_spiking_function(
    spec: SpikingFunctionSpec,
    inputs: np.ndarray,
    targets: np.ndarray,
    seed: int | None = 0,
    *,
    form: str = "network",
    backend: str = "auto",
    reg: float = 0.1,
    term_outputs: Sequence[Sequence[int]] | None = None,
) -> SpikingFunction:
    """Build ``spec``'s populations from ``seed`` and fit all term decoders jointly to data.

    Args:
        spec: the structure; its terms' functions are ignored (give None).
        inputs: ``(M, d)`` observed stacked inputs (for a transition ``(s_t, u_t)``).
        targets: ``(M, m)`` observed outputs (``s_{t+1}``).
        seed: as :func:`~rxspike.spiking.build_spiking_function`.
        form: as :func:`~rxspike.spiking.build_spiking_function`.
        backend: as :func:`~rxspike.spiking.build_spiking_function`.
        reg: ridge of :class:`~rxspike.nef.LstsqL2` (nengo's 0.1).
        term_outputs: per term, the sum-space columns it may decode (None: all); the others are
            held at zero (the unstructured form gives each output its own population).

    Raises:
        BuildError: shapes that do not match the spec, non-finite data, a failed solve.
    """
    x = np.asarray(inputs, dtype=np.float64)
    y = np.asarray(targets, dtype=np.float64)
    m = np.asarray(spec.combine).shape[0]
    if x.ndim != 2 or y.ndim != 2 or x.shape[0] != y.shape[0] or y.shape[1] != m:
        raise BuildError(
            f"{spec.name}: inputs (M, {sum(spec.input_sizes)}) and targets (M, {m}) expected, "
            f"got {x.shape} and {y.shape}"
        )
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise BuildError(f"{spec.name}: the data contain NaN or inf")
    solver = LstsqL2(reg=reg)

    def solve(draft: SpikingFunction) -> list[list[Decoders]]:
        z = sum_space_targets(draft, x, y)
        a, columns = activity_matrix(draft, x)
        allowed = _term_columns(draft, term_outputs)
        piece_term = [t for t, ps in enumerate(draft.pieces) for _ in ps]
        d = np.zeros((a.shape[1], draft.dim_sum))
        rmse = np.zeros(draft.dim_sum)
        for j in range(draft.dim_sum):
            use = [c for c, t in zip(columns, piece_term, strict=True) if j in allowed[t]]
            if not use:
                continue
            idx = np.concatenate([np.arange(c.start, c.stop) for c in use])
            d[idx, j : j + 1], info = solver(a[:, idx], z[:, j])
            rmse[j] = info["rmses"][0]
        out, i = [], 0
        for ps in draft.pieces:
            row = []
            for _ in ps:
                row.append(Decoders(d[columns[i]], np.zeros(draft.dim_sum), rmse.copy()))
                i += 1
            out.append(row)
        return out

    return build_spiking_function(spec, seed, form=form, backend=backend, decoders=solve)


def unstructured_spec(
    low: np.ndarray,
    high: np.ndarray,
    state_dim: int,
    *,
    n_neurons: int = 500,
    n_output: int = 100,
    name: str = "learned transition",
) -> SpikingFunctionSpec:
    """One population of ``n_neurons`` over all inputs ``(s, u)`` per state component, learning
    ``s_{t+1} - s_t`` (``linear = [I 0]``, ``combine = I``); the box ``[low, high]`` ``(d,)`` is
    its input domain (e.g. the data's range, :func:`data_box`)."""
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    d = low.size
    ds = int(state_dim)
    terms = tuple(
        Term(f"d{k}", tuple(range(d)), None, (Piece((low, high), n_neurons),)) for k in range(ds)
    )
    return SpikingFunctionSpec(
        input_sizes=(ds, d - ds),
        terms=terms,
        combine=np.eye(ds),
        linear=np.eye(ds, d),
        output=OutputPopulation(n_output),
        name=name,
    )


def data_box(data: Transitions, margin: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """The range of the inputs ``(s_t, u_t)`` widened by ``margin`` of its span on each side."""
    x = data.inputs
    lo, hi = x.min(axis=0), x.max(axis=0)
    pad = margin * np.maximum(hi - lo, 1e-9)
    return lo - pad, hi + pad


@dataclass(frozen=True, eq=False)
class LearnedTransition:
    """A fitted transition ``s_{t+1} ~ N(function(s_t, u_t), noise)``.

    Attributes:
        function: the spiking function (batched; network form unless asked otherwise).
        noise: ``Q`` ``(ds, ds)``: covariance of the held-out residuals (symmetric PSD; may be
            singular when components share one error, as position and velocity do when
            ``x' = x + v'``).
        held_out_rmse: ``(ds,)`` one-step RMSE per state component on the held-out data.
        meta: JSON description (kind, sizes, seed, reg, fit seconds, env, ...).
    """

    function: SpikingFunction
    noise: np.ndarray
    held_out_rmse: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    def model_noise(self, floor: float = 1e-12) -> np.ndarray:
        """``Q + floor I``: the noise estimate made positive definite for a generative model."""
        noise: np.ndarray = self.noise + floor * np.eye(self.noise.shape[0])
        return noise


def learn_transition(
    data: Transitions,
    spec: SpikingFunctionSpec | None = None,
    seed: int | None = 0,
    *,
    held_out: float = 0.2,
    form: str = "network",
    reg: float = 0.1,
    n_neurons: int = 500,
    term_outputs: Sequence[Sequence[int]] | None = None,
) -> LearnedTransition:
    """Fit a transition to ``data``: ``spec`` (structured) or :func:`unstructured_spec` over the
    data's box (``spec=None``); ``held_out`` of the rows (drawn with ``seed``) are kept aside
    for the error and for ``Q``."""
    train, test = data.split(held_out, seed)
    ds = data.states.shape[1]
    kind = "structured"
    if spec is None:
        kind = "unstructured"
        low, high = data_box(train)
        spec = unstructured_spec(low, high, ds, n_neurons=n_neurons)
        term_outputs = [(k,) for k in range(ds)]
    start = time.perf_counter()
    sf = fit_spiking_function(
        spec, train.inputs, train.next_states, seed, form=form, reg=reg, term_outputs=term_outputs
    )
    fit_s = time.perf_counter() - start
    residual = test.next_states - sf.evaluate(test.inputs).values
    noise = np.atleast_2d(np.cov(residual, rowvar=False))
    noise = 0.5 * (noise + noise.T)
    rmse = np.sqrt(np.mean(residual**2, axis=0))
    meta = {
        "kind": kind,
        "env": data.meta.get("env"),
        "n_train": len(train),
        "n_held_out": len(test),
        "seed": seed,
        "reg": reg,
        "form": form,
        "neurons": sf.n_neurons,
        "fit_s": fit_s,
    }
    return LearnedTransition(sf, noise, rmse, meta)


LEARNED_FORMAT_VERSION = 1
"""Format version of the learned part of a model file (``x_noise``, ``x_held_out_rmse``,
``x_meta``, stored as ``x_format``; the function part has its own version). Files written
before it was stored have the same layout and load as version 1."""


def save_learned(learned: LearnedTransition, path: str | PathLike[str]) -> None:
    """Write the function (as :func:`~rxspike.spiking.save_spiking_function`) plus ``Q``, the
    held-out RMSE, the meta and :data:`LEARNED_FORMAT_VERSION`, atomically;
    :func:`~rxspike.spiking.load_spiking_function` also reads it."""
    save_spiking_function(
        learned.function,
        path,
        extra={
            "format": np.array(LEARNED_FORMAT_VERSION),
            "noise": learned.noise,
            "held_out_rmse": learned.held_out_rmse,
            "meta": np.array(json.dumps(learned.meta)),
        },
    )


def load_learned(path: str | PathLike[str]) -> LearnedTransition:
    """Read a file written by :func:`save_learned` (bit-identical arrays, checked; no pickle).

    Raises:
        FileNotFoundError: no such file.
        FileFormatError: a damaged file, a spiking function without the learned part, an
            unknown format version (named), a noise covariance that is not a finite symmetric
            ``(m, m)`` matrix; the message names the file and the problem.
    """
    c = NpzContent(path, "learned transition")
    sf = function_from_content(c)
    if not c.has("x_noise"):
        raise c.error("a spiking function but not a learned transition (no Q, 'x_noise')")
    c.format_version(LEARNED_FORMAT_VERSION, "x_format")
    m = sf.dim_out
    noise = c.array("x_noise", (m, m))
    eig = np.linalg.eigvalsh(noise) if np.array_equal(noise, noise.T) else None
    # a residual covariance of exactly dependent components is singular: its least
    # eigenvalue is 0 up to rounding
    if eig is None or eig.min() < -1e-9 * max(float(eig.max()), 0.0):
        raise c.error(
            "array 'x_noise' (the noise covariance Q) is not symmetric positive semi-definite"
        )
    return LearnedTransition(sf, noise, c.array("x_held_out_rmse", (m,)), c.json("x_meta"))


def with_term_decoders(sf: SpikingFunction, matrices: Sequence[np.ndarray]) -> SpikingFunction:
    """A copy of ``sf`` whose pieces (terms then pieces, flattened) read out ``matrices``
    (same shapes as their decoders); the populations and voltages are shared."""
    it = iter(matrices)
    pieces = tuple(
        tuple(
            replace(
                p,
                ensemble=p.ensemble.with_decoders(
                    replace(p.ensemble.decoders, matrix=np.asarray(next(it), dtype=np.float64))
                ),
            )
            for p in ps
        )
        for ps in sf.pieces
    )
    return replace(sf, pieces=pieces)
