"""A request's total deadline on every socket read and write, header phase included.

httpx's timeouts are per operation: a server that sends its headers (or its body) one byte at a
time never trips a read timeout, so a request bounded only by them can last as long as the
server likes. This module wraps the network streams of an ``httpx.Client``'s connection pools so
that each read, write and connect waits at most until the deadline of the request the calling
thread is making (:func:`reads_until`), and fails with the transport's own timeout error after
it (docs/failures.md, "Deadlines").

The client's own transport is built through public constructors (:class:`DeadlineTransport`:
an ``httpcore.ConnectionPool`` given a wrapping ``network_backend``, handed to ``httpx.Client``
as its ``transport``). An ``http_client`` the caller passes in is used as it is: its requests
keep its own per-operation timeouts and the client's per-chunk deadline checks (a body or a
stream read chunk by chunk ends at the deadline), but a server trickling its headers is bounded
only by that client's read timeout (docs/failures.md, "Deadlines").
"""

from __future__ import annotations

import contextlib
import threading
import time
import urllib.request
from collections.abc import Iterable, Iterator
from typing import Any

import httpcore
import httpx

__all__ = ["DeadlineTransport", "deadline_client", "reads_until"]

_local = threading.local()


@contextlib.contextmanager
def reads_until(deadline: float | None) -> Iterator[None]:
    """Within the block, this thread's socket operations end by ``deadline`` (``time.monotonic``
    seconds; None: only the per-operation timeouts)."""
    previous = getattr(_local, "deadline", None)
    _local.deadline = deadline
    try:
        yield
    finally:
        _local.deadline = previous


def _clip(timeout: float | None, error: type[Exception]) -> float | None:
    deadline: float | None = getattr(_local, "deadline", None)
    if deadline is None:
        return timeout
    left = deadline - time.monotonic()
    if left <= 0:
        raise error("the request's total deadline passed")
    return left if timeout is None else min(timeout, left)


class _Stream(httpcore.NetworkStream):
    def __init__(self, stream: httpcore.NetworkStream) -> None:
        self._stream = stream

    def read(self, max_bytes: int, timeout: float | None = None) -> bytes:
        return self._stream.read(max_bytes, _clip(timeout, httpcore.ReadTimeout))

    def write(self, buffer: bytes, timeout: float | None = None) -> None:
        self._stream.write(buffer, _clip(timeout, httpcore.WriteTimeout))

    def close(self) -> None:
        self._stream.close()

    def start_tls(
        self, ssl_context: Any, server_hostname: str | None = None, timeout: float | None = None
    ) -> httpcore.NetworkStream:
        clipped = _clip(timeout, httpcore.ConnectTimeout)
        return _Stream(self._stream.start_tls(ssl_context, server_hostname, clipped))

    def get_extra_info(self, info: str) -> Any:
        return self._stream.get_extra_info(info)


class _Backend(httpcore.NetworkBackend):
    def __init__(self, backend: httpcore.NetworkBackend) -> None:
        self.wrapped = backend

    def connect_tcp(
        self,
        host: str,
        port: int,
        timeout: float | None = None,
        local_address: str | None = None,
        socket_options: Iterable[Any] | None = None,
    ) -> httpcore.NetworkStream:
        clipped = _clip(timeout, httpcore.ConnectTimeout)
        return _Stream(self.wrapped.connect_tcp(host, port, clipped, local_address, socket_options))

    def connect_unix_socket(
        self, path: str, timeout: float | None = None, socket_options: Iterable[Any] | None = None
    ) -> httpcore.NetworkStream:
        clipped = _clip(timeout, httpcore.ConnectTimeout)
        return _Stream(self.wrapped.connect_unix_socket(path, clipped, socket_options))

    def sleep(self, seconds: float) -> None:
        self.wrapped.sleep(seconds)


_HTTPCORE_ERRORS: tuple[tuple[type[Exception], type[httpx.HTTPError]], ...] = (
    (httpcore.ConnectTimeout, httpx.ConnectTimeout),
    (httpcore.ReadTimeout, httpx.ReadTimeout),
    (httpcore.WriteTimeout, httpx.WriteTimeout),
    (httpcore.PoolTimeout, httpx.PoolTimeout),
    (httpcore.TimeoutException, httpx.TimeoutException),
    (httpcore.ConnectError, httpx.ConnectError),
    (httpcore.ReadError, httpx.ReadError),
    (httpcore.WriteError, httpx.WriteError),
    (httpcore.NetworkError, httpx.NetworkError),
    (httpcore.ProxyError, httpx.ProxyError),
    (httpcore.UnsupportedProtocol, httpx.UnsupportedProtocol),
    (httpcore.RemoteProtocolError, httpx.RemoteProtocolError),
    (httpcore.LocalProtocolError, httpx.LocalProtocolError),
    (httpcore.ProtocolError, httpx.ProtocolError),
)
"""httpcore's errors as httpx's (the most specific first), as httpx's own transport maps them."""


@contextlib.contextmanager
def _as_httpx() -> Iterator[None]:
    """httpcore's errors raised as httpx's (what the client catches); any other goes on."""
    try:
        yield
    except Exception as err:
        ours = next((o for theirs, o in _HTTPCORE_ERRORS if isinstance(err, theirs)), None)
        if ours is None:
            raise
        raise ours(str(err)) from err


class _Body(httpx.SyncByteStream):
    def __init__(self, stream: Iterable[bytes]) -> None:
        self._stream = stream

    def __iter__(self) -> Iterator[bytes]:
        with _as_httpx():
            yield from self._stream

    def close(self) -> None:
        close = getattr(self._stream, "close", None)
        if callable(close):
            close()


def _core_url(url: httpx.URL) -> httpcore.URL:
    return httpcore.URL(scheme=url.raw_scheme, host=url.raw_host, port=url.port,
                        target=url.raw_path)  # fmt: skip


class DeadlineTransport(httpx.BaseTransport):
    """An ``httpx`` transport whose every socket read, write and connect ends by the deadline of
    the request the calling thread is making (:func:`reads_until`), built through public
    constructors: an ``httpcore.ConnectionPool`` (or ``httpcore.HTTPProxy``) given a wrapping
    ``network_backend``. Proxies come from the environment (``HTTP(S)_PROXY``, ``NO_PROXY``,
    through :mod:`urllib.request`'s own reading of them) unless ``trust_env`` is False; TLS
    verification uses httpx's default context (``SSL_CERT_FILE`` honoured).

    Use it as ``httpx.Client(transport=DeadlineTransport(), trust_env=False)``: httpx's own
    environment proxies would be transports without the deadline, so the client leaves them to
    this one.
    """

    def __init__(self, *, trust_env: bool = True, limits: httpx.Limits | None = None) -> None:
        limits = httpx.Limits() if limits is None else limits
        self._ssl = httpx.create_ssl_context(trust_env=trust_env)
        self._trust_env = trust_env
        self._pool_args: dict[str, Any] = {
            "ssl_context": self._ssl,
            "max_connections": limits.max_connections,
            "max_keepalive_connections": limits.max_keepalive_connections,
            "keepalive_expiry": limits.keepalive_expiry,
            "network_backend": _Backend(httpcore.SyncBackend()),
        }
        self._direct = httpcore.ConnectionPool(**self._pool_args)
        self._proxies: dict[str, httpcore.HTTPProxy] = {}
        self._lock = threading.Lock()

    def _pool_for(self, url: httpx.URL) -> httpcore.ConnectionPool | httpcore.HTTPProxy:
        if not self._trust_env:
            return self._direct
        proxies = urllib.request.getproxies_environment()
        proxy = proxies.get(url.scheme)
        if not proxy or urllib.request.proxy_bypass(url.host):
            return self._direct
        with self._lock:
            if proxy not in self._proxies:
                proxy_url = httpx.URL(proxy if "://" in proxy else f"http://{proxy}")
                self._proxies[proxy] = httpcore.HTTPProxy(
                    proxy_url=_core_url(proxy_url), **self._pool_args
                )
            return self._proxies[proxy]

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        assert isinstance(request.stream, httpx.SyncByteStream)
        core = httpcore.Request(
            method=request.method, url=_core_url(request.url), headers=request.headers.raw,
            content=request.stream, extensions=request.extensions,
        )  # fmt: skip
        with _as_httpx():
            response = self._pool_for(request.url).handle_request(core)
        assert isinstance(response.stream, Iterable)
        return httpx.Response(status_code=response.status, headers=response.headers,
                              stream=_Body(response.stream), extensions=response.extensions)  # fmt: skip

    def close(self) -> None:
        self._direct.close()
        with self._lock:
            for pool in self._proxies.values():
                pool.close()
            self._proxies.clear()


def deadline_client(timeout: httpx.Timeout) -> httpx.Client:
    """An ``httpx.Client`` whose requests keep the total deadline on every socket operation."""
    return httpx.Client(transport=DeadlineTransport(), timeout=timeout, trust_env=False)
