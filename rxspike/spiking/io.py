"""Save and load a built :class:`~rxspike.spiking.function.SpikingFunction` (``.npz``, no pickle).

Layout: one JSON string ``meta`` (format version, name, form, backend, input sizes, term names
and inputs, pieces per term, read-out times, whether an output population exists) and float
arrays named ``t{term}p{piece}_{field}`` / ``out_{field}`` for every population (encoders, gain,
bias, max_rates, intercepts, eval_points, center, scale, decoders, decoder_offset, decoder_rmse,
lif = (tau_rc, tau_ref, threshold, reset), box low/high, initial voltages v0) plus ``combine``,
``linear`` and ``offset``. The term functions are not stored: a built function needs only its
decoders. Loading with ``allow_pickle=False`` restores every array bit for bit.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from os import PathLike

import numpy as np

from rxspike._npz import save_npz
from rxspike.errors import BuildError
from rxspike.nef import BuiltEnsemble, Decoders, LIFParams
from rxspike.spiking.function import BuiltPiece, Readout, SpikingFunction

__all__ = ["FORMAT_VERSION", "load_spiking_function", "save_spiking_function"]

FORMAT_VERSION = 1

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


def _ensemble(prefix: str, a: dict[str, np.ndarray]) -> BuiltEnsemble:
    tau_rc, tau_ref, threshold, reset = (float(v) for v in a[f"{prefix}_lif"])
    return BuiltEnsemble(
        **{k: a[f"{prefix}_{k}"] for k in _ENSEMBLE_FIELDS},
        decoders=Decoders(
            a[f"{prefix}_decoders"], a[f"{prefix}_decoder_offset"], a[f"{prefix}_decoder_rmse"]
        ),
        lif=LIFParams(tau_rc, tau_ref, threshold, reset),
    )


def save_spiking_function(
    sf: SpikingFunction, path: str | PathLike, *, extra: Mapping[str, np.ndarray] | None = None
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
        arrays.update(_ensemble_arrays("out", sf.output))
        arrays["out_v0"] = sf.output_v0
    for key, value in (extra or {}).items():
        arrays[f"x_{key}"] = np.asarray(value)
    save_npz(path, **arrays)


def load_spiking_function(path: str | PathLike) -> SpikingFunction:
    """Read a function written by :func:`save_spiking_function`.

    Raises:
        BuildError: the file is not a saved spiking function or has another format version.
    """
    with np.load(path, allow_pickle=False) as f:
        a = {k: f[k] for k in f.files}
    try:
        meta = json.loads(str(a["meta"]))
    except (KeyError, ValueError) as exc:
        raise BuildError(f"{path}: not a saved spiking function (no valid 'meta')") from exc
    if meta.get("format") != FORMAT_VERSION:
        raise BuildError(
            f"{path}: spiking function format {meta.get('format')!r}, expected {FORMAT_VERSION}"
        )
    pieces = tuple(
        tuple(
            BuiltPiece(
                _ensemble(f"t{t}p{k}", a),
                a[f"t{t}p{k}_low"],
                a[f"t{t}p{k}_high"],
                a[f"t{t}p{k}_v0"],
            )
            for k in range(n)
        )
        for t, n in enumerate(meta["n_pieces"])
    )
    has_out = bool(meta["has_output"])
    for key in ("combine", "linear", "offset"):
        a[key].flags.writeable = False
    settle, window, tau_s = (float(v) for v in meta["readout"])
    return SpikingFunction(
        input_sizes=tuple(int(s) for s in meta["input_sizes"]),
        term_names=tuple(meta["term_names"]),
        term_inputs=tuple(tuple(int(c) for c in cols) for cols in meta["term_inputs"]),
        pieces=pieces,
        combine=a["combine"],
        linear=a["linear"],
        offset=a["offset"],
        output=_ensemble("out", a) if has_out else None,
        output_v0=a["out_v0"] if has_out else None,
        readout=Readout(settle, window, tau_s),
        form=meta["form"],
        backend=meta["backend"],
        name=meta["name"],
    )
