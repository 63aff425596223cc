"""The engine's waves against a plain rule-by-rule propagation on random trees.

Random trees and chains of every built-in node type, variables of dimensions 1 to 8, observed
and missing data, point-mass sources. The reference applies each node's declared rule to the
messages it depends on, recursively along the tree, with no streams, scheduling or laziness: on
a tree the sum-product messages are exactly these. The engine must emit the same messages and
marginals (norm-wise relative agreement 1e-12, absolute floor 1e-12), after one wave and after
later waves that change some sources. Both sides run the same rules; each rule is tested against
closed forms and extended precision in test_rules.py, test_kalman.py and
test_smoother_precision.py.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from rxspike import (
    Addition,
    Data,
    Equality,
    Evidence,
    FactorGraph,
    Gaussian,
    GaussianNode,
    Linear,
    LinearGaussian,
    Prior,
)

_TOL = 1e-12


def _spd(rng: np.random.Generator, d: int, scale: float) -> np.ndarray:
    B = rng.standard_normal((d, d))
    return scale * (np.eye(d) + B @ B.T / d)


def _gaussian(rng: np.random.Generator, d: int) -> Gaussian:
    return Gaussian(rng.standard_normal(d), _spd(rng, d, rng.uniform(0.1, 3.0)))


class _Tree:
    """A random tree grown from a root variable with a prior (see the module docstring)."""

    def __init__(self, seed: int, size: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.graph = FactorGraph()
        self.sources: list[Any] = []
        self._count = 0
        self._budget = size
        root = self._edge(int(self.rng.integers(1, 9)))
        self._source(Prior(self._name("prior"), root, _gaussian(self.rng, root.dim)))
        self._consume(root)

    def _name(self, kind: str) -> str:
        self._count += 1
        return f"{kind}{self._count}"

    def _edge(self, dim: int):
        return self.graph.edge(self._name("e"), dim)

    def _source(self, node):
        self.graph.add(node)
        self.sources.append(node)

    def _consume(self, edge) -> None:
        """Attach a node at the head of ``edge`` and grow from its new edges."""
        rng, d = self.rng, edge.dim
        self._budget -= 1
        if self._budget <= 0:
            leaf = rng.integers(4)
            if leaf == 0:
                return  # an open end: the flat message
            if leaf == 1:
                self._source(Evidence(self._name("evidence"), edge, _gaussian(rng, d)))
                return
            k = int(rng.integers(1, 9))
            out = self._edge(k)
            self.graph.add(LinearGaussian(self._name("obs"), edge, out,
                                          rng.standard_normal((k, d)), _spd(rng, k, 0.5)))
            self._source(Data(self._name("data"), out))  # observed by the first wave
            return
        kind = rng.integers(5)
        if kind == 0:
            k = int(rng.integers(1, 9))
            out = self._edge(k)
            A = rng.standard_normal((k, d)) / np.sqrt(d)
            self.graph.add(LinearGaussian(self._name("lg"), edge, out, A, _spd(rng, k, 0.2),
                                          rng.standard_normal(k)))
            self._consume(out)
        elif kind == 1:
            out = self._edge(d)
            self.graph.add(GaussianNode(self._name("noise"), edge, out, _spd(rng, d, 0.3)))
            self._consume(out)
        elif kind == 2:
            out = self._edge(d)
            A = np.linalg.qr(rng.standard_normal((d, d)))[0] * rng.uniform(0.5, 2.0)
            self.graph.add(Linear(self._name("lin"), edge, out, A, rng.standard_normal(d)))
            self._consume(out)
        elif kind == 3:
            a, b = self._edge(d), self._edge(d)
            self.graph.add(Equality(self._name("eq"), [edge], [a, b]))
            self._consume(a)
            self._consume(b)
        else:
            side, out = self._edge(d), self._edge(d)
            known = rng.random() < 0.5  # a known input (a point mass) or an uncertain one
            message = Gaussian.point(rng.standard_normal(d)) if known else _gaussian(rng, d)
            self._source(Prior(self._name("input"), side, message))
            self.graph.add(Addition(self._name("add"), edge, side, out))
            self._consume(out)

    def _observation(self, k: int) -> np.ndarray | None:
        return None if self.rng.random() < 0.25 else self.rng.standard_normal(k)

    def observe(self) -> None:
        """The first observation of every data node (one batch wave; some are missing)."""
        with self.graph.batch():
            for node in self.sources:
                if isinstance(node, Data):
                    node.push(self._observation(node.interfaces["in"].edge.dim))

    def perturb(self) -> None:
        """New values for about half of the sources (one batch wave)."""
        with self.graph.batch():
            for node in self.sources:
                if self.rng.random() < 0.5:
                    continue
                dim = node.interfaces["out" if "out" in node.interfaces else "in"].edge.dim
                if isinstance(node, Data):
                    node.push(self._observation(dim))
                elif node.message is not None and node.message.is_point:
                    node.push(Gaussian.point(self.rng.standard_normal(dim)))
                else:
                    node.push(_gaussian(self.rng, dim))


def _reference(graph: FactorGraph) -> dict[tuple[str, str], Gaussian]:
    """Every message of the tree by its definition: ``(edge, "forward" | "backward")`` ->
    the rule of the sending interface applied to the messages it depends on."""
    memo: dict[int, Gaussian | None] = {}

    def inbound(iface) -> Gaussian | None:
        edge = iface.edge
        sender = edge.tail if iface is edge.head else edge.head
        if sender is None or sender.compute is None:
            return Gaussian.flat(edge.dim)
        return outbound(sender)

    def outbound(iface) -> Gaussian | None:
        key = id(iface)
        if key not in memo:
            inputs = [inbound(dep) for dep in iface.deps]
            ready = all(message is not None for message in inputs)
            memo[key] = iface.compute(*inputs) if ready else None
        return memo[key]

    messages = {}
    for edge in graph.edges.values():
        for iface, direction in ((edge.tail, "forward"), (edge.head, "backward")):
            if iface is not None and iface.compute is not None:
                message = outbound(iface)
                if message is not None:
                    messages[edge.name, direction] = message
            else:
                messages[edge.name, direction] = Gaussian.flat(edge.dim)
    return messages


def _close(a: Gaussian, b: Gaussian, what: str) -> None:
    """``a`` equals ``b`` in the form ``b`` was built in (the other form is derived by an
    inversion that multiplies rounding by the condition number: a first wave runs compiled,
    with the kernels' rounding, see test_compiled_waves.py)."""
    if b.is_flat:
        assert a.is_flat, what
        return
    if b.native_form == "moments":
        pairs = [(a.mean, b.mean), (a.cov, b.cov)]
    else:
        pairs = [(a.xi, b.xi), (a.precision, b.precision)]
    for x, y in pairs:
        err = np.linalg.norm(x - y)
        assert err <= _TOL * max(np.linalg.norm(y), 1.0), (what, err)


def _observe(graph: FactorGraph) -> dict[tuple[str, str], list[Gaussian]]:
    seen: dict[tuple[str, str], list[Gaussian]] = {}
    for edge in graph.edges.values():
        for direction in ("forward", "backward", "marginal"):
            stream = getattr(edge, direction)
            stream.subscribe(seen.setdefault((edge.name, direction), []).append)
    return seen


def _check(tree: _Tree, seen: dict[tuple[str, str], list[Gaussian]]) -> None:
    messages = _reference(tree.graph)
    for edge in tree.graph.edges.values():
        forward = messages[edge.name, "forward"]
        backward = messages[edge.name, "backward"]
        for direction, expected in (("forward", forward), ("backward", backward)):
            got = seen[edge.name, direction]
            assert got, (edge.name, direction)
            _close(got[-1], expected, f"{edge.name}.{direction}")
        _close(seen[edge.name, "marginal"][-1], forward * backward, f"{edge.name}.marginal")


@pytest.mark.parametrize("seed", range(24))
def test_waves_equal_the_rule_by_rule_messages_on_random_trees(seed):
    tree = _Tree(seed, size=6 + seed % 10)
    seen = _observe(tree.graph)
    tree.observe()
    _check(tree, seen)
    counts = {key: len(values) for key, values in seen.items()}
    for _ in range(3):
        tree.perturb()
        _check(tree, seen)
        # glitch-free: every stream emits at most once per wave
        for key, values in seen.items():
            assert len(values) <= counts[key] + 1, key
        counts = {key: len(values) for key, values in seen.items()}


@pytest.mark.parametrize("d", [1, 2, 3, 5, 8])
def test_a_long_chain_equals_the_rule_by_rule_messages(d):
    """A 60-slice chain (the smoother's shape) with missing data, in one wave."""
    rng = np.random.default_rng(d)
    g = FactorGraph()
    x = g.edge("x0", d)
    g.add(Prior("prior", x, _gaussian(rng, d)))
    A = np.linalg.qr(rng.standard_normal((d, d)))[0] * 0.95
    C = rng.standard_normal((max(1, d // 2), d))
    datas = []
    for t in range(1, 61):
        s, nxt, o = g.edge(f"s{t}", d), g.edge(f"x{t}", d), g.edge(f"o{t}", d)
        y = g.edge(f"y{t}", C.shape[0])
        g.add(LinearGaussian(f"transition{t}", x, s, A, _spd(rng, d, 0.05)))
        g.add(Equality(f"eq{t}", [s], [nxt, o]))
        g.add(LinearGaussian(f"obs{t}", o, y, C, _spd(rng, C.shape[0], 1.0)))
        datas.append(g.add(Data(f"data{t}", y)))
        x = nxt
    marginals: dict[str, list[Gaussian]] = {}
    for t in range(1, 61):
        g.edges[f"s{t}"].marginal.subscribe(marginals.setdefault(f"s{t}", []).append)
    with g.batch():
        for data in datas:
            data.push(None if rng.random() < 0.2 else rng.standard_normal(C.shape[0]))
    messages = _reference(g)
    for t in range(1, 61):
        expected = messages[f"s{t}", "forward"] * messages[f"s{t}", "backward"]
        _close(marginals[f"s{t}"][-1], expected, f"s{t}")
