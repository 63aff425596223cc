"""rxspike: reactive, event-driven Gaussian message passing with spiking nonlinear factors.

The main layers (each a subpackage, importable on its own):

* :mod:`rxspike.gaussian` and :mod:`rxspike.rules`: Gaussian messages and the pure sum-product
  rules of every node type;
* :mod:`rxspike.engine`: the reactive factor-graph engine (edges carry reactivex streams);
  :mod:`rxspike.models.operators`: the stream-composition API (``kalman_filter``, ...);
* :mod:`rxspike.approx`: unscented transform and linearisation for nonlinear nodes;
* :mod:`rxspike.nef` and :mod:`rxspike.sim`: NEF populations of LIF neurons and the
  event-driven simulator; :mod:`rxspike.spiking`: spiking realisations of functions;
* :mod:`rxspike.agent`: the active-inference agent and the generic episode runner (any
  gymnasium environment, any controller); :mod:`rxspike.tracing`: message and spike traces.

The paper's application (its physics, gymnasium environment, spiking transition, agent factory
and live demo) is a subpackage of its own, built on these layers; none of them imports it, and
``import rxspike`` imports neither it nor gymnasium.

The names below are loaded on first use (:pep:`562`), so that ``import rxspike.cli`` is quick:
the command line installs its Ctrl-C handling before numpy, scipy and reactivex load.
"""

from __future__ import annotations

import importlib
from typing import Any

from rxspike._version import __version__ as __version__

_HOMES = {
    "rxspike.approx": ("Linearization", "Unscented", "batched"),
    "rxspike.engine": (
        "Addition",
        "Data",
        "Edge",
        "Equality",
        "Evidence",
        "FactorGraph",
        "GaussianNode",
        "Linear",
        "LinearGaussian",
        "Node",
        "Prior",
    ),
    "rxspike.engine.nonlinear_node": ("Nonlinear",),
    "rxspike.errors": (
        "BuildError",
        "DamagedFileWarning",
        "FileFormatError",
        "GraphError",
        "MessageError",
        "RuleError",
        "SimulationError",
        "WaveError",
    ),
    "rxspike.gaussian": ("Gaussian",),
    "rxspike.models.operators": (
        "kalman_filter",
        "kalman_smoother",
        "nonlinear_filter",
        "rts_smoother",
    ),
}
_HOME_OF = {name: module for module, names in _HOMES.items() for name in names}

__all__ = sorted([*_HOME_OF, "__version__"])


def __getattr__(name: str) -> Any:
    """Load a public name (or a subpackage, ``rxspike.engine``) on first use."""
    module = _HOME_OF.get(name)
    if module is not None:
        value = getattr(importlib.import_module(module), name)
        globals()[name] = value
        return value
    try:
        return importlib.import_module(f"{__name__}.{name}")
    except ModuleNotFoundError as exc:
        if exc.name != f"{__name__}.{name}":
            raise
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None


def __dir__() -> list[str]:
    return sorted({*globals(), *_HOME_OF})
