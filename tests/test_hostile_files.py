"""Hostile files: every loader, fed hypothesis-generated corruptions of a file rxspike wrote,
raises :class:`~rxspike.errors.FileFormatError` naming the file and the problem, or returns a
valid object; nothing else (no numpy, zipfile, json or tomllib exception, no hang, no
allocation of a declared huge shape).

Corruptions: truncation, flipped and inserted bytes (all loaders); for ``.npz`` files also an
array replaced (NaN, inf, complex, object, other dtypes and shapes, a header declaring a huge
shape), removed or added, and meta fields removed or given values of other types; TOML
documents of wrong types; JSON-lines files with torn, garbled or foreign lines. With
``CI=true`` each loader gets 1,000 examples.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import json
import math
import os
import re
import shutil
import tempfile
import warnings
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rxspike.errors import DamagedFileWarning, FileFormatError
from rxspike.learning import Transitions, learn_transition, load_learned, save_learned
from rxspike.learning.data import load_transitions, save_transitions
from rxspike.nef import BuiltEnsemble
from rxspike.sim.constant import ConstantResult, simulate_constant
from rxspike.sim.spikes import SpikeTrains
from rxspike.spiking import (
    OutputPopulation,
    Piece,
    SpikingFunction,
    SpikingFunctionSpec,
    Term,
    load_spiking_function,
)
from rxspike.sweep import Grid, read_rows
from rxspike.sweep.results import ROWS_FILE, RowStore
from rxspike.tracing import SCHEMA_VERSION, Tracer, read_trace

EXAMPLES = 1000 if os.environ.get("CI") else 60
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

# -- the files rxspike writes (small, so that a load takes well under a millisecond) ---------


@pytest.fixture(scope="module")
def originals(tmp_path_factory) -> dict[str, bytes]:
    root = tmp_path_factory.mktemp("originals")
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (40, 2))
    data = Transitions(
        x[:, :1], x[:, 1:], x[:, :1] + 0.2 * np.tanh(x[:, 1:]), np.zeros(40, int), {}
    )
    spec = SpikingFunctionSpec(
        input_sizes=(1, 1),
        terms=(Term("b", (1,), None, (Piece((-1.0, 1.0), 6),)),),
        combine=np.array([[1.0]]),
        linear=np.array([[1.0, 0.0]]),
        output=OutputPopulation(5),
    )
    learned = learn_transition(data, spec, seed=2, form="network", n_neurons=6)
    save_learned(learned, root / "learned.npz")
    save_transitions(data, root / "transitions.npz")
    ensemble = learned.function.pieces[0][0].ensemble
    ensemble.to_npz(root / "ensemble.npz")
    result = simulate_constant(ensemble, np.array([[0.3], [-0.2]]), seed=1)
    result.to_npz(root / "constant.npz")
    result.spikes.to_npz(root / "spikes.npz")
    (root / "grid.toml").write_text(
        '[grid]\ncontroller = ["reference", "spiking"]\nseed = { start = 0, stop = 3 }\n'
        "[fixed]\nsteps = 10\nspiking_options = { n_neurons = 20 }\n"
    )
    folder = root / "rows"
    with RowStore(folder) as store:
        for k in range(3):
            store.append({"key": f"k{k}", "parameters": {"seed": k}, "status": "ok", "x": 0.5})
    (root / "rows.jsonl").write_bytes((folder / ROWS_FILE).read_bytes())
    with Tracer.to_file(root / "trace.jsonl") as tracer:
        tracer.spikes("ens", [1, 0], [0.01, 0.02], step=0)
        tracer.spikes("ens", [2], [0.03], step=1)
    return {p.name: p.read_bytes() for p in root.iterdir() if p.is_file()}


# -- what a loaded object must satisfy (checked independently of the loaders) ----------------


def finite(*arrays: np.ndarray) -> bool:
    return all(np.all(np.isfinite(np.asarray(a, dtype=float))) for a in arrays)


def valid_ensemble(e: BuiltEnsemble) -> None:
    n, d = e.encoders.shape
    assert n > 0 and e.eval_points.shape[1] == d and e.decoders.matrix.shape[0] == n
    assert finite(e.encoders, e.gain, e.bias, e.eval_points, e.center, e.scale)
    assert finite(e.decoders.matrix, e.decoders.offset) and np.all(e.scale != 0)
    assert e.lif.tau_rc > 0 and e.lif.threshold > e.lif.reset
    assert np.all(np.isfinite(e.rates(np.zeros((1, d)) + e.center)))


def valid_function(sf: SpikingFunction) -> None:
    assert isinstance(sf, SpikingFunction)
    for ps in sf.pieces:
        for p in ps:
            valid_ensemble(p.ensemble)
    values = sf.evaluate(np.zeros((2, sf.dim_in))).values  # simulates every population
    assert values.shape == (2, sf.dim_out) and finite(values)


def valid_learned(learned) -> None:
    valid_function(learned.function)
    q = learned.noise
    assert q.shape == (learned.function.dim_out,) * 2 and np.array_equal(q, q.T) and finite(q)


def valid_transitions(t: Transitions) -> None:
    n = len(t)
    assert t.controls.shape[0] == t.next_states.shape[0] == t.episodes.shape[0] == n
    assert t.states.shape == t.next_states.shape and finite(t.states, t.controls, t.next_states)
    assert t.inputs.shape == (n, t.states.shape[1] + t.controls.shape[1])


def valid_constant(r: ConstantResult) -> None:
    b, n = r.activity.shape
    assert r.counts.shape == (b, n) and r.initial_voltage.shape == (b, n)
    assert r.decoded.shape[0] == b and finite(r.activity, r.decoded, r.spikes.times)
    assert r.window_counts.shape == (b, n)


def valid_trains(s: SpikeTrains) -> None:
    assert s.counts.shape == (s.batch, s.n_neurons) and s.n_spikes == s.times.size
    assert finite(s.times)


def valid_grid(g: Grid) -> None:
    assert len(g.episodes()) == len(g) == math.prod(len(v) for v in g.axes.values())


LOADERS: dict[str, tuple[str, Callable, Callable]] = {
    "spiking function": ("learned.npz", load_spiking_function, valid_function),
    "learned transition": ("learned.npz", load_learned, valid_learned),
    "transitions": ("transitions.npz", load_transitions, valid_transitions),
    "population": ("ensemble.npz", BuiltEnsemble.from_npz, valid_ensemble),
    "simulation result": ("constant.npz", ConstantResult.from_npz, valid_constant),
    "spike trains": ("spikes.npz", SpikeTrains.from_npz, valid_trains),
}


def load_or_refuse(path: Path, load: Callable, valid: Callable) -> FileFormatError | None:
    """None if ``load(path)`` gave a valid object; the error if it refused the file. Any
    other exception fails the test."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DamagedFileWarning)
            obj = load(path)
    except FileFormatError as exc:
        assert str(exc).startswith(f"{path}: ") and len(exc.problem) > 8, str(exc)
        return exc
    valid(obj)
    return None


# -- corruptions ---------------------------------------------------------------------------


def _damage_bytes(original: bytes, kind: str, i: int, j: int, value: int) -> bytes:
    data = bytearray(original)
    if kind == "truncate":
        return bytes(data[:i])
    if kind.startswith("flip"):
        data[i] ^= value
        if kind == "flip2":
            data[j] ^= value
        return bytes(data)
    if kind == "insert":
        return bytes(data[:i] + bytes([value]) * (1 + j % 16) + data[i:])
    return bytes(data[:i] + data[i + 1 + j % 64 :])


@functools.cache
def byte_damage(original: bytes) -> st.SearchStrategy[bytes]:
    """Truncated, one or two bytes flipped, bytes inserted or a stretch deleted. One tuple of
    draws, the strategy built once per file: hypothesis's cost per example grows with the
    draws and the strategies built."""
    return st.tuples(
        st.sampled_from(["truncate", "flip", "flip2", "insert", "delete"]),
        st.integers(0, len(original) - 1),
        st.integers(0, len(original) - 1),
        st.integers(1, 255),
    ).map(lambda args: _damage_bytes(original, *args))


def npy_bytes(array: np.ndarray, shape: tuple[int, ...] | None = None) -> bytes:
    """``array`` as ``.npy`` bytes (pickled for an object array, as a hostile writer would);
    with ``shape``, the header declares that shape over the same data."""
    out = io.BytesIO()
    if shape is None:
        np.lib.format.write_array(out, array, allow_pickle=True)
    else:
        header = {"descr": np.lib.format.dtype_to_descr(array.dtype), "fortran_order": False}
        np.lib.format.write_array_header_1_0(out, {**header, "shape": shape})
        out.write(array.tobytes())
    return out.getvalue()


def npz_bytes(members: dict[str, bytes]) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as zf:
        for name, data in members.items():
            zf.writestr(name + ".npy", data)
    return out.getvalue()


def arrays_of(original: bytes) -> dict[str, np.ndarray]:
    with np.load(io.BytesIO(original), allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


JSON_VALUES = [None, True, False, -1, 0, 3, 2**70, 0.5, 1e308, float("nan"), "", "x", [], [1]]
JSON_VALUES += [[1, "a"], [[1]], {}, {"a": 1}, {"stop": 3}, [-1], [2**70], [0.5, None]]
json_values = st.sampled_from(JSON_VALUES)
"""Values of every JSON type, each a plausible wrong value for some field."""


@functools.cache
def members_of(original: bytes) -> tuple[dict[str, np.ndarray], dict[str, bytes]]:
    """The arrays of an ``.npz`` file and their ``.npy`` bytes (decoded once per file)."""
    arrays = arrays_of(original)
    return arrays, {k: npy_bytes(v) for k, v in arrays.items()}


DAMAGES = ["nan", "inf", "complex", "object", "dtype", "shape", "huge", "drop", "extra", "meta"]
DTYPES = ["<U3", "|b1", "<i2", ">f8", "<f4", "|V8", "<u8"]
HUGE = [(2**40,), (2**31, 2**31), (10**6, 10**6, 10**6)]
EXTRA = ["extra", "format", "x_format", "meta2"]


def _damage_arrays(original: bytes, key: str, kind: str, n: int, value: object) -> tuple:
    """(file, ``key``): array ``key`` of ``original`` damaged by ``kind``; ``n`` and ``value``
    pick the details (the index, field, dtype, shape...)."""
    arrays, members = members_of(original)
    members = dict(members)
    a = arrays[key]
    if kind == "meta" and a.dtype.kind == "U":
        meta = json.loads(str(a))
        fields = sorted(meta) or ["format"]
        if n % 2:
            meta.pop(fields[n % len(fields)], None)
        else:
            meta[fields[n % len(fields)]] = value
        members[key] = npy_bytes(np.array(json.dumps(meta)))
    elif kind in ("nan", "inf") and a.dtype.kind == "f" and a.size:
        b = a.copy().reshape(-1)
        b[n % b.size] = np.nan if kind == "nan" else -np.inf
        members[key] = npy_bytes(b.reshape(a.shape))
    elif kind == "complex":
        members[key] = npy_bytes(a.astype(complex) if a.dtype.kind in "fiu" else np.array([1j]))
    elif kind == "object":
        members[key] = npy_bytes(np.array([{"x": 1}, None], dtype=object))
    elif kind == "dtype":
        members[key] = npy_bytes(np.zeros(a.shape, dtype=DTYPES[n % len(DTYPES)]))
    elif kind == "shape":
        shape = tuple(int(c) for c in str(n % 1000))[: n % 4]  # 0-3 sizes of 0-9
        members[key] = npy_bytes(np.ones(shape, dtype=a.dtype if a.dtype.kind != "U" else float))
    elif kind == "huge":
        members[key] = npy_bytes(np.ones(3), shape=HUGE[n % len(HUGE)])
    elif kind == "drop":
        del members[key]
    else:
        members[EXTRA[n % len(EXTRA)]] = npy_bytes(np.array([0, 2, 7, -1][n % 4]))
    return npz_bytes(members), key


@functools.cache
def array_damage(original: bytes) -> st.SearchStrategy[tuple[bytes, str]]:
    """(file, name of the damaged array): one array replaced (NaN, inf, complex, object,
    another dtype or shape, a huge declared shape), removed or added, or a JSON meta field
    removed or given a value of another type."""
    keys = sorted(members_of(original)[0])
    return st.tuples(
        st.sampled_from(keys), st.sampled_from(DAMAGES), st.integers(0, 2**16), json_values
    ).map(lambda args: _damage_arrays(original, *args))


@pytest.fixture
def scratch(tmp_path_factory) -> Iterator[Path]:
    """A folder for the fuzzed files: in memory (``/dev/shm``) where there is one, since every
    example writes a file, else the test's temporary folder."""
    shm = Path("/dev/shm")
    if shm.is_dir() and os.access(shm, os.W_OK):
        folder = Path(tempfile.mkdtemp(prefix="rxspike-fuzz-", dir=shm))
        yield folder
        shutil.rmtree(folder, ignore_errors=True)
    else:
        yield tmp_path_factory.mktemp("fuzz")


def write(tmp_path: Path, name: str, data: bytes) -> Path:
    path = tmp_path / name
    path.write_bytes(data)
    return path


# -- the npz loaders -------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("what", sorted(LOADERS))
def test_npz_loader_survives_damaged_files(what, originals, scratch):
    name, load, valid = LOADERS[what]
    folder = scratch
    assert load_or_refuse(write(folder, name, originals[name]), load, valid) is None

    @FUZZ
    @given(
        damage=st.one_of(
            byte_damage(originals[name]).map(lambda data: (data, None)),
            array_damage(originals[name]),
        )
    )
    def check(damage):
        data, key = damage
        error = load_or_refuse(write(folder, name, data), load, valid)
        if error is not None and key is not None:  # names the array, the meta or the version
            assert re.search(r"'\w+'|version", error.problem), str(error)

    check()


def test_object_arrays_are_refused_without_unpickling(tmp_path, originals):
    arrays = arrays_of(originals["ensemble.npz"])
    members = {k: npy_bytes(v) for k, v in arrays.items()}

    class Boom:
        def __reduce__(self):  # unpickling this would run os.system
            return (os.system, ("echo pwned > " + str(tmp_path / "pwned"),))

    members["gain"] = npy_bytes(np.array([Boom()], dtype=object))
    path = write(tmp_path, "e.npz", npz_bytes(members))
    with pytest.raises(FileFormatError, match=r"e\.npz: array 'gain' holds Python objects"):
        BuiltEnsemble.from_npz(path)
    assert not (tmp_path / "pwned").exists()


@pytest.mark.parametrize("name", ["allow_pickle", "file"])
def test_saved_files_hold_every_array_or_none(tmp_path, name):
    from rxspike._npz import save_npz

    path = tmp_path / "a.npz"
    save_npz(path, x=np.arange(3.0), y=np.eye(2))
    with zipfile.ZipFile(path) as archive:
        assert sorted(archive.namelist()) == ["x.npy", "y.npy"]
    with np.load(path, allow_pickle=False) as data:
        assert np.array_equal(data["y"], np.eye(2))
    # np.savez would take this array for its own parameter (allow_pickle: silently not saved)
    with pytest.raises(ValueError, match=f"cannot be named '{name}'"):
        save_npz(tmp_path / "b.npz", x=np.arange(3.0), **{name: np.ones(2)})
    assert not (tmp_path / "b.npz").exists()


def test_huge_declared_shape_is_refused_before_allocating(tmp_path, originals):
    import tracemalloc

    arrays = arrays_of(originals["spikes.npz"])
    members = {k: npy_bytes(v) for k, v in arrays.items()}
    members["times"] = npy_bytes(np.ones(4), shape=(2**33,))  # 64 GiB declared
    path = write(tmp_path, "s.npz", npz_bytes(members))
    tracemalloc.start()
    try:
        with pytest.raises(FileFormatError, match=r"'times' declares shape \(8589934592,\)"):
            SpikeTrains.from_npz(path)
        assert tracemalloc.get_traced_memory()[1] < 10**6
    finally:
        tracemalloc.stop()


def leaves(obj: object) -> list:
    """Every array (as bytes, dtype and shape) and scalar inside dataclasses and tuples."""
    if dataclasses.is_dataclass(obj):
        return [leaves(getattr(obj, f.name)) for f in dataclasses.fields(obj)]
    if isinstance(obj, (tuple, list)):
        return [leaves(x) for x in obj]
    if isinstance(obj, np.ndarray):
        return [obj.tobytes(), obj.dtype.str, obj.shape]
    return [obj]


@pytest.mark.parametrize(
    ("name", "load", "key"),
    [
        ("ensemble.npz", BuiltEnsemble.from_npz, "format"),
        ("spikes.npz", SpikeTrains.from_npz, "format"),
        ("constant.npz", ConstantResult.from_npz, "format"),
        ("learned.npz", load_learned, "x_format"),
    ],
)
def test_model_files_carry_a_version_and_old_unversioned_files_load(
    name, load, key, tmp_path, originals
):
    arrays = arrays_of(originals[name])
    assert int(arrays[key]) == 1
    # the layout today's writers used before the version was stored: the same arrays, no key
    old = {k: v for k, v in arrays.items() if k != key}
    np.savez(tmp_path / "old.npz", **old)
    new = load(write(tmp_path, name, originals[name]))
    again = load(tmp_path / "old.npz")
    assert type(again) is type(new)
    assert leaves(again) == leaves(new)
    np.savez(tmp_path / "v7.npz", **{**old, key: np.array(7)})
    with pytest.raises(FileFormatError, match=r"v7\.npz: .*format version 7, this rxspike reads"):
        load(tmp_path / "v7.npz")


@pytest.mark.parametrize(
    ("name", "load", "what"),
    [
        ("learned.npz", load_spiking_function, "spiking function"),
        ("transitions.npz", load_transitions, "transitions"),
    ],
)
def test_meta_format_versions_are_checked(name, load, what, tmp_path, originals):
    arrays = arrays_of(originals[name])
    meta = json.loads(str(arrays["meta"]))
    assert meta["format"] == 1
    np.savez(tmp_path / "f.npz", **{**arrays, "meta": np.array(json.dumps({**meta, "format": 3}))})
    with pytest.raises(FileFormatError, match=rf"f\.npz: {what} format version 3, this rxspike"):
        load(tmp_path / "f.npz")


# -- TOML grids ------------------------------------------------------------------------------


TOML_VALUES = ["0", "-5", "100000000000000000000000000000", "0.5", "nan", "-inf", '"x"']
TOML_VALUES += ['""', "true", "1979-05-27T07:32:00Z", "[]", "[1, 'a']", "{}", "{ stop = 3 }"]
TOML_VALUES += ["[[1], [1]]", "[1, 1]", "{ start = 0, stop = 1000000000000 }", "{ stop = 'x' }"]
TOML_VALUES += ["{ stop = 3, step = 0 }", "{ a = 1 }", "[nan]", "[1, 2, 3]", "[{ a = [1] }]"]
toml_scalars = st.sampled_from(TOML_VALUES)
"""TOML values of every type, each a plausible wrong value for some parameter."""


TOML_LINES = ["[grid]", "[fixed]", "[other]", "[[grid]]", "grid = 3", "fixed = [1]"]
TOML_LINES += [
    f"{name} = {value}"
    for name in ("seed", "steps", "controller", "a.b", "obs_noise")
    for value in TOML_VALUES
]
toml_documents = st.lists(st.sampled_from(TOML_LINES), max_size=6).map(
    lambda lines: "\n".join(lines).encode()
)
"""TOML documents made of tables and parameters of every type, in any order."""


@pytest.mark.slow
def test_toml_grid_loader_survives_hostile_documents(originals, scratch):
    folder = scratch
    assert (
        load_or_refuse(write(folder, "g.toml", originals["grid.toml"]), Grid.from_toml, valid_grid)
        is None
    )

    @FUZZ
    @given(data=st.one_of(toml_documents, byte_damage(originals["grid.toml"])))
    def check(data):
        load_or_refuse(write(folder, "g.toml", data), Grid.from_toml, valid_grid)

    check()


def test_toml_of_wrong_types_names_the_file_and_the_parameter(tmp_path):
    cases = {
        "grid = 3": r"\[grid\] must be a table",
        "[grid]\nseed = 4": r"axis 'seed' must be a list",
        "[grid]\nseed = { start = 0, stop = 10000000000 }": r"axis 'seed' has 10000000000 values",
        "[grid]\nseed = { stop = 'x' }": r"range of axis 'seed' needs integers",
        "[fixed]\nt = 1979-05-27T07:32:00Z": r"parameter 't' .* not plain JSON",
        "[grid]\nseed = [1, 2\n": r"not a TOML grid file",
    }
    for text, match in cases.items():
        path = write(tmp_path, "g.toml", text.encode())
        with pytest.raises(FileFormatError, match=rf"g\.toml: .*{match}"):
            Grid.from_toml(path)


# -- JSON-lines: sweep rows and traces -------------------------------------------------------


HOSTILE_LINES = (
    [json.dumps(v) for v in JSON_VALUES]
    + [json.dumps({"key": v}) for v in JSON_VALUES[:8]]
    + [
        json.dumps({"key": "k", "parameters": 3}),
        json.dumps({"key": "k", "status": [1]}),
        json.dumps(
            {
                "type": "spikes",
                "seq": 1,
                "wall": 0,
                "population": "p",
                "neuron": [1, 2],
                "t": [0.1],
                "batch": 0,
                "evaluation": 0,
            }
        ),
        json.dumps(
            {
                "type": "spikes",
                "seq": 1,
                "wall": 0,
                "population": "p",
                "neuron": [[1]],
                "t": [[0.1]],
                "batch": 0,
                "evaluation": 0,
            }
        ),
        json.dumps({"type": "message", "seq": 0}),
        json.dumps(
            {"type": "clips", "seq": 0, "wall": 0, "node": "n", "evaluation": 0, "counts": [1]}
        ),
        json.dumps({"type": "other"}),
        '{"type": "spikes", "seq": 1e400}',
        '{"type": "header", "schema": 2}',
        "\udcff\x00\xff",
        "[" * 5000,
        "{",
    ]
)
json_lines = st.lists(st.sampled_from(HOSTILE_LINES), max_size=3)
"""Lines that are not JSON, JSON that is not a record, records of wrong types."""


def _damage_lines(original: bytes, torn: bool, n: int, extra: list[str]) -> bytes:
    lines = original.decode().splitlines(keepends=True)
    if torn:  # the last line cut short, as a killed writer leaves it
        return "".join(lines[:-1]).encode() + lines[-1][: 1 + n % (len(lines[-1]) - 1)].encode()
    at = n % (len(lines) + 1)
    added = [line + "\n" for line in extra]
    return "".join(lines[:at] + added + lines[at:]).encode("utf-8", "surrogatepass")


@functools.cache
def jsonl_damage(original: bytes) -> st.SearchStrategy[bytes]:
    """A JSON-lines file with damaged bytes, a torn last line, or foreign lines inserted."""
    lines = st.tuples(st.booleans(), st.integers(0, 2**16), json_lines).map(
        lambda args: _damage_lines(original, *args)
    )
    return st.one_of(byte_damage(original), lines)


def valid_rows(rows: list) -> None:
    assert all(isinstance(r, dict) and isinstance(r["key"], str) for r in rows)
    assert all(isinstance(r.get("parameters", {}), dict) for r in rows)


@pytest.mark.slow
def test_sweep_rows_loaders_survive_hostile_lines(originals, scratch):
    folder = scratch

    def open_store(path: Path) -> list:
        with RowStore(path.parent) as store:
            return list(store.rows.values())

    @FUZZ
    @given(data=jsonl_damage(originals["rows.jsonl"]), store=st.booleans())
    def check(data, store):
        path = write(folder, ROWS_FILE, data)
        load_or_refuse(path, open_store if store else lambda p: read_rows(p.parent), valid_rows)

    check()


def test_torn_last_row_is_dropped_with_a_warning_and_removed(originals, tmp_path):
    good = originals["rows.jsonl"]
    write(tmp_path, ROWS_FILE, good + b'{"key": "k9", "parame')
    with pytest.warns(
        DamagedFileWarning, match=r"rows\.jsonl: skipped 1 line\(s\): line 4 is torn"
    ):
        assert [r["key"] for r in read_rows(tmp_path)] == ["k0", "k1", "k2"]
    with pytest.warns(DamagedFileWarning, match="line 4 is torn"), RowStore(tmp_path) as store:
        store.append({"key": "k9", "status": "ok"})
    assert (tmp_path / ROWS_FILE).read_bytes() == good + b'{"key": "k9", "status": "ok"}\n'


def valid_trace(result) -> None:
    messages, spikes = result
    assert all(isinstance(s.neuron, int) and isinstance(s.population, str) for s in spikes)
    assert isinstance(messages, list)


@pytest.mark.slow
def test_trace_reader_survives_hostile_lines(originals, scratch):
    folder = scratch
    assert read_trace(write(folder, "t.jsonl", originals["trace.jsonl"]))[1]

    @FUZZ
    @given(data=jsonl_damage(originals["trace.jsonl"]))
    def check(data):
        load_or_refuse(write(folder, "t.jsonl", data), read_trace, valid_trace)

    check()


def test_torn_last_trace_line_is_dropped_with_a_warning(originals, tmp_path):
    text = originals["trace.jsonl"]
    path = write(tmp_path, "t.jsonl", text[:-5])
    with pytest.warns(DamagedFileWarning, match=r"t\.jsonl: dropped the torn last line 3"):
        _, spikes = read_trace(path)
    assert [s.neuron for s in spikes] == [1, 0]
    stated = f'"schema": {SCHEMA_VERSION}'.encode()
    assert stated in text
    write(tmp_path, "v.jsonl", text.replace(stated, b'"schema": 9'))
    with pytest.raises(FileFormatError, match=r"v\.jsonl: trace schema version 9, this rxspike"):
        read_trace(tmp_path / "v.jsonl")


# -- the NIR loader (rxspike.neuromorphic) ----------------------------------------------------


@pytest.mark.slow
def test_nir_loader_survives_damaged_files(originals, scratch):
    """Damaged HDF5 bytes of an exported function: a BuildError naming the file, or a spiking
    function that evaluates to finite values (a flip inside a padding or a metadata string)."""
    pytest.importorskip("nir", reason="the NIR loader needs the nir extra")
    from rxspike.errors import BuildError
    from rxspike.learning import load_learned
    from rxspike.neuromorphic import without_refractory
    from rxspike.neuromorphic.files import load_nir_function, save_nir_function

    function = load_learned(write(scratch, "learned.npz", originals["learned.npz"])).function
    save_nir_function(without_refractory(function), scratch / "g.nir")
    original = (scratch / "g.nir").read_bytes()
    probe = np.array([[0.25, -0.5], [-0.75, 0.5]])

    @FUZZ
    @given(data=byte_damage(original))
    def check(data):
        path = write(scratch, "damaged.nir", data)
        try:
            g = load_nir_function(path)
        except BuildError as exc:
            assert str(exc).startswith(f"{path}"), str(exc)
            return
        assert np.isfinite(g(probe[:, :1], probe[:, 1:])).all()

    check()
