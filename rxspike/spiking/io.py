"""Save and load a built :class:`~rxspike.spiking.function.SpikingFunction` (``.npz``, no pickle).

Layout: one JSON string ``meta`` (format version, name, form, backend, input sizes, term names
and inputs, pieces per term, read-out times, whether an output population exists) and float
arrays named ``t{term}p{piece}_{field}`` / ``out_{field}`` for every population (encoders, gain,
bias, max_rates, intercepts, eval_points, center, scale, decoders, decoder_offset, decoder_rmse,
lif = (tau_rc, tau_ref, threshold, reset), box low/high, initial voltages v0) plus ``combine``,
``linear`` and ``offset``. The term functions are not stored: a built function needs only its
decoders. Loading (no pickle) checks every array and restores it bit for bit.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from os import PathLike
from typing import Any

import numpy as np

from rxspike._npz import NpzContent, save_npz
from rxspike.nef import BuiltEnsemble
from rxspike.nef.ensemble import ensemble_from_content
from rxspike.sim.backend import BACKENDS
from rxspike.spiking.function import FORMS, BuiltPiece, Readout, SpikingFunction

__all__ = ["FORMAT_VERSION", "load_spiking_function", "save_spiking_function"]

FORMAT_VERSION = 1
"""The format version written into a saved spiking function (npz); another is refused."""

_ENSEMBLE_FIELDS = (
    "encoders",
    "gain",
    "bias",
    "max_rates",
    "intercepts",
    "eval_points",
    "center",
    "scale",
)


def _ensemble_arrays(prefix: str, ens: BuiltEnsemble) -> dict[str, np.ndarray]:
    out = {f"{prefix}_{k}": np.asarray(getattr(ens, k)) for k in _ENSEMBLE_FIELDS}
    out[f"{prefix}_decoders"] = ens.decoders.matrix
    out[f"{prefix}_decoder_offset"] = ens.decoders.offset
    out[f"{prefix}_decoder_rmse"] = ens.decoders.rmse
    lif = ens.lif
    out[f"{prefix}_lif"] = np.array([lif.tau_rc, lif.tau_ref, lif.threshold, lif.reset])
    return out


def _is_int(value: object, low: int = 0) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= low


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _field(
    c: NpzContent, meta: dict[str, Any], key: str, ok: Callable[[object], bool], want: str
) -> Any:
    if key not in meta:
        raise c.error(f"meta has no {key!r}")
    if not ok(meta[key]):
        raise c.error(f"meta {key!r} must be {want}, got {meta[key]!r:.80}")
    return meta[key]


def _int_list(low: int) -> Callable[[object], bool]:
    return lambda v: isinstance(v, list) and all(_is_int(x, low) for x in v)


def _distinct_names(value: object) -> bool:
    return (
        isinstance(value, list)
        and all(isinstance(x, str) for x in value)
        and len(set(value)) == len(value)
    )


def _columns(value: object, terms: int, d: int) -> bool:
    return (
        isinstance(value, list)
        and len(value) == terms
        and all(isinstance(c, list) and c and _int_list(0)(c) and max(c) < d for c in value)
    )


def _readout(value: object) -> bool:
    return (
        isinstance(value, list)
        and len(value) == 3
        and all(_is_number(x) for x in value)
        and value[0] >= 0
        and value[1] > 0
        and value[2] >= 0
    )


def _voltages(c: NpzContent, key: str, n: int) -> np.ndarray:
    v0 = c.array(key, (n,))
    if np.any((v0 < 0) | (v0 > 1)):
        raise c.error(f"array {key!r} has initial voltages outside [0, 1]")
    return v0


def save_spiking_function(
    sf: SpikingFunction, path: str | PathLike[str], *, extra: Mapping[str, np.ndarray] | None = None
) -> None:
    """Write ``sf`` to ``path`` (``.npz``; see the module docstring for the layout). The
    per-evaluation voltage Generator, if any, is not saved (a loaded function is deterministic).

    ``extra``: more arrays stored as ``x_<name>`` (e.g. a learned transition's noise estimate,
    :mod:`rxspike.learning`); :func:`load_spiking_function` ignores them.
    """
    r = sf.readout
    meta = {
        "format": FORMAT_VERSION,
        "name": sf.name,
        "form": sf.form,
        "backend": sf.backend,
        "input_sizes": list(sf.input_sizes),
        "term_names": list(sf.term_names),
        "term_inputs": [list(c) for c in sf.term_inputs],
        "n_pieces": [len(ps) for ps in sf.pieces],
        "readout": [r.settle, r.window, r.tau_s],
        "has_output": sf.output is not None,
    }
    arrays: dict[str, np.ndarray] = {
        "meta": np.array(json.dumps(meta)),
        "combine": sf.combine,
        "linear": sf.linear,
        "offset": sf.offset,
    }
    for t, pieces in enumerate(sf.pieces):
        for k, p in enumerate(pieces):
            prefix = f"t{t}p{k}"
            arrays.update(_ensemble_arrays(prefix, p.ensemble))
            arrays[f"{prefix}_low"] = p.low
            arrays[f"{prefix}_high"] = p.high
            arrays[f"{prefix}_v0"] = p.v0
    if sf.output is not None:
        assert sf.output_v0 is not None  # built with the output population
        arrays.update(_ensemble_arrays("out", sf.output))
        arrays["out_v0"] = sf.output_v0
    for key, value in (extra or {}).items():
        arrays[f"x_{key}"] = np.asarray(value)
    save_npz(path, **arrays)


def load_spiking_function(path: str | PathLike[str]) -> SpikingFunction:
    """Read a function written by :func:`save_spiking_function`. Every array and meta field
    is checked (dtype, shape against the meta, finite values, LIF constants, read-out times)
    before anything is built; no pickle is loaded.

    Raises:
        FileNotFoundError: no such file.
        FileFormatError: the file is damaged, not a saved spiking function, of another
            format version (named), or inconsistent; the message names the file and the
            problem.
    """
    return function_from_content(NpzContent(path, "spiking function"))


def function_from_content(c: NpzContent) -> SpikingFunction:
    """The spiking function in the loaded arrays ``c`` (checked; used by the loaders of the
    files that extend this layout, e.g. :func:`rxspike.learning.load_learned`)."""
    meta = c.json("meta")
    version = meta.get("format")
    if version != FORMAT_VERSION:
        raise c.error(
            f"spiking function format version {version!r:.40}, this rxspike reads version "
            f"{FORMAT_VERSION}"
        )
    sizes = _field(
        c, meta, "input_sizes", lambda v: _int_list(1)(v) and bool(v),
        "a non-empty list of sizes >= 1",
    )
    d = sum(sizes)
    names = _field(
        c, meta, "term_names", lambda v: _distinct_names(v) and bool(v), "a non-empty list of names"
    )
    inputs = _field(
        c, meta, "term_inputs", lambda v: _columns(v, len(names), d),
        f"one non-empty list of input columns below {d} per term",
    )
    n_pieces = _field(
        c, meta, "n_pieces",
        lambda v: isinstance(v, list) and _int_list(1)(v) and len(v) == len(names),
        "one count >= 1 per term",
    )
    readout = _field(
        c, meta, "readout", _readout, "[settle >= 0, window > 0, tau_s >= 0] (seconds)"
    )
    form = _field(c, meta, "form", lambda v: v in FORMS, f"one of {FORMS}")
    backend = _field(c, meta, "backend", lambda v: v in BACKENDS, f"one of {BACKENDS}")
    name = _field(c, meta, "name", lambda v: isinstance(v, str), "a string")
    has_out = _field(c, meta, "has_output", lambda v: isinstance(v, bool), "true or false")
    if form == "network" and not has_out:
        raise c.error("form 'network' needs the output population, which the file lacks")
    combine = c.array("combine", (None, None))
    m, q = combine.shape
    linear = c.array("linear", (m, d))
    offset = c.array("offset", (m,))
    pieces = []
    for t, (cols, n) in enumerate(zip(inputs, n_pieces, strict=True)):
        term = []
        for k in range(n):
            prefix = f"t{t}p{k}"
            ens = ensemble_from_content(c, f"{prefix}_", len(cols), q)
            low = c.array(f"{prefix}_low", (len(cols),))
            high = c.array(f"{prefix}_high", (len(cols),))
            if np.any(low > high):
                raise c.error(f"piece {prefix!r} has a box with low > high")
            term.append(BuiltPiece(ens, low, high, _voltages(c, f"{prefix}_v0", ens.n_neurons)))
        pieces.append(tuple(term))
    output = output_v0 = None
    if has_out:
        output = ensemble_from_content(c, "out_", q, q)
        output_v0 = _voltages(c, "out_v0", output.n_neurons)
    for array in (combine, linear, offset):
        array.flags.writeable = False
    return SpikingFunction(
        input_sizes=tuple(sizes),
        term_names=tuple(names),
        term_inputs=tuple(tuple(cols) for cols in inputs),
        pieces=tuple(pieces),
        combine=combine,
        linear=linear,
        offset=offset,
        output=output,
        output_v0=output_v0,
        readout=Readout(*(float(v) for v in readout)),
        form=form,
        backend=backend,
        name=name,
    )
