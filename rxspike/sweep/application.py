"""What a sweep needs from an application: how to run one episode, and which parameters it takes.

The sweep layer (grids, Dask tasks, rows on disk, reports) knows nothing about any environment
or agent. An application describes its episodes with an :class:`Application` and hands it to
:func:`rxspike.sweep.run_sweep` (or names it on the command line as ``MODULE:NAME``, see
:func:`load_application`), usually from a module next to its environment.

The row contract: ``run(parameters)`` returns the episode's fields as plain JSON values. The
report reads ``first_step_at_goal`` (first step at the goal, or None when it was not reached:
the success and the time to goal), and the determinism checks read ``actions_sha256``
(:func:`rxspike.sweep.episode.actions_hash`); both are expected, the rest is free.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Collection
from dataclasses import dataclass
from typing import Any

__all__ = ["Application", "load_application"]


def _no_check(_parameters: dict[str, Any]) -> None:
    pass


def _no_setup() -> None:
    pass


@dataclass(frozen=True)
class Application:
    """One application's episodes, as a sweep runs them.

    Attributes:
        name: Label used in messages and in the worker plugin's name.
        run: One episode: its parameters -> its fields (a dict of plain JSON values). Raising
            is allowed: the sweep turns the exception into an error row.
        parameters: The parameter names an episode takes (called once per check).
        check: Rejects bad values of one episode's parameters (ValueError naming the
            parameter) before any episode runs; the names are checked against
            ``parameters`` already.
        setup: Imports what the episodes need; called on every Dask worker as it joins, so
            that no episode pays for the imports.

    The functions must be importable module-level functions: Dask sends the application to its
    workers by reference to them.
    """

    name: str
    run: Callable[[dict[str, Any]], dict[str, Any]]
    parameters: Callable[[], Collection[str]]
    check: Callable[[dict[str, Any]], None] = _no_check
    setup: Callable[[], None] = _no_setup

    def check_episode(self, parameters: dict[str, Any], accepted: Collection[str]) -> None:
        """Reject an unknown name (listing the ``accepted`` ones), then bad values (``check``).

        Raises:
            ValueError: naming the parameter.
        """
        for name in parameters:
            if name not in accepted:
                raise ValueError(
                    f"sweep ({self.name}): unknown parameter {name!r}; accepted: "
                    f"{', '.join(sorted(accepted))}"
                )
        self.check(parameters)


def load_application(spec: str) -> Application:
    """The :class:`Application` named ``MODULE:NAME`` (e.g.
    ``"mypackage.sweep:APPLICATION"``), imported.

    Raises:
        ValueError: a malformed spec, a module that cannot be imported, a missing name, or an
            object that is not an :class:`Application`.
    """
    module_name, sep, attribute = spec.partition(":")
    if not sep or not module_name or not attribute:
        raise ValueError(f"application {spec!r}: expected MODULE:NAME")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"application {spec!r}: cannot import {module_name!r}: {exc}") from None
    application = getattr(module, attribute, None)
    if not isinstance(application, Application):
        found = "nothing" if application is None else type(application).__name__
        raise ValueError(
            f"application {spec!r}: {module_name}.{attribute} must be an "
            f"rxspike.sweep.Application, found {found}"
        )
    return application
