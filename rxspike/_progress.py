"""Progress for long work when no terminal shows a bar: a plain line every few seconds.

A ``rich`` bar redraws itself in place, which only a terminal can show; on a pipe, a file or a
CI log the commands print instead one line every :data:`INTERVAL` seconds (and nothing for work
that ends sooner). ``progress`` arguments take :data:`AUTO` for this choice: the bar on a
terminal, these lines elsewhere.
"""

from __future__ import annotations

import sys
import time
from typing import IO, Literal

__all__ = ["AUTO", "INTERVAL", "Lines", "ProgressOption", "wants_bar", "wants_lines"]

AUTO: Literal["auto"] = "auto"
"""The ``progress`` value of the command line: a bar on a terminal, else :class:`Lines`."""

ProgressOption = bool | None | Literal["auto"]
"""``True``: bar; ``False``: nothing; ``None``: a bar on a terminal, else nothing; ``"auto"``:
a bar on a terminal, else a plain line every :data:`INTERVAL` seconds."""

INTERVAL = 5.0
"""Seconds between two progress lines."""


def _is_terminal(stream: IO[str]) -> bool:
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty())


def wants_bar(progress: ProgressOption, stream: IO[str] | None = None) -> bool:
    """Whether ``progress`` asks for a bar on ``stream`` (default stderr)."""
    if progress is True or progress is False:
        return progress
    return _is_terminal(sys.stderr if stream is None else stream)


def wants_lines(progress: ProgressOption, stream: IO[str] | None = None) -> bool:
    """Whether ``progress`` asks for plain lines on ``stream`` (default stderr)."""
    return progress == AUTO and not _is_terminal(sys.stderr if stream is None else stream)


class Lines:
    """Prints ``label: <what> (<elapsed> s)`` on stderr when :meth:`update` is called at
    least :data:`INTERVAL` seconds after the last line (or the start)."""

    def __init__(self, label: str, interval: float | None = None) -> None:
        self.label = label
        self.interval = INTERVAL if interval is None else float(interval)
        self.start = self.last = time.monotonic()

    def update(self, what: str) -> None:
        """Print ``what`` if the interval has passed since the last line."""
        now = time.monotonic()
        if now - self.last >= self.interval:
            self.last = now
            print(f"{self.label}: {what} ({now - self.start:.0f} s)", file=sys.stderr, flush=True)
