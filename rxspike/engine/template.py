"""Slice templates: one time slice of a repeated model, built and validated once, stamped N times.

A chain of ``N`` time slices is the same few nodes and edges ``N`` times. Building each slice with
the node constructors and ``graph.add`` repeats, per slice, work whose outcome is already known:
parameter coercion and validation, interface and dependency declarations by name, edge-end
checks. A :class:`SliceTemplate` is one slice built that way on a scratch graph; each
:meth:`SliceTemplate.stamp` copies it into a real graph: new edges and nodes (named with a
suffix), the nodes sharing the template's validated parameters, wired exactly as ``graph.add``
wires them. A stamped node is an ordinary node of its class: it can be inspected, subscribed
to and traced like a hand-built one, and it behaves the same.
"""

from __future__ import annotations

import functools
import keyword
import types
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple, cast

import numpy as np

from rxspike.engine.edge import Edge
from rxspike.engine.graph import FactorGraph
from rxspike.engine.node import HEAD, TAIL, Interface, Node
from rxspike.engine.propagation import Propagator
from rxspike.engine.stream import Stream
from rxspike.errors import GraphError

__all__ = ["SliceTemplate"]

# attributes of a Node set by the engine; a copy gets its own
_ENGINE = frozenset({"name", "graph", "_interfaces", "_outbounds", "_depends"})
_WIRING = (Edge, Interface, Node, Stream, FactorGraph)


class SliceTemplate:
    """A slice (its nodes and the edges between them) that :meth:`stamp` copies into graphs.

    Args:
        scratch: A graph holding the slice alone, its nodes added with ``graph.add`` (so every
            parameter, dimension, edge end and dependency was checked once) and no wave run.
        inputs: The edges of ``scratch`` that a stamp replaces by edges of the target graph
            (typically the state edge coming from the previous slice). Every other edge of
            ``scratch`` is created anew by each stamp.

    Each node's state is copied shallowly: arrays the node validated (read-only) and every other
    immutable attribute are shared between all copies; ``dict``, ``list`` and ``set`` attributes
    and writable arrays are copied, methods bound to the node are rebound. A node whose state
    refers to edges, nodes or streams, or whose message rule is a closure over the node itself,
    cannot be copied: GraphError naming the node (write the rule as a method instead).
    """

    def __init__(self, scratch: FactorGraph, inputs: Sequence[Edge]) -> None:
        if scratch.disposed:
            raise GraphError("slice template: the scratch graph was disposed")
        for edge in inputs:
            if scratch.edges.get(edge.name) is not edge:
                raise GraphError(f"slice template: input edge {edge.name!r} is not in the graph")
        self.inputs = list(inputs)
        self.edges = [edge for edge in scratch.edges.values() if edge not in self.inputs]
        self.nodes = list(scratch.nodes.values())
        # position of each edge in a stamp's edge list: the inputs, then the new edges
        position = {id(edge): i for i, edge in enumerate([*self.inputs, *self.edges])}
        self._node_names = [node.name for node in self.nodes]
        self._edge_names = [edge.name for edge in self.edges]
        # the ends of the input edges the slice attaches to (each must be free at a stamp)
        self._input_ends: list[tuple[int, str, str]] = []
        for index, edge in enumerate(self.inputs):
            for iface in (edge.tail, edge.head):
                if iface is not None:
                    owner = iface.node
                    assert owner is not None  # an interface of the live scratch graph
                    self._input_ends.append((index, iface.end, owner.name))
        self._layout, self._env = _stamp_layout(
            [_plan(node, position) for node in self.nodes],
            [edge.dim for edge in [*self.inputs, *self.edges]],
            len(self.inputs),
            (self._node_names, self._edge_names, [end[:2] for end in self._input_ends]),
        )
        self._stampers: dict[bool, Callable[..., tuple[list[Edge], list[Node]]]] = {}

    def __repr__(self) -> str:
        return f"SliceTemplate({len(self.nodes)} nodes, {len(self.edges)} edges)"

    def stamp(
        self, graph: FactorGraph, suffix: str, inputs: Sequence[Edge]
    ) -> tuple[list[Edge], list[Node]]:
        """Copy the slice into ``graph``: edges and nodes named ``template name + suffix``.

        Args:
            graph: The target graph.
            suffix: Appended to every edge and node name (e.g. the slice index).
            inputs: Edges of ``graph`` standing for :attr:`inputs`, in that order (same
                dimensions, the ends the slice attaches to still free).

        Returns:
            The new edges (in the order of :attr:`edges`) and the new nodes (of :attr:`nodes`),
            attached as ``graph.add`` attaches them. GraphError for a name already used, an
            input of another graph, of another dimension or with the end already taken.
        """
        plain = graph._propagator.journal is None  # (a rollback graph journals its streams)
        stamper = self._stampers.get(plain)
        if stamper is None:
            code = _stamp_code(self._layout, plain)
            stamper = self._stampers[plain] = types.FunctionType(code, {**self._env, **_ENV})
        return stamper(graph, suffix, inputs, self._check)

    def _check(self, graph: FactorGraph, suffix: str, inputs: Sequence[Edge]) -> None:
        """Raise the GraphError of a stamp that the stamp code found invalid: its checks, in
        its order, with their messages."""
        graph._check_alive()
        if len(inputs) != len(self.inputs):
            raise GraphError(
                f"slice template: {len(self.inputs)} input edges needed, got {len(inputs)}"
            )
        for template_edge, edge in zip(self.inputs, inputs, strict=False):  # lengths checked
            if graph.edges.get(edge.name) is not edge:
                raise GraphError(f"slice template: edge {edge.name!r} belongs to another graph")
            if edge.dim != template_edge.dim:
                raise GraphError(
                    f"slice template: edge {edge.name!r} has dimension {edge.dim}, input "
                    f"{template_edge.name!r} needs {template_edge.dim}"
                )
        for index, end, name in self._input_ends:
            edge = inputs[index]
            attached = edge.tail if end == TAIL else edge.head
            if attached is not None:
                owner = attached.node
                assert owner is not None  # an interface of the live graph
                raise GraphError(
                    f"node {name + suffix!r}: the {end} of edge {edge.name!r} is already "
                    f"attached to node {owner.name!r}"
                )
        for name in self._node_names:
            if name + suffix in graph.nodes:
                raise GraphError(f"node name {name + suffix!r} already used in this graph")
        for name in self._edge_names:
            if name + suffix in graph.edges:
                raise GraphError(f"edge {name + suffix!r} already exists")


class _Plan(NamedTuple):
    """How to copy one node of a template (positions index a stamp's edge list)."""

    cls: type[Node]
    name: str
    state: dict[str, Any]  # the node's own attributes, shared by the copies
    fresh: list[tuple[str, Callable[[Any, Node], Any]]]
    depends: dict[str, tuple[str, ...] | None]
    interfaces: list[tuple[str, int, str]]  # (name, edge position, end)
    # (name, interface position, rule, whether the rule is a method to bind, the positions of
    # the interfaces it depends on)
    outbounds: list[tuple[str, int, Callable[..., Any], bool, tuple[int, ...]]]


def _plan(node: Node, position: dict[int, int]) -> _Plan:
    names = list(node._interfaces)
    outbounds = [
        (
            name,
            names.index(name),
            *_rule(node, name, task.compute),
            tuple([names.index(dep.name) for dep in task.deps]),
        )
        for name, task in node._outbounds.items()
    ]
    return _Plan(
        type(node),
        node.name,
        {key: value for key, value in vars(node).items() if key not in _ENGINE},
        _fresh_state(node),
        node._depends,
        [(iface.name, position[id(iface.edge)], iface.end) for iface in node._interfaces.values()],
        outbounds,
    )


def _stamp_layout(
    plans: list[_Plan],
    dims: list[int],
    n_inputs: int,
    names: tuple[list[str], list[str], list[tuple[int, str]]],
) -> tuple[tuple[Any, ...], dict[str, Any]]:
    """The layout of a template's stamp code (:func:`_stamp_code`: hashable, so that templates
    of one layout, a model built again, share the compiled code) and the values it refers to
    by name (``_c{j}``: the j-th node's class, ``_s{j}_{i}``: its i-th attribute, ``_f{j}_{i}``:
    that attribute's renewal, ``_r{j}_{k}``: its k-th rule, ``_d{j}``: its dependency names)."""
    env: dict[str, Any] = {}
    nodes = []
    for j, (cls, _, shared, fresh, depends, interface_plan, outbound_plan) in enumerate(plans):
        renew = dict(fresh)
        env[f"_c{j}"] = cls
        env[f"_d{j}"] = depends  # read only when a node is added: shared by the copies
        for i, (key, value) in enumerate(shared.items()):
            env[f"_s{j}_{i}"] = value  # validated parameters and immutable settings: shared
            if key in renew:  # a mutable attribute: renewed per copy
                env[f"_f{j}_{i}"] = renew[key]
        for k, (_, _, rule, _, _) in enumerate(outbound_plan):
            env[f"_r{j}_{k}"] = rule
        nodes.append(
            (
                tuple([(key, key in renew) for key in shared]),
                tuple(interface_plan),
                tuple([(name, i, bound, deps) for name, i, _, bound, deps in outbound_plan]),
            )
        )
    node_names, edge_names, input_ends = names
    checks = (tuple(node_names), tuple(edge_names), tuple(input_ends))
    return (tuple(dims), n_inputs, tuple(nodes), checks), env


@functools.lru_cache(maxsize=128)
def _stamp_code(layout: tuple[Any, ...], plain: bool) -> types.CodeType:
    """The code of ``stamp(graph, suffix, inputs, check)`` for a template ``layout``
    (:func:`_stamp_layout`): it tests what :meth:`SliceTemplate.stamp` requires (``check``
    raises the error when a test fails), makes the stamp's edges, their streams (``plain``: of
    class :class:`Stream`, else by ``propagator.stream``), the nodes and their interfaces, and
    attaches them as :meth:`FactorGraph._wire <rxspike.engine.graph.FactorGraph._wire>` does
    (through it when the graph has a tracer); returns ``(new edges, nodes)``.

    One statement per attribute, interface, dependency and wiring step, in the order the
    constructors and ``graph.add`` run them, so that no loop over the plan and no constructor
    call runs per copy (a stamp runs this for every slice of a chain). The defaults of the
    edges, streams and interfaces are those their constructors set (:func:`_prototypes`).
    """
    dims, n_inputs, nodes, (node_names, edge_names, input_ends) = layout
    edge_defaults, stream_defaults, iface_defaults, suffixes = _prototypes()
    # the tests of SliceTemplate._check, as one condition
    body = ["emap = graph.edges", "registry = graph.nodes"]
    body += [f"nn{j} = {_literal(name)} + suffix" for j, name in enumerate(node_names)]
    body += [f"en{k} = {_literal(name)} + suffix" for k, name in enumerate(edge_names)]
    tests = ["graph._disposed", f"len(inputs) != {n_inputs}"]
    for k in range(n_inputs):
        edge = f"inputs[{k}]"
        tests += [f"emap.get({edge}.name) is not {edge}", f"{edge}.dim != {dims[k]}"]
    tests += [f"inputs[{k}].{end} is not None" for k, end in input_ends]
    tests += [f"nn{j} in registry" for j in range(len(node_names))]
    tests += [f"en{k} in emap" for k in range(len(edge_names))]
    body += ["if (", *[f"    {test} or" for test in tests[:-1]], f"    {tests[-1]}", "):"]
    body += ["    check(graph, suffix, inputs)"]
    body += ["p = graph._propagator", "same = graph._same_method"]
    body += [f"e{k} = inputs[{k}]" for k in range(n_inputs)]
    for k in range(n_inputs, len(dims)):
        body += [f"n = en{k - n_inputs}", f"e{k} = _new(_Edge)"]
        body += [f"e{k}.name = n", f"e{k}.dim = {dims[k]}", f"e{k}._propagator = p"]
        body += [f"e{k}._same = same", *_set(f"e{k}", edge_defaults)]
        for attr, suffix in zip(("forward", "backward"), suffixes, strict=True):
            if plain:
                body += ["s = _new(_Stream)", f"s.name = n + {_literal(suffix)}", "s.owner = p"]
                body += [*_set("s", stream_defaults), f"e{k}.{attr} = s"]
            else:
                body.append(f"e{k}.{attr} = p.stream(n + {_literal(suffix)})")
        body.append(f"emap[n] = e{k}")
    new_edges = "".join(f"e{k}, " for k in range(n_inputs, len(dims)))
    body.append(f"edges = [{new_edges}]")
    for j, (attributes, interface_plan, outbound_plan) in enumerate(nodes):
        c = f"c{j}"
        body.append(f"{c} = _new(_c{j})")
        for i, (key, renewed) in enumerate(attributes):
            rhs = f"_f{j}_{i}(_s{j}_{i}, {c})" if renewed else f"_s{j}_{i}"
            if key.isidentifier() and not keyword.iskeyword(key):
                body.append(f"{c}.{key} = {rhs}")
            else:
                body.append(f"_setattr({c}, {_literal(key)}, {rhs})")
        body += [f"{c}.name = nn{j}", f"{c}.graph = None", f"{c}._depends = _d{j}"]
        rules = {index: (k, bound, deps) for k, (_, index, bound, deps) in enumerate(outbound_plan)}
        dependents: dict[int, list[int]] = {index: [] for index in range(len(interface_plan))}
        for _, index, _, deps in outbound_plan:
            for dep in deps:
                dependents[dep].append(index)
        for m, (name, edge, end) in enumerate(interface_plan):
            v = f"i{j}_{m}"
            source, stream = ("forward", "backward") if end == HEAD else ("backward", "forward")
            body += [f"{v} = _new(_Interface)", f"{v}.node = {c}", f"{v}.name = {_literal(name)}"]
            body += [f"{v}.edge = e{edge}", f"{v}.end = {_literal(end)}", f"{v}.dim = {dims[edge]}"]
            body += [f"{v}.source = e{edge}.{source}", f"{v}.stream = s = e{edge}.{stream}"]
            body.append(f"{v}.label = s.name")
            # (what the wiring below, or graph._wire, sets anyway is left to it)
            rule = rules.get(m)
            skip = {"schedule"}
            if rule is not None:
                skip |= {"compute", "deps", "same", "propagator"}
            body += _set(v, [(key, value) for key, value in iface_defaults if key not in skip])
        for m in range(len(interface_plan)):
            readers = "".join(f"i{j}_{n}, " for n in dependents[m])
            body.append(f"i{j}_{m}.dependents = [{readers}]")
        for m, (k, bound, deps) in rules.items():
            rule_text = f"_method(_r{j}_{k}, {c})" if bound else f"_r{j}_{k}"  # bound to the copy
            body.append(f"i{j}_{m}.compute = {rule_text}")
            body.append(f"i{j}_{m}.deps = ({''.join(f'i{j}_{dep}, ' for dep in deps)})")
        entries = [f"{_literal(name)}: i{j}_{m}" for m, (name, _, _) in enumerate(interface_plan)]
        body.append(f"{c}._interfaces = {{{', '.join(entries)}}}")
        entries = [f"{_literal(name)}: i{j}_{index}" for name, index, _, _ in outbound_plan]
        body.append(f"{c}._outbounds = {{{', '.join(entries)}}}")
    body.append(f"nodes = [{''.join(f'c{j}, ' for j in range(len(nodes)))}]")
    body += ["graph._edges_added(edges)", "if graph._tracer is not None:"]
    body += ["    graph._wire(nodes)", "    return edges, nodes"]
    # FactorGraph._wire, unrolled (the tracer is None)
    body += [f"graph._version += {len(nodes)}", "p.structure_changed = True"]
    body += ["schedule = graph._schedule", "tasks = graph._tasks"]
    body += ["p._batch_depth += 1", "try:"]
    wire = []
    for j, (_, interface_plan, outbound_plan) in enumerate(nodes):
        wire += [f"c{j}.graph = graph", f"registry[nn{j}] = c{j}"]
        for _, index, _, _ in outbound_plan:
            t = f"i{j}_{index}"
            wire += [f"{t}.same = same", f"{t}.propagator = p", f"s = {t}.stream"]
            wire += [f"s.producer = {t}", f"s.activate = {t}"]
        wire.append(f"tasks += ({''.join(f'i{j}_{index}, ' for _, index, _, _ in outbound_plan)})")
        read = {dep for _, _, _, deps in outbound_plan for dep in deps}
        for m, (_, edge, end) in enumerate(interface_plan):
            v = f"i{j}_{m}"
            wire += [f"{v}.schedule = schedule", f"e{edge}.{end} = {v}"]
            if m not in read:
                continue
            source = f"e{edge}.{'forward' if end == HEAD else 'backward'}"
            if edge < n_inputs:  # may replay a message (Stream._attach_engine)
                wire.append(f"{source}._attach_engine({v}, p.skipped)")
            else:  # a new stream (no message, not stale unless a replay skipped one)
                wire += ["if p.skipped:", f"    {source}._attach_engine({v}, True)", "else:"]
                wire += [f"    {source}.observers.append({v})", "    p.observed += 1"]
        wire += [f"schedule(i{j}_{index})" for _, index, _, deps in outbound_plan if not deps]
    body += [f"    {line}" for line in wire or ["pass"]]
    body += ["finally:", "    p._batch_depth -= 1", "return edges, nodes"]
    source = "def stamp(graph, suffix, inputs, check):\n"
    source += "".join(f"    {line}\n" for line in body)
    namespace: dict[str, Any] = {}
    exec(compile(source, "<slice template stamp>", "exec"), namespace)
    code: types.CodeType = namespace["stamp"].__code__
    return code


_Defaults = list[tuple[str, str]]  # (attribute, the source text of its value)


def _set(target: str, defaults: _Defaults) -> list[str]:
    return [f"{target}.{key} = {value}" for key, value in defaults]


@functools.cache
def _literal(text: str) -> str:
    """``text`` as a Python string literal in generated code (``str``'s own repr: a subclass
    of ``str`` cannot change what is generated)."""
    return str.__repr__(text)


def _prototypes() -> tuple[_Defaults, _Defaults, _Defaults, tuple[str, str]]:
    """The attributes that the constructors of :class:`Edge`, :class:`Stream` and
    :class:`Interface` set to a constant (as source text, or the name of a shared value in
    :data:`_ENV`), read off one object of each, and the suffixes of an edge's stream names:
    the stamp code sets the same."""
    propagator = Propagator(1, _nothing)
    edge = Edge("e", 1, propagator, _nothing)
    iface = Interface(cast(Node, None), "i", edge, HEAD)
    given = {"name", "dim", "forward", "backward", "_propagator", "_same"}
    edge_defaults = _constants(edge, given)
    stream_defaults = _constants(edge.forward, {"name", "owner"})
    given = {"node", "name", "edge", "end", "source", "stream", "dim", "label", "dependents"}
    iface_defaults = _constants(iface, given)
    suffixes = (edge.forward.name[len("e") :], edge.backward.name[len("e") :])
    return edge_defaults, stream_defaults, iface_defaults, suffixes


def _constants(obj: Any, given: set[str]) -> _Defaults:
    """The slots of ``obj`` not in ``given``, each with the source text that makes its value
    (a literal, a new empty container, or the name of the value shared through _ENV)."""
    out = []
    for cls in type(obj).__mro__:
        slots = cls.__dict__.get("__slots__", ())
        for key in (slots,) if isinstance(slots, str) else slots:
            if key in given:
                continue
            value = getattr(obj, key)
            if value is None or type(value) in (bool, int, str):
                out.append((key, repr(value)))
            elif type(value) in (list, tuple, dict, set) and not value:
                out.append((key, "set()" if type(value) is set else repr(value)))
            else:  # a shared callable (e.g. Interface's placeholders)
                if isinstance(value, (list, dict, set, np.ndarray)):  # never shared
                    raise TypeError(f"{type(obj).__name__}.{key}: a mutable default")
                name = f"_v{len(_ENV)}"
                _ENV[name] = value
                out.append((key, name))
    return out


def _nothing(*_: Any) -> None:
    pass


_ENV: dict[str, Any] = {
    "_new": object.__new__,
    "_Edge": Edge,
    "_Stream": Stream,
    "_Interface": Interface,
    "_method": types.MethodType,
    "_setattr": setattr,
}


def _fresh_state(node: Node) -> list[tuple[str, Callable[[Any, Node], Any]]]:
    """How each mutable attribute of ``node`` is renewed for a copy (GraphError if one refers
    to the graph's wiring)."""
    fresh: list[tuple[str, Callable[[Any, Node], Any]]] = []
    for key, value in vars(node).items():
        if key in _ENGINE:
            continue
        items = value.values() if isinstance(value, dict) else value
        if isinstance(value, _WIRING) or (
            isinstance(value, (dict, list, set, tuple))
            and any(isinstance(item, _WIRING) for item in items)
        ):
            raise GraphError(
                f"node {node.name!r}: attribute {key!r} refers to the graph's edges, nodes or "
                "streams; the node cannot be copied from a slice template"
            )
        if isinstance(value, types.MethodType) and value.__self__ is node:
            fresh.append((key, _rebind))
        elif type(value) in (dict, list, set):
            fresh.append((key, _shallow))
        elif isinstance(value, np.ndarray) and value.flags.writeable:
            fresh.append((key, _array))
    return fresh


def _rule(
    node: Node, name: str, compute: Callable[..., Any] | None
) -> tuple[Callable[..., Any], bool]:
    """The rule of outbound ``name`` for the copies of ``node``: a method of the node (its
    function, bound to each copy) or a callable shared by all copies."""
    assert compute is not None  # an outbound task has its rule
    if isinstance(compute, types.MethodType) and compute.__self__ is node:
        return compute.__func__, True
    cells = getattr(compute, "__closure__", None) or ()
    if any(_cell(cell) is node for cell in cells):
        raise GraphError(
            f"node {node.name!r}: the rule of outbound {name!r} is a closure over the node; "
            "the node cannot be copied from a slice template (make the rule a method)"
        )
    return compute, False


def _cell(cell: Any) -> Any:
    try:
        return cell.cell_contents
    except ValueError:  # an empty cell
        return None


def _rebind(value: types.MethodType, clone: Node) -> types.MethodType:
    return types.MethodType(value.__func__, clone)


def _shallow(value: Any, _clone: Node) -> Any:
    return value.copy()


def _array(value: np.ndarray, _clone: Node) -> np.ndarray:
    copy: np.ndarray = value.copy()
    return copy
