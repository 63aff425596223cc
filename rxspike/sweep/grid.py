"""Sweep grids: swept axes (cartesian product) and fixed parameters, from TOML or CLI flags.

A grid file has two tables; every key is a parameter of the swept application's episodes
(:class:`~rxspike.sweep.application.Application`), for example::

    [grid]                                  # swept: each value is a list (or a seed range)
    controller = ["reference", "spiking"]
    obs_noise = [0.0, 1e-4]
    seed = { start = 0, stop = 10 }         # range(0, 10); "step" is optional

    [fixed]                                 # the same value for every episode
    steps = 100
    spiking_options = { n_neurons = 200 }

Episodes are the product of the axes in file order, the last axis varying fastest. Each episode
has a *row key*: a hash of its parameters written as canonical JSON, so the same grid gives the
same keys in every run (the basis of resuming).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rxspike.errors import FileFormatError
from rxspike.sweep.application import Application

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["MAX_EPISODES", "Grid", "parse_values", "row_key"]

MAX_EPISODES = 1_000_000
"""Most episodes a grid may have (a typo such as ``stop = 1e9`` is refused before anything is
allocated)."""


def row_key(parameters: Mapping[str, Any]) -> str:
    """Stable key of one episode: the first 16 hex digits of SHA-256 of its parameters as
    canonical JSON (sorted keys). ``1`` and ``1.0`` are different values and give different
    keys."""
    text = json.dumps(dict(parameters), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def _axis(name: str, value: Any) -> list[Any]:
    if isinstance(value, Mapping):
        unknown = set(value) - {"start", "stop", "step"}
        if unknown or "stop" not in value:
            raise ValueError(
                f"grid: axis {name!r} as a table must be a range {{start, stop, step}} with at "
                f"least 'stop', got keys {sorted(value)}"
            )
        bounds = [value.get("start", 0), value["stop"], value.get("step", 1)]
        if not all(isinstance(b, int) and not isinstance(b, bool) for b in bounds):
            raise ValueError(f"grid: range of axis {name!r} needs integers, got {dict(value)}")
        if bounds[2] == 0:
            raise ValueError(f"grid: range of axis {name!r} has step 0")
        if len(range(*bounds)) > MAX_EPISODES:
            raise ValueError(
                f"grid: range of axis {name!r} has {len(range(*bounds))} values, more than "
                f"{MAX_EPISODES}"
            )
        values = list(range(*bounds))
    elif isinstance(value, range):
        values = list(value)
    elif isinstance(value, (list, tuple)):
        values = list(value)
    else:
        raise ValueError(
            f"grid: axis {name!r} must be a list of values or a range table, got {value!r} "
            f"(put single values under [fixed])"
        )
    if not values:
        raise ValueError(f"grid: axis {name!r} has no values")
    texts = [json.dumps(v, sort_keys=True, default=repr) for v in values]
    if len(set(texts)) != len(texts):
        raise ValueError(f"grid: axis {name!r} repeats a value: {values!r}")
    return values


@dataclass(frozen=True)
class Grid:
    """Swept ``axes`` (name -> list of values) and ``fixed`` parameters (name -> value).

    Raises:
        ValueError: a name both swept and fixed, an empty or repeating axis, or a value that
            is not plain JSON. Names and values are checked against an application by
            :meth:`check`.
    """

    axes: dict[str, list[Any]] = field(default_factory=dict)
    fixed: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        axes = {str(k): _axis(str(k), v) for k, v in self.axes.items()}
        object.__setattr__(self, "axes", axes)
        object.__setattr__(self, "fixed", {str(k): v for k, v in self.fixed.items()})
        if len(self) > MAX_EPISODES:
            raise ValueError(f"grid: {len(self)} episodes, more than {MAX_EPISODES}")
        both = set(axes) & set(self.fixed)
        if both:
            raise ValueError(f"grid: parameter(s) {sorted(both)} are both swept and fixed")
        for name, values in [*((k, [v]) for k, v in self.fixed.items()), *axes.items()]:
            for value in values:
                try:
                    json.dumps(value, allow_nan=False)
                except (TypeError, ValueError) as exc:
                    raise ValueError(
                        f"grid: parameter {name!r} has the value {value!r}, which is not plain "
                        f"JSON (numbers, strings, booleans, lists, tables; no NaN or inf): {exc}"
                    ) from None

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> Grid:
        """From a parsed TOML document (tables ``grid`` and ``fixed``)."""
        unknown = set(data) - {"grid", "fixed"}
        if unknown:
            raise ValueError(f"grid: unknown table(s) {sorted(unknown)}; use [grid] and [fixed]")
        tables = {name: data.get(name, {}) for name in ("grid", "fixed")}
        for name, table in tables.items():
            if not isinstance(table, Mapping):
                raise ValueError(f"grid: [{name}] must be a table, got {type(table).__name__}")
        return cls(dict(tables["grid"]), dict(tables["fixed"]))

    @classmethod
    def from_toml(cls, path: str | Path) -> Grid:
        """Read a grid file (see the module docstring).

        Raises:
            FileNotFoundError: no such file.
            FileFormatError: not UTF-8 TOML, or a grid :meth:`from_mapping` rejects; the
                message names the file and the problem.
        """
        path = Path(path)
        with path.open("rb") as fh:
            raw = fh.read()
        try:
            data = tomllib.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, tomllib.TOMLDecodeError, RecursionError) as exc:
            raise FileFormatError(path, f"not a TOML grid file ({exc})") from None
        try:
            return cls.from_mapping(data)
        except ValueError as exc:
            raise FileFormatError(path, str(exc)) from None

    def with_values(self, settings: Iterable[tuple[str, list[Any]]]) -> Grid:
        """A copy with parameters set from ``(name, values)`` pairs: one value fixes the
        parameter, several sweep it (replacing what the grid had for that name)."""
        axes, fixed = dict(self.axes), dict(self.fixed)
        for name, values in settings:
            axes.pop(name, None)
            fixed.pop(name, None)
            if len(values) == 1:
                fixed[name] = values[0]
            else:
                axes[name] = list(values)
        return Grid(axes, fixed)

    def check(self, application: Application) -> None:
        """Check every episode's parameters against ``application`` (names and values).

        Raises:
            ValueError: naming the first unknown parameter or bad value.
        """
        accepted = set(application.parameters())
        for parameters in self.episodes():
            application.check_episode(parameters, accepted)

    def episodes(self) -> list[dict[str, Any]]:
        """The parameters of every episode, in grid order."""
        names = list(self.axes)
        return [
            {**self.fixed, **dict(zip(names, combo, strict=True))}
            for combo in itertools.product(*(self.axes[n] for n in names))
        ]

    def __len__(self) -> int:
        n = 1
        for values in self.axes.values():
            n *= len(values)
        return n


def _scalar(text: str) -> Any:
    low = text.strip()
    if low in ("true", "false"):
        return low == "true"
    if low in ("none", "null"):
        return None
    for kind in (int, float):
        try:
            return kind(low)
        except ValueError:
            pass
    return low


def parse_values(text: str) -> tuple[str, list[Any]]:
    """A command-line setting ``NAME=V1,V2,...`` (or ``NAME=START:STOP[:STEP]``, an integer
    range) -> ``(name, values)``. Values are integers, floats, ``true``/``false``, ``none``
    or strings.

    Raises:
        ValueError: no ``=``, an empty name or value, or a malformed range.
    """
    name, sep, rest = text.partition("=")
    name = name.strip()
    if not sep or not name or not rest.strip():
        raise ValueError(f"expected NAME=VALUE[,VALUE...] or NAME=START:STOP, got {text!r}")
    if ":" in rest and "," not in rest:
        parts = rest.split(":")
        try:
            bounds = [int(p) for p in parts]
        except ValueError:
            raise ValueError(
                f"{name}: a range START:STOP[:STEP] needs integers, got {rest!r}"
            ) from None
        if len(bounds) not in (2, 3):
            raise ValueError(f"{name}: a range is START:STOP[:STEP], got {rest!r}")
        values = list(range(*bounds))
        if not values:
            raise ValueError(f"{name}: the range {rest!r} is empty")
        return name, values
    return name, [_scalar(v) for v in rest.split(",")]
