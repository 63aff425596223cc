"""Export a built spiking function to a NIR graph (:class:`nir.NIRGraph`).

Node layout (names as in :mod:`rxspike.neuromorphic.layout`; ``<p>`` is a population such as
``gravity_0`` for ``gravity[0]``)::

    x            Input (d,)            the stacked inputs, unclipped
    linear       Affine (m, d)         the exact linear pass-through and the constant offset
    <p>.in       Input (k_p + 1,)      the piece's clipped inputs, then its gate (1 or 0)
    <p>.encode   Affine (n_p, k_p + 1) gains x encoders, then the biases in the gate column
    <p>          LIF (n_p,)            the population (tau = tau_rc, r = 1, v_leak = v_reset)
    network form:
    <p>.weights  Linear (N_Q, n_p)     w_ji = alpha_j e_j . d_i (current units)
    <p>.offset   Linear (N_Q, k_p + 1) the decoders' constant part, gated (only if non-zero)
    output       CubaLIF (N_Q,)        Q (tau_syn = tau_s, tau_mem = tau_rc, v_leak = bias)
    output.filter LI (N_Q,)            the read-out filter exp(-t/tau_s)/tau_s
    output.decode Affine (m, N_Q)      combine @ Q's decoders (applied to rates in Hz)
    direct form:
    <p>.filter   LI (n_p,)             the read-out filter
    <p>.decode   Linear (m, n_p)       combine @ the piece's decoders
    <p>.offset   Linear (m, k_p + 1)   combine @ the decoders' constant part, gated
    y            Output (m,)           the value: its mean over the read-out window

The graph's metadata (key ``rxspike``, a JSON string) says what NIR has no field for: the
sigma-point protocol, the read-out window, the pieces' boxes and their selection and
clipping, and what the decoders and the linear node mean; every LIF node's metadata holds its
initial voltages (``initial_v``). Nothing else: every weight, bias and time constant is in a
node's own fields.

Exactness: NIR has no refractory period, so only functions whose populations all have
``tau_ref = 0`` are exported (:func:`to_nir` refuses others; re-solve them first with
:func:`rxspike.neuromorphic.without_refractory`).
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from rxspike.errors import BuildError
from rxspike.neuromorphic.layout import FORMAT, node_name, require_nir
from rxspike.spiking.function import BuiltPiece, SpikingFunction

__all__ = ["graph_metadata", "to_nir"]


def _check_refractory(sf: SpikingFunction) -> None:
    names = sf.population_names()
    lifs = [(name, p.ensemble.lif) for name, p in zip(names, _flat(sf), strict=True)]
    if sf.form == "network" and sf.output is not None:
        lifs.append(("output", sf.output.lif))
    bad = [name for name, lif in lifs if lif.tau_ref != 0]
    if bad:
        raise BuildError(
            f"{sf.name}: NIR has no refractory period, and populations {bad} have tau_ref > 0 "
            f"(e.g. {dict(lifs)[bad[0]].tau_ref} s); build with tau_ref=0 or re-solve the "
            f"decoders with rxspike.neuromorphic.without_refractory(g) before exporting"
        )


def _flat(sf: SpikingFunction) -> list[BuiltPiece]:
    return [p for ps in sf.pieces for p in ps]


def graph_metadata(sf: SpikingFunction) -> dict[str, Any]:
    """What the graph says beyond its nodes' fields (the value of the metadata key
    ``rxspike``, as a dict)."""
    r = sf.readout
    return {
        "format": FORMAT,
        "name": sf.name,
        "form": sf.form,
        "input_sizes": list(sf.input_sizes),
        "terms": [
            {
                "name": name,
                "inputs": list(cols),
                "pieces": [
                    {"node": node_name(f"{name}[{k}]"), "low": p.low.tolist(),
                     "high": p.high.tolist()}
                    for k, p in enumerate(ps)
                ],
            }
            for name, cols, ps in zip(sf.term_names, sf.term_inputs, sf.pieces, strict=True)
        ],
        "readout": {"settle": r.settle, "window": r.window},
        "protocol": (
            "Batched: one run per point (a sigma point of the unscented transform), all "
            "points of a message in one batch. Per point and term the piece whose box is "
            "nearest (Euclidean; ties: the first listed) is selected, its Input gets the "
            "point's term inputs clipped to the box and gate 1; the other pieces get zeros "
            "(gated off, silent). x gets the unclipped point. Every run simulates "
            "[0, settle + window) from the LIF nodes' metadata initial_v (synapses and "
            "filters empty; the output's synaptic current starts at the steady value of its "
            "constant inputs); the value is the mean of y over [settle, settle + window]."
        ),
        "decoders": (
            "The decode and offset nodes hold combine @ decoders: they map the filtered spike "
            "trains (LI, unit-area kernel exp(-t/tau)/tau, in Hz) to the output space; "
            "weights hold K_post @ decoders^T, K_post the output population's gains x "
            "encoders. Spikes are unit-area Dirac pulses (continuous time)."
        ),
        "units": "seconds; currents and voltages in the populations' own units",
    }


def to_nir(sf: SpikingFunction) -> Any:
    """The NIR graph of ``sf`` (both forms; see the module docstring for the layout).

    Raises:
        BuildError: a population has a refractory period (NIR has none).
        ImportError: the ``nir`` package is not installed.
    """
    nir = require_nir()
    _check_refractory(sf)
    m, d = sf.dim_out, sf.dim_in
    nodes: dict[str, Any] = {
        "x": nir.Input(np.array([d])),
        "linear": nir.Affine(
            np.array(sf.linear, dtype=np.float64), np.array(sf.offset, dtype=np.float64)
        ),
        "y": nir.Output(np.array([m])),
    }
    edges = [("x", "linear"), ("linear", "y")]
    network = sf.form == "network"
    if network:
        post = sf.output
        assert post is not None  # the network form has one
        k_post = post.scaled_encoders  # (N_Q, q), current per unit of z
        lif = post.lif
        n_q = post.n_neurons
        nodes["output"] = nir.CubaLIF(
            tau_syn=np.full(n_q, sf.readout.tau_s),
            tau_mem=np.full(n_q, lif.tau_rc),
            r=np.ones(n_q),
            v_leak=lif.reset + post.effective_bias,
            v_threshold=np.full(n_q, lif.threshold),
            v_reset=np.full(n_q, lif.reset),
            metadata={
                "initial_v": lif.reset + lif.span * np.asarray(sf.output_v0, dtype=np.float64)
            },
        )
        nodes["output.filter"] = nir.LI(
            tau=np.full(n_q, sf.readout.tau_s), r=np.ones(n_q), v_leak=np.zeros(n_q)
        )
        nodes["output.decode"] = nir.Affine(
            sf.combine @ post.decoders.matrix.T, sf.combine @ post.decoders.offset
        )
        edges += [("output", "output.filter"), ("output.filter", "output.decode"),
                  ("output.decode", "y")]
    for name, p in zip(sf.population_names(), _flat(sf), strict=True):
        ens, lif = p.ensemble, p.ensemble.lif
        n, k = ens.n_neurons, ens.dimensions
        base = node_name(name)
        nodes[f"{base}.in"] = nir.Input(np.array([k + 1]))
        enc = np.concatenate([ens.scaled_encoders, ens.effective_bias[:, None]], axis=1)
        nodes[f"{base}.encode"] = nir.Affine(enc, np.zeros(n))
        nodes[base] = nir.LIF(
            tau=np.full(n, lif.tau_rc),
            r=np.ones(n),
            v_leak=np.full(n, lif.reset),
            v_threshold=np.full(n, lif.threshold),
            v_reset=np.full(n, lif.reset),
            metadata={"initial_v": lif.reset + lif.span * np.asarray(p.v0, dtype=np.float64)},
        )
        edges += [(f"{base}.in", f"{base}.encode"), (f"{base}.encode", base)]
        dec = ens.decoders
        gate = np.zeros((0, k + 1))
        if network:
            nodes[f"{base}.weights"] = nir.Linear(k_post @ dec.matrix.T)
            edges += [(base, f"{base}.weights"), (f"{base}.weights", "output")]
            offset_column, target = k_post @ dec.offset, "output"
        else:
            nodes[f"{base}.filter"] = nir.LI(
                tau=np.full(n, sf.readout.tau_s), r=np.ones(n), v_leak=np.zeros(n)
            )
            nodes[f"{base}.decode"] = nir.Linear(sf.combine @ dec.matrix.T)
            edges += [(base, f"{base}.filter"), (f"{base}.filter", f"{base}.decode"),
                      (f"{base}.decode", "y")]
            offset_column, target = sf.combine @ dec.offset, "y"
        if np.any(offset_column != 0):
            gate = np.zeros((offset_column.size, k + 1))
            gate[:, k] = offset_column
            nodes[f"{base}.offset"] = nir.Linear(gate)
            edges += [(f"{base}.in", f"{base}.offset"), (f"{base}.offset", target)]
    return nir.NIRGraph(nodes, edges, metadata={"rxspike": json.dumps(graph_metadata(sf))})
