"""Compiled waves: the wave of a graph of built-in linear nodes as one numba call.

When a drain starts, the planner computes, without running it, which tasks the wave would run
and in which order (:func:`schedule`: the propagator's own rules on the presence of messages,
not their values). If every one of them is a rule of a built-in linear node (``Prior``,
``Evidence``, ``Data``, ``LinearGaussian``, ``GaussianNode``, ``Linear``, ``Equality``,
``Addition``) or an edge marginal, the schedule becomes a :class:`Program`: a flat list of
kernel instructions (:mod:`rxspike._kernels`) over one arena of message slots, with the
node parameters in a parameter array. The program is kept for the later waves that the same
sources start, while it stays their wave:

- the graph's structure and the observers of its streams are unchanged (the propagator counts
  both: ``shape`` and ``observed``), and no task waited for a message that had not arrived;
- the graph has no tracer and no loop, its error policy is ``"terminate"`` (a ``"rollback"``
  graph has no planner), and it suppresses no emission (a graph that does is compiled only for
  a wave whose every stream is new, such as the smoother's single wave).

A compiled wave loads the messages it reads (the sources' messages, and the inbound messages
of tasks computed outside the wave) into a new arena, runs the program, and only when every
instruction succeeded emits: the arena becomes read-only and the messages are views of it; each
stream gets its value, each node interface its inbound message, and then the streams' other
observers (users, the free energy's watches) are notified in the wave's order; the streams the
interpreted wave would skip are marked stale. A free energy whose sum is its chains' terms (a
filter slice's) is computed by the program (one ``OP_PREDICTIVE`` instruction per chain),
its watches are not notified, and the planner emits it after the notifications, unless the
interpreted one must decide (a chain's test failed, its breakdown is observed, an error waits,
or a callback changed the graph or pushed), which the planner then schedules; any other free
energy is scheduled by its watches and runs interpreted after the wave. An instruction that
meets a case its kernel does not handle defers: nothing outside the arena has changed, and the
wave runs interpreted, so rule errors (naming node and edge) stay the interpreted path's.

:data:`ENABLED` turns compiled waves off; ``graph._propagator.planner = None`` does it for one
graph (the tests compare both paths so).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rxspike import _kernels as K
from rxspike.gaussian.slots import _load, _unread_view, _view

__all__ = ["ENABLED", "Planner", "Program"]

ENABLED = K.ENABLED
"""``ENABLED[0]``: whether graphs compile their waves (numba is needed); the same switch as
:data:`rxspike._kernels.ENABLED`, which also turns the interpreted rules' kernels off."""

_REJECTED = object()
_SOURCE, _IFACE, _STREAM = 0, 1, 2


class _Reject(Exception):
    """The trace holds a task that no kernel runs."""


class Program:
    """One compiled wave: instructions, parameters, the arena's size, what to load and emit,
    made from ``trace`` (the tasks of the wave in order) and the graph's free energy (or
    None); its attribute ``energy`` is ``(free energy, layout, cells)`` when the program
    computes that free energy (:meth:`_energy`), else None."""

    def __init__(self, trace: list[Any], energy: Any) -> None:
        from rxspike.engine.edge import _Marginal
        from rxspike.engine.node import Interface

        self._size = 0
        self._sizes: dict[int, int] = {}  # K.slot_size by dimension
        self._slots: dict[Any, int] = {}  # the slot of each stream (by identity)
        self._params: list[np.ndarray] = []
        self._nparams = 0
        self._shared: dict[tuple[int, ...], int] = {}  # the parameters of template copies
        self._keep: list[Any] = []
        # (node kind, rule, parameter ids...) -> (opcode, parameter offset, flags, scratch
        # dimension): the instruction of every node sharing those parameters (a template's)
        self._recipes: dict[tuple[Any, ...], tuple[int, int, int, int]] = {}
        ops: list[int] = []  # the instructions, 8 ints each, flat
        self.failure: Exception | None = None
        self.energy_total: float | None = None  # the last run's free energy, if finite
        self.skipped: list[Any] = []
        # (owner, base, d, _SOURCE | _IFACE | _STREAM, stream)
        self.loads: list[tuple[Any, int, int, int, Any]] = []
        # (stream, base, d, source node), split by observers into ``emits`` once compiled
        self._emitted: list[tuple[Any, int, int, Any]] = []
        task_ = self._task
        slots, sizes, recipes, emitted = self._slots, self._sizes, self._recipes, self._emitted
        kinds = _KINDS or _kinds()
        product = _MODULES[2].outbound  # the Equality node's rule
        for task in trace:
            kind = type(task)
            if kind is Interface:
                # the common instruction inline (one call less per task): a product of two
                # computed messages (Equality) or a one-input kernel rule whose recipe is
                # known (a template's copies); everything else (and every check that fails)
                # is left to _task, before anything is changed
                deps = task.deps
                node = task.node
                stream = task.stream
                n_in = len(deps)
                if (
                    not 0 < n_in < 3
                    or node is None
                    or task.tracer is not None
                    or task.failure is not None
                    or stream.is_stopped
                    or stream in slots
                ):
                    task_(task, ops)
                    continue
                a = slots.get(deps[0].source)
                nk = kinds.get(type(node))
                if n_in == 2:
                    b = slots.get(deps[1].source)
                    if a is None or b is None or nk != _EQUALITY or task.compute is not product:
                        task_(task, ops)
                        continue
                    d = task.dim
                    out = self._size
                    self._size = out + (sizes.get(d) or self._slot_size(d))
                    slots[stream] = out
                    emitted.append((stream, out, d, None))
                    ops += (K.OP_PRODUCT, out, a, b, d, d, 0, 0)
                    continue
                recipe = None
                if nk == _LINEAR_GAUSSIAN:
                    key = (nk, task.name == "out", id(node.A), id(node.b), id(node.Q))
                    recipe = recipes.get(key)
                elif nk == _GAUSSIAN:
                    recipe = recipes.get((nk, id(node.cov)))
                elif nk == _LINEAR:
                    recipe = recipes.get((nk, task.name == "out", id(node.A), id(node.b)))
                if recipe is None or a is None:
                    task_(task, ops)
                    continue
                op, p, flags, scratch = recipe
                d = task.dim
                out = self._size
                top = self._size = out + (sizes.get(d) or self._slot_size(d))
                slots[stream] = out
                emitted.append((stream, out, d, None))
                if scratch:
                    self._size = top + (sizes.get(scratch) or self._slot_size(scratch))
                    ops += (op, out, a, top, deps[0].dim, d, p, flags)
                else:
                    ops += (op, out, a, 0, deps[0].dim, d, p, flags)
            elif kind is _Marginal:
                edge = task.edge
                stream = task.stream
                if task.tracer is not None or task.failure is not None or not stream.observers:
                    raise _Reject
                d = edge.dim
                a = self._input(edge.forward, d)
                b = self._input(edge.backward, d)
                out = self._output(stream, d)
                ops += (K.OP_PRODUCT, out, a, b, d, d, 0, 0)
            else:
                raise _Reject
        self.energy = self._energy(energy, ops)
        self.program = np.array(ops, dtype=np.int64).reshape(-1, 8)
        self.size = self._size
        self._count = 0
        self.emits = self._observers()
        self.params = (
            np.concatenate([p.ravel() for p in self._params]) if self._params else np.zeros(1)
        )
        self.params.setflags(write=False)  # (as the nodes' own, one compiled kernel for both)
        del self._size, self._slots, self._params, self._nparams, self._shared, self._keep
        del self._emitted, self._recipes, self._sizes

    # ------------------------------------------------------------------ compilation
    def _alloc(self, d: int) -> int:
        base = self._size
        self._size = base + (self._sizes.get(d) or self._slot_size(d))
        return base

    def _slot_size(self, d: int) -> int:
        size = self._sizes[d] = K.slot_size(d)
        return size

    def _output(self, stream: Any, d: int) -> int:
        if stream in self._slots:
            raise _Reject  # computed twice in one wave (a loop)
        base = self._slots[stream] = self._alloc(d)
        self._emitted.append((stream, base, d, None))
        return base

    def _input(self, stream: Any, d: int) -> int:
        base = self._slots.get(stream)
        if base is None:  # computed outside this wave: its current message is loaded
            base = self._slots[stream] = self._alloc(d)
            self.loads.append((stream, base, d, _STREAM, stream))
        return base

    def _param(self, *arrays: np.ndarray | None) -> int:
        """The offset of ``arrays`` (None: absent) in the parameter array; the same arrays
        (those of several nodes, a slice template's) are stored once."""
        key = tuple([id(arr) for arr in arrays])
        offset = self._shared.get(key)
        if offset is not None:
            return offset
        offset = self._shared[key] = self._nparams
        self._keep.append(arrays)  # (the ids stay theirs while the program is built)
        for arr in arrays:
            if arr is not None:
                flat = np.ascontiguousarray(arr, dtype=np.float64).ravel()
                self._params.append(flat)
                self._nparams += flat.size
        return offset

    def _task(self, task: Any, ops: list[int]) -> None:
        node = task.node
        stream = task.stream
        if node is None or task.tracer is not None or task.failure is not None:
            raise _Reject
        if stream.is_stopped:
            raise _Reject
        kind = (_KINDS or _kinds()).get(type(node))
        d_out = task.dim
        deps = task.deps
        slots = self._slots
        if not deps:
            if kind != _SOURCE_NODE or stream in slots:
                raise _Reject
            base = slots[stream] = self._alloc(d_out)
            self.loads.append((node, base, d_out, _SOURCE, stream))
            self._emitted.append((stream, base, d_out, node))
            return
        ins = []
        for dep in deps:
            source = dep.source
            slot = slots.get(source)
            if slot is None:  # computed outside this wave: its current message is loaded
                slot = slots[source] = self._alloc(dep.dim)
                self.loads.append((dep, slot, dep.dim, _IFACE, source))
            ins.append(slot)
        if stream in slots:
            raise _Reject  # computed twice in one wave (a loop)
        if kind == _LINEAR_GAUSSIAN:
            key: tuple[Any, ...] = (kind, task.name == "out", id(node.A), id(node.b), id(node.Q))
        elif kind == _EQUALITY:
            if task.compute is not _MODULES[2].outbound:
                raise _Reject
            if len(ins) == 1:  # the other message itself
                slots[stream] = ins[0]
                self._emitted.append((stream, ins[0], d_out, None))
                return
            acc = ins[0]
            for i, other in enumerate(ins[1:]):
                last = i == len(ins) - 2
                target = self._output(stream, d_out) if last else self._alloc(d_out)
                ops += (K.OP_PRODUCT, target, acc, other, d_out, d_out, 0, 0)
                acc = target
            return
        elif kind == _LINEAR:
            key = (kind, task.name == "out", id(node.A), id(node.b))
        elif kind == _GAUSSIAN:
            key = (kind, id(node.cov))
        elif kind == _ADDITION:
            key = (kind, task.compute)
        else:
            raise _Reject
        recipe = self._recipes.get(key)
        if recipe is None:
            recipe = self._recipes[key] = self._recipe(node, task, key)
        op, p, flags, scratch = recipe
        # the output slot, then the scratch one (self._alloc inline: once per task)
        sizes = self._sizes
        out = self._size
        top = self._size = out + (sizes.get(d_out) or self._slot_size(d_out))
        slots[stream] = out
        self._emitted.append((stream, out, d_out, None))
        if op == K.OP_ADD:
            ops += (op, out, ins[0], ins[1], d_out, d_out, 0, flags)
        elif scratch:
            self._size = top + (sizes.get(scratch) or self._slot_size(scratch))
            ops += (op, out, ins[0], top, deps[0].dim, d_out, p, flags)
        else:
            ops += (op, out, ins[0], 0, deps[0].dim, d_out, p, flags)

    def _recipe(self, node: Any, task: Any, key: tuple[Any, ...]) -> tuple[int, int, int, int]:
        """``(opcode, parameter offset, flags, scratch slot dimension or 0)`` of ``task``'s
        instruction (``key``: its node kind and what the instruction depends on); _Reject for
        a rule no kernel runs."""
        addition = _MODULES[1]
        kind = key[0]
        # the parameters each node packed for the same kernels' interpreted calls
        if kind == _LINEAR_GAUSSIAN:
            params, flags = node._kernel.forward if key[1] else node._kernel.backward  # "out"?
            scratch = 0 if key[1] else task.deps[0].dim
            return K.OP_LG_BWD if scratch else K.OP_LINEAR_FWD, self._param(params), flags, scratch
        if kind == _LINEAR:
            params, flags = node._kernel
            op = K.OP_LINEAR_FWD if key[1] else K.OP_LINEAR_BWD
            return op, self._param(params), flags, 0
        if kind == _GAUSSIAN:
            return K.OP_CONVOLVE, self._param(node._kernel), 0, 0
        compute = task.compute  # Addition
        if compute is addition.out:
            return K.OP_ADD, 0, 0, 0
        if compute in (addition.in1, addition.in2):
            return K.OP_ADD, 0, K.NEGATE, 0
        raise _Reject

    # ------------------------------------------------------------------ running
    def _observers(self) -> list[tuple[Any, int, int, int, tuple[Any, ...], tuple[Any, ...], bool]]:
        """``(stream, base, d, index, interfaces, others, reads)`` of each emitted stream:
        ``index`` of its message among the wave's messages (the loaded ones first, in load
        order, then one per other slot it emits), and its observers split (fixed while the
        program is valid): node interfaces get the message as their inbound one, marginals
        are in the program, the others are notified; ``reads``: one of the others reads the
        message at once (``DirectObserver._reads``: a task's watch only schedules its task,
        a :class:`~rxspike.engine.latest.Latest` keeps it)."""
        from rxspike.engine.edge import _Marginal
        from rxspike.engine.free_energy import _EnergyWatch
        from rxspike.engine.node import Interface

        index = {base: i for i, (_, base, _, _, _) in enumerate(self.loads)}
        emits: list[tuple[Any, int, int, int, tuple[Any, ...], tuple[Any, ...], bool]] = []
        append, setdefault = emits.append, index.setdefault
        for stream, base, d, _ in self._emitted:
            i = setdefault(base, len(index))
            observers = stream.observers
            if len(observers) == 1 and type(observers[0]) is Interface:  # most streams
                append((stream, base, d, i, (observers[0],), (), False))
                continue
            ifaces, others = [], []
            for observer in observers:
                kind = type(observer)
                if kind is Interface:
                    ifaces.append(observer)
                elif kind is not _Marginal:
                    others.append(observer)
            if self.energy is not None:  # its watches are left out: the program runs it
                others = [observer for observer in others if type(observer) is not _EnergyWatch]
            reads = any(getattr(type(observer), "_reads", True) for observer in others)
            append((stream, base, d, i, tuple(ifaces), tuple(others), reads))
        self._count = len(index)
        return emits

    def _energy(self, energy: Any, ops: list[int]) -> tuple[Any, Any, list[int]] | None:
        """``(energy, layout, cells)`` when the graph's free energy ``energy`` watches the
        streams, its sum is its chains' terms and each chain's three messages are in the arena:
        one instruction per chain (``K.OP_PREDICTIVE``) writes its term into a cell of the
        arena, ``cells``. None where the free energy runs interpreted."""
        if energy is None or not energy.watched:
            return None
        layout = energy._layout()
        if layout.rest is not None or not layout.chains:
            return None
        dims = {id(load[4]): load[2] for load in self.loads}
        dims.update((id(stream), d) for stream, _, d, _ in self._emitted)
        chains = []
        slots = self._slots
        for chain in layout.chains:
            into, density, point = (slots.get(s) for s in (chain.into, chain.sent, chain.point))
            if into is None or density is None or point is None:
                return None
            chains.append((into, density, point, chain))
        cells = []
        for into, density, point, chain in chains:
            cell = self._size
            self._size += 1
            cells.append(cell)
            n, k = dims[id(chain.sent)], dims[id(chain.point)]
            ops += (K.OP_PREDICTIVE, cell, into, density, n, k, self._param(chain.constants), point)
        return energy, layout, cells

    def run(self) -> bool:
        """Load, run and (on success) emit; False, with nothing changed, if a kernel deferred
        or an input is missing."""
        arena = np.empty(self.size)  # a new one per wave: the messages are views of it
        made: list[Any] = [None] * self._count
        i = 0
        for owner, base, d, where, stream in self.loads:
            if where == _SOURCE:
                g = owner._message
                if g is stream.value:  # sent again: the interpreted wave sends nothing on
                    return False
            elif where == _IFACE:
                g = owner.message
            else:
                g = owner.value
            if g is None or g._d != d:
                return False
            _load(arena, base, g)
            made[i] = g
            i += 1
        if self.program.shape[0] and K.run(self.program, arena, self.params):
            return False
        arena.setflags(write=False)
        if self.energy is not None:
            total = 0.0
            for cell in self.energy[2]:
                total += arena[cell]
            self.energy_total = total if math.isfinite(total) else None  # (NaN, -inf: a test)
        notify: list[tuple[Any, Any]] = []
        for stream, base, d, i, ifaces, others, reads in self.emits:
            g = made[i]
            if g is None:  # (a message no observer reads at once is decoded when read)
                g = made[i] = _view(arena, base, d) if reads else _unread_view(arena, base, d)
            stream.value = g
            for iface in ifaces:
                if not iface.is_stopped:
                    iface.message = g
            for observer in others:
                notify.append((observer, g))
        failure: Exception | None = None
        for observer, g in notify:
            try:
                observer.on_next(g)
            except Exception as exc:  # a subscriber's callback: the wave completes first
                failure = failure or exc
        self.failure = failure
        return True


_MODULES: list[Any] = []
# the node classes whose rules kernels run, by kind (filled on first use, see _kinds)
_SOURCE_NODE, _LINEAR_GAUSSIAN, _LINEAR, _GAUSSIAN, _EQUALITY, _ADDITION = range(6)
_KINDS: dict[type, int] = {}


def _modules() -> list[Any]:
    """The node and rule modules (imported on first use: they import the engine)."""
    if not _MODULES:
        from rxspike.engine import nodes
        from rxspike.rules import addition, equality

        _MODULES.extend([nodes, addition, equality])
    return _MODULES


def _kinds() -> dict[type, int]:
    """The kind of each node class that kernels run (:data:`_KINDS`)."""
    if not _KINDS:
        N = _modules()[0]
        _KINDS.update({N.Prior: _SOURCE_NODE, N.Evidence: _SOURCE_NODE, N.Data: _SOURCE_NODE})
        _KINDS.update({N.LinearGaussian: _LINEAR_GAUSSIAN, N.Linear: _LINEAR})
        _KINDS.update({N.GaussianNode: _GAUSSIAN, N.Equality: _EQUALITY, N.Addition: _ADDITION})
    return _KINDS


class Planner:
    """The compiled waves of one propagator, keyed by the tasks pending when a wave starts."""

    __slots__ = ("graph", "key", "programs")

    def __init__(self, graph: Any) -> None:
        self.graph = graph  # (the graph drops its planner on disposal: no cycle is left)
        self.key: tuple[int, int] | None = None
        self.programs: dict[tuple[Any, ...], Any] = {}

    def wave(self, propagator: Any) -> bool:
        """Run the pending wave compiled (True) or leave it to the interpreted loop (False)."""
        graph = self.graph
        if not ENABLED[0] or propagator._final or propagator._last:
            return False
        if graph._tracer is not None or graph.is_loopy:
            return False
        bucket = propagator._buckets[0]
        if len(bucket) != propagator._pending:
            return False
        key = (propagator.shape, propagator.observed)
        if key != self.key:
            self.key = key
            self.programs.clear()
        pending = tuple(bucket)
        program = self.programs.get(pending)
        if program is None:
            program = self._compile(propagator, pending)
        if program is _REJECTED:
            return False
        return self._run(propagator, program, bucket)

    def _compile(self, propagator: Any, pending: tuple[Any, ...]) -> Any:
        """The program of the pending wave, kept for the next waves from the same sources when
        it is their wave too; _REJECTED (kept) where the wave is left interpreted."""
        suppress = self.graph.suppress
        if suppress and any(task.stream.value is not None for task in pending):
            self.programs[pending] = _REJECTED  # (see below; known before scheduling)
            return _REJECTED
        planned = schedule(propagator)
        if planned is None:
            self.programs[pending] = _REJECTED
            return _REJECTED
        tasks, skipped, complete = planned
        if suppress and any(task.stream.value is not None for task in tasks):
            # a graph that suppresses unchanged emissions: only a wave whose every stream is
            # new (nothing to compare with) is the same as the interpreted one
            self.programs[pending] = _REJECTED
            return _REJECTED
        try:
            program = Program(tasks, self.graph._free_energy)
        except _Reject:
            self.programs[pending] = _REJECTED
            return _REJECTED
        program.skipped = [task.stream for task in skipped]
        if complete and not suppress:
            self.programs[pending] = program
        return program

    @staticmethod
    def _run(propagator: Any, program: Program, bucket: list[Any]) -> bool:
        pending = tuple(bucket)
        for task in pending:
            task.scheduled = False
        done = False
        try:
            done = program.run()
        finally:
            if not done:  # (deferred, or interrupted: the tasks are still pending)
                for task in pending:
                    task.scheduled = True
        if not done:
            return False
        for stream in program.skipped:  # what the interpreted wave marks stale
            stream.stale = True
            stream.value = None
            propagator.skipped = True
        # the wave's tasks leave the queue; what the observers' callbacks pushed stays
        del bucket[: len(pending)]
        propagator._pending -= len(pending)
        failure = program.failure
        program.failure = None
        energy = program.energy
        if energy is not None:  # the free energy, unless the interpreted one decides
            task, layout, _ = energy
            total, program.energy_total = program.energy_total, None
            # not when a chain's test failed, or a callback pushed, changed the graph or
            # scheduled the task: the interpreted one then runs after that work
            busy = task.scheduled or propagator._pending or propagator._final
            emitted = False
            if total is not None and not (busy or propagator.structure_changed):
                try:
                    emitted = task.emit_compiled(total, layout)
                except Exception as exc:  # a subscriber's callback (the value was emitted)
                    failure = failure or exc
                    emitted = True
            if not emitted:
                propagator.schedule_last(task)
        try:
            if propagator._pending or propagator._final:
                propagator._run_wave()
            elif propagator._last:
                propagator._run_last()  # the free energy
        except Exception as exc:  # the first error is raised, as in an interpreted wave
            failure = failure or exc
        if failure is not None:
            raise failure
        return True


def schedule(propagator: Any) -> tuple[list[Any], list[Any], bool] | None:
    """The tasks the pending wave would run, in the interpreted order, computed without running
    it: ``(tasks, skipped, complete)`` (``skipped``: the tasks the wave marks stale for lack of
    listeners; ``complete``: no task waited for a message that has not arrived, so the same
    sources start the same wave next time), or None where only running the wave tells (an
    error to report, a loop).

    The propagator's rules, with the messages replaced by their presence: a task runs when
    pending; it emits unless nobody listens; an emission gives every interface observing it a
    message, schedules each of their dependent tasks that has all its messages and is listened
    to (:class:`~rxspike.engine.node.Interface`'s ``on_next``), marks the others stale, and
    schedules the marginals that watch it."""
    from rxspike.engine.edge import _Marginal
    from rxspike.engine.node import Interface, _wanted

    # the propagator's bucket queue: one FIFO per height, run from the lowest (a task is only
    # ever queued above the height running, else the wave is a loop), so the order is that of
    # a heap keyed by (height, arrival)
    buckets: list[list[Any]] = []
    seen: set[Any] = set()  # the tasks queued (or run) in this wave
    for task in propagator._buckets[0]:
        height = task.height
        if height >= len(buckets):
            buckets.extend([[] for _ in range(height + 1 - len(buckets))])
        buckets[height].append(task)
        seen.add(task)
    done: set[Any] = set()  # the tasks run
    has: set[Any] = set()  # the interfaces given a message by the wave
    tasks: list[Any] = []
    marginals: list[Any] = []
    skipped: list[Any] = []
    complete = True
    height = 0
    while height < len(buckets):
        for task in buckets[height]:
            stream = task.stream
            if stream.is_stopped or task.failure is not None:
                return None
            tasks.append(task)
            done.add(task)
            observers = stream.observers
            if not observers:
                skipped.append(task)
                continue
            for observer in observers:
                kind = type(observer)
                if kind is Interface:
                    if observer.is_stopped:
                        continue
                    has.add(observer)
                    for other in observer.dependents:
                        ready = True
                        for dep in other.deps:
                            if dep.message is None and dep not in has:
                                ready = False
                                break
                        if not ready:
                            complete = False
                        elif other in seen:
                            if other in done:  # computed again in this wave: a loop
                                return None
                        elif _wanted(other):
                            top = other.height
                            if top <= height:
                                return None
                            if top >= len(buckets):
                                buckets.extend([[] for _ in range(top + 1 - len(buckets))])
                            buckets[top].append(other)
                            seen.add(other)
                        else:
                            skipped.append(other)
                elif kind is _Marginal:
                    if not observer.is_stopped and observer not in seen:
                        seen.add(observer)
                        marginals.append(observer)
        height += 1
    for marginal in marginals:
        if marginal.failure is not None or marginal.stream.is_stopped:
            return None
        if not marginal.stream.observers:
            return None
    return tasks + marginals, skipped, complete
