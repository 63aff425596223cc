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
from typing import Any, NamedTuple

import numpy as np

from rxspike.engine.edge import Edge
from rxspike.engine.graph import FactorGraph
from rxspike.engine.node import TAIL, Interface, Node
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
        self._copiers = [_copier(_plan(node, position)) for node in self.nodes]
        self._node_names = [node.name for node in self.nodes]
        self._edge_names = [edge.name for edge in self.edges]
        self._edge_dims = [edge.dim for edge in self.edges]
        # the ends of the input edges the slice attaches to (each must be free at a stamp)
        self._input_ends: list[tuple[int, str, str]] = []
        for index, edge in enumerate(self.inputs):
            for iface in (edge.tail, edge.head):
                if iface is not None:
                    owner = iface.node
                    assert owner is not None  # an interface of the live scratch graph
                    self._input_ends.append((index, iface.end, owner.name))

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
        names = [name + suffix for name in self._node_names]
        taken = graph.nodes
        for name in names:
            if name in taken:
                raise GraphError(f"node name {name!r} already used in this graph")
        edges = graph._edges([name + suffix for name in self._edge_names], self._edge_dims)
        slots = [*inputs, *edges]
        nodes = [copy(name, slots) for copy, name in zip(self._copiers, names, strict=False)]
        graph._wire(nodes)
        return edges, nodes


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


def _copier(plan: _Plan) -> Callable[[str, list[Edge]], Node]:
    """The function ``copy(name, slots)`` that copies the plan's node (named ``name``, on the
    stamp's edges ``slots``), not attached yet: the code of :func:`_copy_code` for the plan's
    layout, run on the plan's values."""
    cls, _, shared, fresh, depends, interface_plan, outbound_plan = plan
    renew = dict(fresh)
    env: dict[str, Any] = {
        "_new": object.__new__,
        "_cls": cls,
        "_Interface": Interface,
        "_method": types.MethodType,
        "_depends": depends,  # read only when a node is added: shared by the copies
        "_setattr": setattr,
    }
    for i, (key, value) in enumerate(shared.items()):
        env[f"_s{i}"] = value  # validated parameters and immutable settings: shared
        if key in renew:  # a mutable attribute: renewed per copy
            env[f"_f{i}"] = renew[key]
    for k, (_, _, rule, _, _) in enumerate(outbound_plan):
        env[f"_r{k}"] = rule
    layout = (
        tuple([(key, key in renew) for key in shared]),
        tuple(interface_plan),
        tuple([(name, index, bound, deps) for name, index, _, bound, deps in outbound_plan]),
    )
    copy: Callable[[str, list[Edge]], Node] = types.FunctionType(_copy_code(layout), env)
    return copy


@functools.lru_cache(maxsize=256)
def _copy_code(layout: tuple[tuple[Any, ...], ...]) -> types.CodeType:
    """The code of ``copy(name, slots)`` for a node layout ``(attributes, interfaces,
    outbounds)``: ``((key, renewed), ...)``, the plan's interfaces and ``((name, interface
    position, bound, dependency positions), ...)``.

    One statement per attribute, interface and dependency, in the order a constructor and
    ``graph.add`` set them (so no loop over the plan runs per copy, and no instance dict is
    materialised): a stamp runs it for every node of every slice. It refers to the values by
    name (``_s{i}``: the i-th attribute, ``_f{i}``: its renewal, ``_r{k}``: the k-th rule), so
    the templates of one layout (a model built again) share the compiled code.
    """
    attributes, interface_plan, outbound_plan = layout
    body = ["c = _new(_cls)"]
    for i, (key, renewed) in enumerate(attributes):
        rhs = f"_f{i}(_s{i}, c)" if renewed else f"_s{i}"
        if key.isidentifier() and not keyword.iskeyword(key):
            body.append(f"c.{key} = {rhs}")
        else:
            body.append(f"_setattr(c, {key!r}, {rhs})")
    body += ["c.name = name", "c.graph = None", "c._depends = _depends"]
    for j, (iface, edge, end) in enumerate(interface_plan):
        body.append(f"i{j} = _Interface(c, {iface!r}, slots[{edge}], {end!r})")
    entries = [f"{iface!r}: i{j}" for j, (iface, _, _) in enumerate(interface_plan)]
    body.append(f"c._interfaces = {{{', '.join(entries)}}}")
    entries = [f"{name!r}: i{index}" for name, index, _, _ in outbound_plan]
    body.append(f"c._outbounds = {{{', '.join(entries)}}}")
    for k, (_, index, bound, deps) in enumerate(outbound_plan):
        rule_text = f"_method(_r{k}, c)" if bound else f"_r{k}"  # a method: bound to the copy
        body.append(f"i{index}.compute = {rule_text}")
        if deps:  # Interface.depend_on
            body.append(f"i{index}.deps = ({''.join(f'i{dep}, ' for dep in deps)})")
            body += [f"i{dep}.dependents.append(i{index})" for dep in deps]
    body.append("return c")
    source = "def copy(name, slots):\n" + "".join(f"    {line}\n" for line in body)
    namespace: dict[str, Any] = {}
    exec(compile(source, "<slice template copy>", "exec"), namespace)
    code: types.CodeType = namespace["copy"].__code__
    return code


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
