"""The HTTP endpoint: ``prometheus_client``'s WSGI app for a :class:`~flightsvc.stats.ServiceStats`
on a threaded ``wsgiref`` server (:class:`PrometheusServer`, :func:`serve_prometheus`), with any
other WSGI apps mounted beside ``/metrics`` at their own path prefixes (the video preview)."""

from __future__ import annotations

import asyncio
import logging
import socket
import threading
from collections.abc import Callable, Iterable, Mapping
from socketserver import TCPServer, ThreadingMixIn
from types import TracebackType
from typing import Any, Final, Self
from wsgiref.simple_server import WSGIRequestHandler, WSGIServer

from prometheus_client import make_wsgi_app
from prometheus_client.exposition import CONTENT_TYPE_PLAIN_0_0_4

from flightsvc.stats.endpoint import MetricsEndpoint
from flightsvc.stats.registry import ServiceStats

__all__ = ["CONTENT_TYPE", "DEFAULT_HOST", "PrometheusServer", "WsgiApp", "serve_prometheus"]

WsgiApp = Callable[[dict[str, Any], Callable[..., Any]], Iterable[bytes]]
"""A WSGI application (PEP 3333)."""

log = logging.getLogger("flightsvc.stats")  # the package's logger, as before the split into modules


CONTENT_TYPE: Final = CONTENT_TYPE_PLAIN_0_0_4
"""What a plain ``GET /metrics`` answers with (``text/plain; version=0.0.4; charset=utf-8``)."""
DEFAULT_HOST: Final = "127.0.0.1"
"""Where :func:`serve_prometheus` listens when given no host (``""``): loopback, never every interface."""


class _Handler(WSGIRequestHandler):
    """``wsgiref``'s handler with the server's socket timeout and its log at debug level."""

    def setup(self) -> None:
        if isinstance(self.server, _Server):
            self.request.settimeout(self.server.client_timeout_s)
        super().setup()

    def log_message(self, format: str, *args: Any) -> None:
        log.debug("metrics client %s: %s", self.address_string(), format % args)


class _Server(ThreadingMixIn, WSGIServer):
    """A daemon thread per connection, at most ``max_clients`` at once (more are closed unanswered)."""

    daemon_threads = True

    def __init__(self, address: tuple[str, int], family: socket.AddressFamily, timeout_s: float,
                 max_clients: int) -> None:
        self.address_family = family
        self.client_timeout_s = timeout_s
        self._slots = threading.BoundedSemaphore(max_clients)
        super().__init__(address, _Handler)

    def server_bind(self) -> None:  # HTTPServer's, without its reverse DNS lookup of the address
        TCPServer.server_bind(self)
        self.server_name, self.server_port = str(self.server_address[0]), int(self.server_address[1])
        self.setup_environ()

    def verify_request(self, *_: Any) -> bool:
        return self._slots.acquire(blocking=False)

    def process_request_thread(self, *args: Any) -> None:
        try:
            super().process_request_thread(*args)
        finally:
            self._slots.release()

    def handle_error(self, _request: object, client_address: Any) -> None:
        # called in the handler's except block: a client that timed out or went away
        log.debug("metrics client %s dropped", client_address, exc_info=True)  # noqa: LOG014


def _mounted(default: WsgiApp, apps: Mapping[str, WsgiApp]) -> WsgiApp:
    """``default``, except for a path at or under one of ``apps``' prefixes (``/preview``,
    ``/preview/...``), which goes to that app."""
    if not apps:
        return default

    def app(environ: dict[str, Any], start_response: Callable[..., Any]) -> Iterable[bytes]:
        path = str(environ.get("PATH_INFO", ""))
        for prefix, mounted in apps.items():
            if path == prefix or path.startswith(prefix + "/"):
                return mounted(environ, start_response)
        return default(environ, start_response)

    return app


class PrometheusServer:
    """``GET /metrics`` → :attr:`ServiceStats.registry`, answered by ``prometheus_client.make_wsgi_app``
    (any path but ``/favicon.ico``; other methods than GET/OPTIONS get 405; OpenMetrics or gzip
    when the scraper asks for them).

    Use as an async context manager: entering binds (an ``OSError`` if it cannot: the flag was
    asked for, so that is a start-up error) and serves on a daemon thread per connection; leaving
    stops listening. A client silent for ``timeout_s`` is dropped; connections past
    ``max_clients`` at once are closed unanswered. ``apps`` are served beside ``/metrics`` at
    their path prefixes (``{"/preview": app}``).
    """

    def __init__(self, stats: ServiceStats, host: str, port: int, *, timeout_s: float = 5.0,
                 max_clients: int = 8, apps: Mapping[str, WsgiApp] | None = None) -> None:
        if not 0 <= port <= 65535:
            raise ValueError(f"port must be 0..65535, got {port}")
        if not timeout_s > 0 or max_clients < 1:
            raise ValueError("timeout_s must be > 0 and max_clients >= 1")
        self._stats = stats
        self._host = host or DEFAULT_HOST
        self._port = port
        self._timeout_s = timeout_s
        self._max_clients = max_clients
        self._apps = dict(apps or {})
        if any(not p.startswith("/") or p.endswith("/") or p == "/metrics" for p in self._apps):
            raise ValueError(f"mount prefixes look like /name (not /metrics), got {sorted(self._apps)}")
        self._server: _Server | None = None

    @property
    def port(self) -> int:
        """The bound port (the real one when 0 was asked for)."""
        return int(self._listening().server_address[1])

    @property
    def host(self) -> str:
        """The bound address (:data:`DEFAULT_HOST` when the host given was empty)."""
        return str(self._listening().server_address[0])

    def _listening(self) -> _Server:
        if self._server is None:
            raise RuntimeError("the metrics server is not listening")
        return self._server

    async def __aenter__(self) -> Self:
        loop = asyncio.get_running_loop()
        family, *_, address = (await loop.getaddrinfo(self._host, self._port, type=socket.SOCK_STREAM,
                                                      flags=socket.AI_PASSIVE))[0]
        server = _Server((str(address[0]), self._port), family, self._timeout_s, self._max_clients)
        server.set_app(_mounted(make_wsgi_app(self._stats.registry), self._apps))
        self._stats._serve_on(loop, self._timeout_s)
        self._server = server
        threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1},
                         name=f"metrics-{self.port}", daemon=True).start()
        log.info("Prometheus metrics on http://%s/metrics", MetricsEndpoint(self._host, self.port))
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        server, self._server = self._server, None
        if server is None:
            return
        try:
            await asyncio.to_thread(server.shutdown)  # the loop keeps running scrapes' collectors
        finally:
            server.server_close()
            self._stats._serve_on(None)


def serve_prometheus(stats: ServiceStats, host: str, port: int, *, timeout_s: float = 5.0,
                     max_clients: int = 8, apps: Mapping[str, WsgiApp] | None = None) -> PrometheusServer:
    """The Prometheus endpoint for ``stats`` on ``host:port`` (0 = a free port; an empty host is
    :data:`DEFAULT_HOST`, loopback), to enter::

        async with serve_prometheus(stats, endpoint.host, endpoint.port) as metrics:
            log.info("scrape http://%s:%d/metrics", endpoint.host, metrics.port)
            ...  # run the service
    """
    return PrometheusServer(stats, host, port, timeout_s=timeout_s, max_clients=max_clients, apps=apps)
