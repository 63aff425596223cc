"""A run in the browser: the live view of ``rxspike demo --web`` and the replay of
``rxspike trace view``, drawn with Bokeh (the ``web`` extra: ``pip install rxspike[web]``).

* :mod:`rxspike.web.feed`: frames of a running episode, built from its streams, the open pages
  and the pause / step / resume controls (no Bokeh import);
* :mod:`rxspike.web.page`: the page (Bokeh models);
* :mod:`rxspike.web.replay`: the frames of a recorded trace;
* :mod:`rxspike.web.server`: a local Bokeh server in a background thread.

Bokeh's own JavaScript and CSS come from the installed package through the server's static
route; the page loads nothing from any other host. The application brings its scene (the
Mountain Car's hill and car: :mod:`rxspike.mountain_car.web`).
"""

from __future__ import annotations

__all__ = ["require_bokeh"]


def require_bokeh() -> None:
    """Raise ImportError with the install hint when Bokeh (the ``web`` extra) is missing."""
    try:
        import bokeh  # noqa: F401
    except ImportError as exc:
        raise ImportError(
            "the web view needs Bokeh: pip install 'rxspike[web]' (or pip install bokeh)"
        ) from exc
