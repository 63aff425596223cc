"""A local Bokeh server for one page, running in a background thread.

:class:`PageServer` binds ``127.0.0.1`` (a free port unless one is given), serves the page made
by ``make_document(doc)`` for every browser session at ``/``, and serves BokehJS from the
installed bokeh package (the server's ``/static`` route: ``resources="server"``), so the page
loads nothing from any other host. It opens no browser.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from collections.abc import Callable
from typing import Any

from rxspike.web import require_bokeh

__all__ = ["PageServer"]


class PageServer:
    """Serve ``make_document`` at ``http://127.0.0.1:<port>/`` from a background thread.

    Args:
        make_document: Called with each new session's Bokeh document (in the server's thread).
        port: TCP port; None or 0 picks a free one.
        on_session_end: Called with the document when its session ends (its page was closed
            and the session expired: about a second later).

    Attributes:
        port: The bound port; url: the page's address.

    Raises:
        OSError: the port cannot be bound (e.g. in use).
    """

    def __init__(
        self,
        make_document: Callable[[Any], None],
        port: int | None = None,
        on_session_end: Callable[[Any], None] | None = None,
    ) -> None:
        require_bokeh()
        from bokeh.server.util import bind_sockets

        self._make = make_document
        self._on_end = on_session_end
        self._sockets, self.port = bind_sockets("127.0.0.1", int(port or 0))
        self.url = f"http://127.0.0.1:{self.port}/"
        self._ready = threading.Event()
        self._failure: BaseException | None = None
        self._loop: Any = None
        self._server: Any = None
        self._thread = threading.Thread(target=self._serve, name="rxspike-web", daemon=True)
        self._thread.start()
        self._ready.wait()
        if self._failure is not None:
            raise self._failure

    def _document(self, doc: Any) -> None:
        if self._on_end is not None:
            doc.on_session_destroyed(lambda _context: self._on_end(doc))
        self._make(doc)

    def _serve(self) -> None:
        try:
            from bokeh.application import Application
            from bokeh.application.handlers.function import FunctionHandler
            from bokeh.server.server import BaseServer
            from bokeh.server.tornado import BokehTornado
            from bokeh.settings import settings
            from tornado.httpserver import HTTPServer
            from tornado.ioloop import IOLoop

            settings.resources.set_value("server")  # BokehJS from this server, never a CDN
            logging.getLogger("bokeh").setLevel(logging.WARNING)
            asyncio.set_event_loop(asyncio.new_event_loop())
            self._loop = IOLoop.current()
            app = BokehTornado(
                {"/": Application(FunctionHandler(self._document))},
                extra_websocket_origins=[f"127.0.0.1:{self.port}", f"localhost:{self.port}"],
                absolute_url=self.url,
                check_unused_sessions_milliseconds=500,
                unused_session_lifetime_milliseconds=500,
                keep_alive_milliseconds=5000,
            )
            http = HTTPServer(app)
            http.add_sockets(self._sockets)
            self._server = BaseServer(self._loop, app, http)
            self._server.start()
        except BaseException as exc:
            self._failure = exc
            self._ready.set()
            return
        self._ready.set()
        self._loop.start()

    def stop(self) -> None:
        """Stop serving and end the thread (idempotent)."""
        if self._loop is None or not self._thread.is_alive():
            return

        def shut() -> None:
            try:
                self._server.stop(wait=False)
                self._server.unlisten()
            finally:
                self._loop.stop()

        self._loop.add_callback(shut)
        self._thread.join(timeout=10)

    def __enter__(self) -> PageServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
