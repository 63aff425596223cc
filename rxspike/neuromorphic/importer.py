"""Import a NIR graph of rxspike's P -> Q shape as a :class:`~rxspike.spiking.SpikingFunction`.

The graph must have the layout of :mod:`rxspike.neuromorphic.export` (either form). The
import reads the nodes' own fields: encoders and biases from the ``encode`` Affines, time
constants, thresholds, resets, ``r`` and ``w_in`` from the LIF/CubaLIF/LI nodes, the P -> Q
weights from the ``weights`` Linears, the read-out from ``decode`` and ``linear``. The
``rxspike`` metadata supplies only what NIR cannot say (the boxes and their selection, the
read-out window, the initial voltages on each LIF node).

The event-driven simulator needs the P -> Q weights in factored form ``W = K D^T``: the import
stacks every piece's weights (and gated offset columns) and takes their SVD, keeping the
singular values above ``1e-12`` of the largest. An exported graph has rank ``q`` (the sum
space); a graph whose weights were edited to full rank imports too (slower: the rank is the
shared state's dimension). The imported function's sum space is that factor space followed by
the output space (``combine = [0 | I]``): the same values, in other coordinates.

Anything else is refused with a :class:`~rxspike.errors.BuildError` naming the node (or the
edge, or the metadata key): other node types (``Conv2d``, ``Delay``, ``IF``, ...), a cycle
(recurrence), an edge or node the layout has no place for, a refractory-free population with
non-uniform constants, non-finite fields, shapes that do not fit.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from rxspike.errors import BuildError
from rxspike.nef import BuiltEnsemble, Decoders, LIFParams
from rxspike.neuromorphic.layout import FORMAT, METADATA_KEY, require_nir
from rxspike.spiking.function import BuiltPiece, Readout, SpikingFunction

__all__ = ["from_nir"]

_META_KEYS = {"format", "name", "form", "input_sizes", "terms", "readout", "protocol",
              "decoders", "units"}
_TERM_KEYS = {"name", "inputs", "pieces"}
_PIECE_KEYS = {"node", "low", "high"}
_NODE_META = {"initial_v"}
_RANK_TOL = 1e-12


class _Graph:
    """The graph's nodes and edges with checked look-ups (errors name the node)."""

    def __init__(self, graph: Any, where: str) -> None:
        nir = require_nir()
        self.nir = nir
        self.where = where
        if not isinstance(graph, nir.NIRGraph):
            raise BuildError(f"{where}: not a NIR graph ({type(graph).__name__})")
        self.nodes = dict(graph.nodes)
        self.edges = {(str(a), str(b)) for a, b in graph.edges}
        self.used: set[str] = set()
        self.expected: set[tuple[str, str]] = set()
        allowed = (nir.Input, nir.Output, nir.Affine, nir.Linear, nir.LIF, nir.CubaLIF, nir.LI)
        for name, node in self.nodes.items():
            if type(node) not in allowed:
                raise BuildError(
                    f"{where}: node {name!r} is a {type(node).__name__}; rxspike evaluates "
                    f"P -> Q graphs of Input, Affine, Linear, LIF, CubaLIF, LI and Output nodes"
                )
            for key in (getattr(node, "metadata", None) or {}):
                if key not in _NODE_META:
                    raise BuildError(f"{where}: node {name!r} has an unknown metadata field "
                                     f"{key!r}")
        for a, b in self.edges:
            for end in (a, b):
                if end not in self.nodes:
                    raise BuildError(f"{where}: edge ({a!r}, {b!r}) names no node {end!r}")
        self._check_acyclic()

    def _check_acyclic(self) -> None:
        out: dict[str, list[str]] = {n: [] for n in self.nodes}
        for a, b in self.edges:
            out[a].append(b)
        state: dict[str, int] = {}
        for root in self.nodes:
            stack = [(root, iter(out[root]))]
            if state.get(root):
                continue
            state[root] = 1
            while stack:
                node, children = stack[-1]
                child = next(children, None)
                if child is None:
                    state[node] = 2
                    stack.pop()
                elif state.get(child) == 1:
                    raise BuildError(
                        f"{self.where}: node {child!r} is on a cycle (recurrent graph); rxspike "
                        f"evaluates feed-forward P -> Q graphs"
                    )
                elif not state.get(child):
                    state[child] = 1
                    stack.append((child, iter(out[child])))

    def node(self, name: str, kind: type) -> Any:
        node = self.nodes.get(name)
        if node is None:
            raise BuildError(f"{self.where}: the P -> Q layout needs a node {name!r}")
        if type(node) is not kind:
            raise BuildError(
                f"{self.where}: node {name!r} must be a {kind.__name__}, got {type(node).__name__}"
            )
        self.used.add(name)
        return node

    def input_size(self, name: str, size: int) -> None:
        """Check that the Input node ``name`` carries ``size`` values."""
        shape = np.asarray(self.nodes[name].input_type.get("input", []), dtype=np.float64)
        if shape.size != 1 or int(shape[0]) != size:
            raise BuildError(f"{self.where}: Input node {name!r} must have shape ({size},), got "
                             f"{shape.astype(int).tolist()}")

    def optional(self, name: str, kind: type) -> Any:
        return self.node(name, kind) if name in self.nodes else None

    def edge(self, a: str, b: str) -> None:
        if (a, b) not in self.edges:
            raise BuildError(f"{self.where}: the P -> Q layout needs the edge ({a!r}, {b!r})")
        self.expected.add((a, b))

    def array(self, name: str, node: Any, field: str, shape: tuple[int, ...]) -> np.ndarray:
        return self.values(name, field, getattr(node, field), shape)

    def values(self, name: str, field: str, raw: Any, shape: tuple[int, ...]) -> np.ndarray:
        try:
            value = np.asarray(raw, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise BuildError(f"{self.where}: node {name!r} field {field!r} is not numeric") from exc
        if value.shape != shape:
            value = np.broadcast_to(value, shape) if value.ndim == 0 else value
        if value.shape != shape:
            raise BuildError(
                f"{self.where}: node {name!r} field {field!r} has shape {value.shape}, "
                f"expected {shape}"
            )
        if not np.all(np.isfinite(value)):
            raise BuildError(f"{self.where}: node {name!r} field {field!r} is not finite")
        return np.array(value, dtype=np.float64)

    def uniform(self, name: str, node: Any, field: str, n: int) -> float:
        value = self.array(name, node, field, (n,))
        if np.any(value != value[0]):
            raise BuildError(
                f"{self.where}: node {name!r} field {field!r} varies across neurons; rxspike's "
                f"populations share one value"
            )
        return float(value[0])

    def finish(self) -> None:
        for name in self.nodes:
            if name not in self.used:
                raise BuildError(f"{self.where}: node {name!r} has no place in the P -> Q layout")
        for a, b in sorted(self.edges - self.expected):
            raise BuildError(f"{self.where}: edge ({a!r}, {b!r}) has no place in the P -> Q "
                             f"layout")


def _metadata(graph: Any, where: str) -> dict[str, Any]:
    raw: Any = (graph.metadata or {}).get(METADATA_KEY)  # a nir graph's, read from a file
    if isinstance(raw, bytes):
        raw = raw.decode("utf8")
    try:
        meta = json.loads(raw)
    except (TypeError, ValueError) as exc:
        raise BuildError(f"{where}: no valid {METADATA_KEY!r} metadata (a JSON string)") from exc
    if not isinstance(meta, dict):
        raise BuildError(f"{where}: metadata {METADATA_KEY!r} must be a JSON object")
    for key in meta:
        if key not in _META_KEYS:
            raise BuildError(f"{where}: unknown metadata field {key!r}")
    if meta.get("format") != FORMAT:
        raise BuildError(f"{where}: metadata format {meta.get('format')!r}, expected {FORMAT!r}")
    if meta.get("form") not in ("network", "direct"):
        raise BuildError(f"{where}: metadata form must be 'network' or 'direct'")
    for term in meta.get("terms", []):
        unknown = set(term) - _TERM_KEYS
        unknown |= {k for p in term.get("pieces", []) for k in p} - _PIECE_KEYS
        if unknown:
            raise BuildError(f"{where}: unknown metadata field(s) {sorted(unknown)} in term "
                             f"{term.get('name')!r}")
    return meta


def _lif(
    g: _Graph, name: str, node: Any, n: int, *, cuba: bool
) -> tuple[LIFParams, np.ndarray, np.ndarray, np.ndarray]:
    """(params, r, v_leak, normalised initial voltages) of a LIF or CubaLIF node."""
    tau = g.uniform(name, node, "tau_mem" if cuba else "tau", n)
    threshold = g.uniform(name, node, "v_threshold", n)
    reset = g.uniform(name, node, "v_reset", n)
    try:
        lif = LIFParams(tau_rc=tau, tau_ref=0.0, threshold=threshold, reset=reset)
    except BuildError as exc:
        raise BuildError(f"{g.where}: node {name!r}: {exc}") from exc
    r = g.array(name, node, "r", (n,))
    v_leak = g.array(name, node, "v_leak", (n,))
    meta = node.metadata or {}
    if "initial_v" in meta:
        v0 = (g.values(name, "initial_v", meta["initial_v"], (n,)) - reset) / lif.span
    else:
        v0 = np.zeros(n)
    return lif, r, v_leak, v0


def _ensemble(
    encoders_gain: np.ndarray, bias: np.ndarray, decoders: Decoders, lif: LIFParams
) -> BuiltEnsemble:
    """A population whose currents are ``encoders_gain @ x + bias`` (identity domain map)."""
    n, k = encoders_gain.shape
    gain = np.linalg.norm(encoders_gain, axis=1)
    safe = np.where(gain > 0, gain, 1.0)
    encoders = encoders_gain / safe[:, None]
    encoders[gain == 0, 0] = 1.0
    return BuiltEnsemble(
        encoders=encoders, gain=gain, bias=bias, max_rates=np.zeros(n), intercepts=np.zeros(n),
        eval_points=np.zeros((0, k)), center=np.zeros(k), scale=np.ones(k), decoders=decoders,
        lif=lif,
    )


def from_nir(graph: Any, *, where: str = "NIR graph") -> SpikingFunction:
    """The spiking function of a NIR graph written by :func:`rxspike.neuromorphic.to_nir`
    (possibly edited, see the module docstring); ``where`` names it in errors (e.g. the file).

    Raises:
        BuildError: the graph does not have the P -> Q shape (names the node, edge or key).
    """
    g = _Graph(graph, where)
    meta = _metadata(graph, where)
    try:
        sizes = tuple(int(s) for s in meta["input_sizes"])
        readout = meta["readout"]
        settle, window = float(readout["settle"]), float(readout["window"])
        terms = meta["terms"]
        names = [str(t["name"]) for t in terms]
        term_inputs = [tuple(int(c) for c in t["inputs"]) for t in terms]
        boxes = [[(np.asarray(p["low"], dtype=np.float64), np.asarray(p["high"], dtype=np.float64),
                   str(p["node"])) for p in t["pieces"]] for t in terms]
    except (KeyError, TypeError, ValueError) as exc:
        raise BuildError(f"{where}: metadata {METADATA_KEY!r} is malformed ({exc!r})") from exc
    nir = g.nir
    d = sum(sizes)
    if not sizes or min(sizes) < 1:
        raise BuildError(f"{where}: metadata input_sizes must be positive, got {sizes}")
    if not names:
        raise BuildError(f"{where}: metadata terms lists no term")
    for name, cols in zip(names, term_inputs, strict=True):
        if not cols or len(set(cols)) != len(cols) or not all(0 <= c < d for c in cols):
            raise BuildError(f"{where}: term {name!r} inputs {list(cols)} must be distinct "
                             f"indices in [0, {d})")
    g.node("x", nir.Input)
    g.input_size("x", d)
    bases = [base for t in boxes for _, _, base in t]
    if len(set(bases)) != len(bases):
        raise BuildError(f"{where}: metadata names a population node twice ({bases})")
    out_node = g.node("y", nir.Output)
    lin = g.node("linear", nir.Affine)
    g.edge("x", "linear")
    g.edge("linear", "y")
    linear = np.asarray(lin.weight, dtype=np.float64)
    m = linear.shape[0] if linear.ndim == 2 else -1
    linear = g.array("linear", lin, "weight", (m, d))
    offset = g.array("linear", lin, "bias", (m,))
    if int(np.prod(out_node.output_type.get("output", [m]))) != m:
        raise BuildError(f"{where}: node 'y' must have {m} outputs (the linear node's)")
    network = meta["form"] == "network"
    pops = []  # (term, piece, base, ensemble parts)
    tau_s: float | None = None
    n_q = 0
    if network:
        q_node = g.node("output", nir.CubaLIF)
        n_q = int(np.asarray(q_node.tau_mem).size)
        q_lif, q_r, q_leak, q_v0 = _lif(g, "output", q_node, n_q, cuba=True)
        tau_s = g.uniform("output", q_node, "tau_syn", n_q)
        w_in = g.array("output", q_node, "w_in", (n_q,))
        li = g.node("output.filter", nir.LI)
        dec = g.node("output.decode", nir.Affine)
        for a, b in (("output", "output.filter"), ("output.filter", "output.decode"),
                     ("output.decode", "y")):
            g.edge(a, b)
        _check_filter(g, "output.filter", li, n_q, tau_s)
        q_decode = g.array("output.decode", dec, "weight", (m, n_q))
        q_decode_bias = g.array("output.decode", dec, "bias", (m,))
    for t, (tname, cols) in enumerate(zip(names, term_inputs, strict=True)):
        if not boxes[t]:
            raise BuildError(f"{where}: term {tname!r} lists no pieces")
        for k, (low, high, base) in enumerate(boxes[t]):
            dim = len(cols)
            if (low.shape != (dim,) or high.shape != (dim,) or not np.all(high > low)
                    or not np.all(np.isfinite(low) & np.isfinite(high))):
                raise BuildError(f"{where}: term {tname!r} piece {k}: box needs finite low < "
                                 f"high of {dim} coordinates")
            g.node(f"{base}.in", nir.Input)
            g.input_size(f"{base}.in", dim + 1)
            enc_node = g.node(f"{base}.encode", nir.Affine)
            p_node = g.node(base, nir.LIF)
            g.edge(f"{base}.in", f"{base}.encode")
            g.edge(f"{base}.encode", base)
            n = int(np.asarray(p_node.tau).size)
            lif, r, v_leak, v0 = _lif(g, base, p_node, n, cuba=False)
            if np.any(v_leak != lif.reset):
                raise BuildError(f"{where}: node {base!r} field 'v_leak' must equal v_reset (a "
                                 f"gated-off population rests at its reset)")
            enc = g.array(f"{base}.encode", enc_node, "weight", (n, dim + 1))
            enc_bias = g.array(f"{base}.encode", enc_node, "bias", (n,))
            if np.any(enc_bias != 0):
                raise BuildError(f"{where}: node {base + '.encode'!r} field 'bias' must be 0 (the "
                                 f"biases sit in the gate column, so a gated-off piece is silent)")
            enc = enc * r[:, None]  # r scales the current
            pops.append({"t": t, "k": k, "base": base, "n": n, "lif": lif, "v0": v0, "enc": enc,
                         "low": low, "high": high, "dim": dim})
            off = g.optional(f"{base}.offset", nir.Linear)
            target = "output" if network else "y"
            rows = n_q if network else m
            if off is not None:
                g.edge(f"{base}.in", f"{base}.offset")
                g.edge(f"{base}.offset", target)
                gate = g.array(f"{base}.offset", off, "weight", (rows, dim + 1))
                if np.any(gate[:, :dim] != 0):
                    raise BuildError(f"{where}: node {base + '.offset'!r} may weigh only the "
                                     f"gate (its last column)")
                pops[-1]["offset"] = gate[:, dim]
            else:
                pops[-1]["offset"] = np.zeros(rows)
            if network:
                w = g.node(f"{base}.weights", nir.Linear)
                g.edge(base, f"{base}.weights")
                g.edge(f"{base}.weights", "output")
                pops[-1]["w"] = g.array(f"{base}.weights", w, "weight", (n_q, n))
            else:
                li = g.node(f"{base}.filter", nir.LI)
                dec = g.node(f"{base}.decode", nir.Linear)
                for a, b in ((base, f"{base}.filter"), (f"{base}.filter", f"{base}.decode"),
                             (f"{base}.decode", "y")):
                    g.edge(a, b)
                if tau_s is None:
                    tau_s = g.uniform(f"{base}.filter", li, "tau", n)
                _check_filter(g, f"{base}.filter", li, n, tau_s)
                pops[-1]["w"] = g.array(f"{base}.decode", dec, "weight", (m, n))
    g.finish()
    if not (np.isfinite(settle) and settle >= 0 and np.isfinite(window) and window > 0):
        raise BuildError(f"{where}: metadata readout needs settle >= 0 and window > 0, got "
                         f"{readout!r}")
    lifs = [p["lif"] for p in pops] + ([q_lif] if network else [])
    assert tau_s is not None  # set by the output population or the first piece
    if not (np.isfinite(tau_s) and tau_s > 0) or any(
        abs(tau_s - lif.tau_rc) <= 1e-9 * lif.tau_rc for lif in lifs
    ):
        raise BuildError(f"{where}: the synaptic and read-out tau ({tau_s} s) must be positive "
                         f"and differ from the membranes' tau")
    readout_times = Readout(settle, window, tau_s)
    if network:
        return _network(meta, sizes, names, term_inputs, pops, linear, offset, readout_times,
                        (q_lif, q_r * w_in, q_leak, q_v0, q_decode, q_decode_bias, n_q))
    pieces = _pieces(pops, len(names), [(p["w"].T, p["offset"]) for p in pops])
    return SpikingFunction(
        input_sizes=sizes, term_names=tuple(names), term_inputs=tuple(term_inputs),
        pieces=pieces, combine=_frozen(np.eye(m)), linear=_frozen(linear),
        offset=_frozen(offset), output=None, output_v0=None, readout=readout_times,
        form="direct", name=str(meta.get("name", "imported")),
    )


def _check_filter(g: _Graph, name: str, node: Any, n: int, tau_s: float) -> None:
    if g.uniform(name, node, "tau", n) != tau_s:
        raise BuildError(f"{g.where}: node {name!r} field 'tau' must equal the synaptic "
                         f"tau_syn ({tau_s} s): rxspike filters with one time constant")
    if np.any(g.array(name, node, "r", (n,)) != 1) or np.any(g.array(name, node, "v_leak",
                                                                      (n,)) != 0):
        raise BuildError(f"{g.where}: node {name!r} must have r = 1 and v_leak = 0 (a "
                         f"unit-area read-out filter)")


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


def _pieces(pops: list[dict[str, Any]], n_terms: int, decoders: list[tuple[np.ndarray, np.ndarray]]
            ) -> tuple[tuple[BuiltPiece, ...], ...]:
    out: list[list[BuiltPiece]] = [[] for _ in range(n_terms)]
    for p, (matrix, off) in zip(pops, decoders, strict=True):
        dim = p["dim"]
        dec = Decoders(np.ascontiguousarray(matrix), np.asarray(off, dtype=np.float64),
                       np.zeros(matrix.shape[1]))
        ens = _ensemble(p["enc"][:, :dim], p["enc"][:, dim], dec, p["lif"])
        out[p["t"]].append(BuiltPiece(ens, p["low"], p["high"], p["v0"]))
    return tuple(tuple(ps) for ps in out)


def _network(
    meta: dict[str, Any],
    sizes: tuple[int, ...],
    names: list[str],
    term_inputs: list[tuple[int, ...]],
    pops: list[dict[str, Any]],
    linear: np.ndarray,
    offset: np.ndarray,
    readout: Readout,
    q: tuple[LIFParams, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int],
) -> SpikingFunction:
    q_lif, q_scale, q_leak, q_v0, q_decode, q_decode_bias, n_q = q
    m = linear.shape[0]
    # factor the stacked P -> Q weights and gated offsets: W = K D^T, K (N_Q, r)
    blocks = [np.concatenate([p["w"], p["offset"][:, None]], axis=1) * q_scale[:, None]
              for p in pops]
    u, s, vt = np.linalg.svd(np.concatenate(blocks, axis=1), full_matrices=False)
    rank = int(np.count_nonzero(s > _RANK_TOL * s[0])) if s.size and s[0] > 0 else 1
    k_post, v = u[:, :rank] * s[:rank], vt[:rank].T
    width = rank + m  # sum space: factor space, then output space
    decoders: list[tuple[np.ndarray, np.ndarray]] = []
    at = 0
    for p in pops:
        block = v[at : at + p["n"] + 1]
        at += p["n"] + 1
        matrix = np.zeros((p["n"], width))
        matrix[:, :rank] = block[:-1]
        off = np.zeros(width)
        off[:rank] = block[-1]
        decoders.append((matrix, off))
    enc = np.zeros((n_q, width))
    enc[:, :rank] = k_post
    q_dec = np.zeros((n_q, width))
    q_dec[:, rank:] = q_decode.T
    q_off = np.zeros(width)
    q_off[rank:] = q_decode_bias
    output = _ensemble(enc, q_leak - q_lif.reset,
                       Decoders(q_dec, q_off, np.zeros(width)), q_lif)
    combine = np.zeros((m, width))
    combine[:, rank:] = np.eye(m)
    return SpikingFunction(
        input_sizes=sizes, term_names=tuple(names), term_inputs=tuple(term_inputs),
        pieces=_pieces(pops, len(names), decoders), combine=_frozen(combine),
        linear=_frozen(linear), offset=_frozen(offset), output=output, output_v0=q_v0,
        readout=readout, form="network", name=str(meta.get("name", "imported")),
    )
