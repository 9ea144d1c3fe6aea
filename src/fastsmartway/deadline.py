"""A request's total deadline on every socket read and write, header phase included.

httpx's timeouts are per operation: a server that sends its headers (or its body) one byte at a
time never trips a read timeout, so a request bounded only by them can last as long as the
server likes. This module wraps the network streams of an ``httpx.Client``'s connection pools so
that each read, write and connect waits at most until the deadline of the request the calling
thread is making (:func:`reads_until`), and fails with the transport's own timeout error after
it (docs/failures.md, "Deadlines").

httpx has no public hook for a network backend: :func:`install` sets the one attribute
httpcore's connection pools keep it in (``_network_backend``, httpcore 1.x), feature-detected.
Where a transport has no such pool (a mock transport, a future httpcore), it says so and the
caller's per-chunk deadline checks are what remain.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterable, Iterator
from typing import Any

import httpcore
import httpx

__all__ = ["install", "reads_until"]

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


def install(client: httpx.Client) -> bool:
    """Put the deadline on every connection pool of ``client`` (its transport and its proxy
    mounts); True when every one of them took it, False when one has no network backend to
    wrap (its requests keep only the per-operation timeouts and the caller's checks)."""
    transports = [getattr(client, "_transport", None), *getattr(client, "_mounts", {}).values()]
    complete = True
    for transport in transports:
        if transport is None:
            continue
        pool = getattr(transport, "_pool", None)
        backend = getattr(pool, "_network_backend", None)
        if isinstance(backend, _Backend):
            continue
        if not isinstance(backend, httpcore.NetworkBackend):
            complete = False
            continue
        pool._network_backend = _Backend(backend)  # type: ignore[union-attr]
    return complete
