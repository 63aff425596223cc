"""``.npz`` files: written atomically at exactly the path the user gave, read defensively.

No pickle, ever: object arrays are refused on both sides. Reading checks every member before
it allocates anything: the zip structure, the ``.npy`` header (version, dtype, shape) and that
the declared shape fits in the bytes the member really holds, so a damaged or hostile file
raises :class:`~rxspike.errors.FileFormatError` naming the file and the problem, and a
header declaring a huge shape never reaches an allocation.
"""

from __future__ import annotations

import io
import json
import math
import re
import struct
import zipfile
import zlib
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from rxspike._atomic import atomic_open
from rxspike.errors import FileFormatError

__all__ = ["MAX_NPZ_BYTES", "NpzContent", "describe_file", "load_npz", "save_npz"]

MAX_NPZ_BYTES = 2**28
"""Most bytes the compressed members of an ``.npz`` may declare in all (256 MiB; stored
members, which are all rxspike writes, are bounded by the file's own size instead)."""

_DECODE_ERRORS = (
    zipfile.BadZipFile,
    zipfile.LargeZipFile,
    zlib.error,
    EOFError,
    struct.error,
    ValueError,
    NotImplementedError,
    OverflowError,
    UnicodeDecodeError,
)


_HEADER = re.compile(
    r"\{'descr': '([<>|=]?[a-zA-Z]\d*)', 'fortran_order': (True|False), "
    r"'shape': \(((?:\d+, ?)*\d*)\), \} *\n"
)
"""The ``.npy`` header dictionary exactly as numpy writes it for a plain (non-structured)
dtype; parsed without ``ast.literal_eval``, which is slow and accepts far more."""


def _header(blob: bytes, key: str, path: Path) -> tuple[tuple[int, ...], bool, np.dtype, int]:
    """(shape, Fortran order, dtype, offset of the first data byte) of the ``.npy`` bytes
    ``blob`` (format version 1 or 2)."""
    magic = blob[:8]
    if magic[:6] != b"\x93NUMPY" or magic[6:] not in (b"\x01\x00", b"\x02\x00"):
        raise FileFormatError(path, f"array {key!r} is not a .npy array of version 1 or 2")
    width = 2 if magic[6] == 1 else 4
    start = 8 + width
    end = start + int.from_bytes(blob[8:start], "little")
    match = _HEADER.fullmatch(blob[start:end].decode("latin-1")) if end <= len(blob) else None
    if match is None:
        raise FileFormatError(path, f"array {key!r} has a damaged .npy header")
    try:
        dtype = np.dtype(match.group(1))
    except TypeError:
        raise FileFormatError(
            path, f"array {key!r} has an unknown dtype {match.group(1)!r}"
        ) from None
    shape = tuple(int(v) for v in match.group(3).replace(" ", "").split(",") if v)
    return shape, match.group(2) == "True", dtype, end


_SAVEZ_PARAMETERS = frozenset({"file", "allow_pickle"})


def save_npz(path: str | PathLike[str], **arrays: npt.ArrayLike) -> None:
    """``np.savez`` into ``path`` itself, atomically (a temporary file, then a rename):
    numpy appends ``.npz`` to a bare file name, which would make ``np.load(path)`` of the
    same name fail; writing through a file handle does not. Object arrays are refused (they
    would need pickle to load), and so are the names of ``np.savez``'s own parameters (an
    array named ``allow_pickle`` would be taken for that flag, and not saved)."""
    for name, value in arrays.items():
        if name in _SAVEZ_PARAMETERS:
            raise ValueError(f"save_npz: an array cannot be named {name!r} (np.savez's own "
                             f"parameter)")
        if np.asarray(value).dtype.hasobject:
            raise ValueError(f"save_npz: array {name!r} has dtype object (would need pickle)")
    with atomic_open(path, "wb") as handle:
        np.savez(handle, **arrays)  # type: ignore[arg-type]  # numpy's stub: may fill allow_pickle


ZIP_MAGIC = b"PK\x03\x04"
"""First bytes of a zip archive (an ``.npz``)."""
HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
"""First bytes of an HDF5 file (a NIR graph)."""


def describe_file(path: str | PathLike) -> str:
    """What the file ``path`` is, from its first bytes, as the end of a sentence: ``"a zip
    archive"``, ``"an HDF5 file"``, ``"a text file"``, ``"empty"``, ... (for messages about
    a file of the wrong kind).

    Raises:
        OSError: the file cannot be read.
    """
    with open(path, "rb") as fh:
        head = fh.read(4096)
    if not head:
        return "empty"
    if head.startswith(ZIP_MAGIC) or head.startswith(b"PK\x05\x06"):
        return "a zip archive"
    if head.startswith(HDF5_MAGIC):
        return "an HDF5 file"
    if head.startswith(b"\x93NUMPY"):
        return "a single .npy array, not an .npz archive"
    if head[:1] == b"\x80" and head[1:2] in (b"\x02", b"\x03", b"\x04", b"\x05"):
        return "a Python pickle (rxspike never loads pickles)"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError as exc:
        if exc.start < len(head) - 4:  # not only a character cut at the end of the sample
            return "binary data of another kind"
        text = head[: exc.start].decode("utf-8")
    stripped = text.lstrip()
    if stripped[:1] in ("{", "["):
        return "a JSON (text) file"
    return "a text file"


_LOCAL_HEADER = struct.Struct("<4s22xHH")
"""A zip local file header: signature, (version, flags, method, time, date, CRC, sizes),
name length, extra length; the data follows the name and the extra field."""


def _member_bytes(raw: bytes, info: zipfile.ZipInfo, key: str, path: Path) -> bytes:
    """The uncompressed bytes of member ``info`` of the archive ``raw``, CRC-checked. Read by
    slicing ``raw`` (``ZipFile.read`` pays for locks, seeks and small reads on every member,
    and a model file has dozens of members)."""
    at = info.header_offset
    head = raw[at : at + _LOCAL_HEADER.size]
    if len(head) != _LOCAL_HEADER.size:
        raise FileFormatError(path, f"array {key!r} is truncated (no local header)")
    signature, name_len, extra_len = _LOCAL_HEADER.unpack(head)
    start = at + _LOCAL_HEADER.size + name_len + extra_len
    packed = raw[start : start + info.compress_size]
    if signature != b"PK\x03\x04" or len(packed) != info.compress_size:
        raise FileFormatError(path, f"array {key!r} is truncated or damaged")
    if info.compress_type == zipfile.ZIP_STORED:
        data = packed
    else:
        inflate = zlib.decompressobj(-zlib.MAX_WBITS)
        data = inflate.decompress(packed, info.file_size)
    if len(data) != info.file_size or zlib.crc32(data) != info.CRC:
        raise FileFormatError(path, f"array {key!r} is damaged (bad CRC or size)")
    return data


def _read_member(raw: bytes, info: zipfile.ZipInfo, path: Path) -> np.ndarray:
    key = info.filename[:-4]
    blob = _member_bytes(raw, info, key, path)
    shape, fortran, dtype, offset = _header(blob, key, path)
    if dtype.hasobject:
        raise FileFormatError(
            path, f"array {key!r} holds Python objects (dtype {dtype}; loading it would "
            "need pickle, which rxspike never does)"
        )
    count = math.prod(shape)
    nbytes = count * dtype.itemsize
    held = len(blob) - offset
    if nbytes != held:
        raise FileFormatError(
            path, f"array {key!r} declares shape {shape} of {dtype} ({nbytes} bytes) but "
            f"the file holds {held} bytes for it"
        )
    flat = np.frombuffer(blob, dtype=dtype, count=count, offset=offset)
    return flat.reshape(shape, order="F" if fortran else "C")


def load_npz(path: str | PathLike[str], what: str) -> dict[str, np.ndarray]:
    """Every array of the ``.npz`` file ``path`` (a ``what``: "spiking function", ...).

    Raises:
        FileNotFoundError: no such file.
        FileFormatError: not an ``.npz`` archive, a damaged or truncated one (bad CRC, a
            member cut short), an object array, or a header whose shape does not fit the
            member's bytes; the message names the file and the array.
    """
    path = Path(path)
    raw = path.read_bytes()  # one read: zipfile seeks and reads in small pieces
    size = len(raw)
    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as zf:
            infos = zf.infolist()
            names = [info.filename for info in infos]
            if len(set(names)) != len(names):
                raise FileFormatError(path, f"not a {what} file (an array name is repeated)")
            stored = [i for i in infos if i.compress_type == zipfile.ZIP_STORED]
            declared = sum(i.file_size for i in infos)
            if (
                sum(i.compress_size for i in stored) > size
                or any(i.file_size != i.compress_size for i in stored)
                or declared - sum(i.file_size for i in stored) > MAX_NPZ_BYTES
            ):
                raise FileFormatError(
                    path, f"the archive declares {declared} bytes of arrays, more than it holds"
                )
            out = {}
            for info in infos:
                if not info.filename.endswith(".npy"):
                    raise FileFormatError(
                        path, f"not a {what} file (member {info.filename!r} is not an array)"
                    )
                if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
                    raise FileFormatError(
                        path, f"array {info.filename[:-4]!r} uses compression method "
                        f"{info.compress_type} (numpy writes stored or deflated arrays)"
                    )
                out[info.filename[:-4]] = _read_member(raw, info, path)
            return out
    except FileFormatError:
        raise
    except zipfile.BadZipFile as exc:
        kind = describe_file(path)
        problem = f"not an rxspike {what} file (.npz): it is {kind}"
        if kind == "a zip archive":
            problem = f"a damaged {what} file ({exc})"
        raise FileFormatError(path, problem) from None
    except (*_DECODE_ERRORS, OSError) as exc:
        raise FileFormatError(
            path, f"damaged {what} file ({type(exc).__name__}: {exc})"
        ) from None


class NpzContent:
    """The arrays of one loaded file with checked accessors: each raises
    :class:`~rxspike.errors.FileFormatError` naming the file and the array."""

    def __init__(self, path: str | PathLike[str], what: str) -> None:
        self.path = Path(path)
        self.what = what
        self.arrays = load_npz(path, what)

    def error(self, problem: str) -> FileFormatError:
        """A :class:`FileFormatError` about this file."""
        return FileFormatError(self.path, problem)

    def has(self, key: str) -> bool:
        return key in self.arrays

    def array(
        self,
        key: str,
        shape: tuple[int | None, ...] | None = None,
        *,
        kind: str = "float",
        finite: bool = True,
    ) -> np.ndarray:
        """Array ``key`` as a native float64 (``kind="float"``) or int64 (``kind="int"``)
        array of ``shape`` (None entries: any size), finite unless ``finite=False``."""
        if key not in self.arrays:
            raise self.error(f"no array {key!r} (not a complete {self.what} file)")
        a = self.arrays[key]
        allowed = "fiu" if kind == "float" else "iu"
        if a.dtype.kind not in allowed or a.dtype.fields is not None:
            want = "real numbers" if kind == "float" else "integers"
            raise self.error(f"array {key!r} has dtype {a.dtype}, expected {want}")
        if shape is not None and (
            a.ndim != len(shape)
            or any(w is not None and s != w for s, w in zip(a.shape, shape, strict=True))
        ):
            expected = tuple("*" if w is None else w for w in shape)
            raise self.error(f"array {key!r} has shape {a.shape}, expected {expected}")
        if kind == "int":
            if a.size and (a.min() < -(2**63) or a.max() >= 2**63):
                raise self.error(f"array {key!r} has integers out of the int64 range")
            return a.astype(np.int64)
        out = a.astype(np.float64)
        if finite and not np.all(np.isfinite(out)):
            raise self.error(f"array {key!r} has non-finite values (NaN or inf)")
        return out

    def text(self, key: str) -> str:
        """Array ``key`` as one string (a 0-d unicode array, as ``np.array(str)`` saves)."""
        if key not in self.arrays:
            raise self.error(f"no {key!r} (not a {self.what} file)")
        a = self.arrays[key]
        if a.dtype.kind != "U" or a.ndim != 0:
            raise self.error(f"{key!r} is not a string (dtype {a.dtype}, shape {a.shape})")
        return str(a[()])

    def json(self, key: str) -> dict[str, Any]:
        """Array ``key`` as a JSON object (a string array holding it)."""
        try:
            value = json.loads(self.text(key))
        except (json.JSONDecodeError, RecursionError) as exc:
            raise self.error(f"{key!r} is not valid JSON ({exc})") from None
        if not isinstance(value, dict):
            raise self.error(f"{key!r} is not a JSON object")
        return value

    def format_version(self, supported: int, key: str = "format", what: str = "") -> int:
        """The file's format version (the 0-d integer array ``key``; 0 for a file written
        before versions were stored, whose layout is that of version 1).

        Raises:
            FileFormatError: a version other than 0 and ``supported``, named.
        """
        if key not in self.arrays:
            return 0
        a = self.arrays[key]
        if a.ndim == 0 and a.dtype.kind in "iu" and int(a) == supported:
            return supported
        shown = repr(a.tolist()) if a.size < 10 else f"an array of shape {a.shape}"
        raise self.error(
            f"{what or self.what} format version {shown:.40}, this rxspike reads version "
            f"{supported}"
        )
