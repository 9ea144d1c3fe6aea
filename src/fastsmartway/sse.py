"""A streamed Chat Completions reply read as server-sent events, and the request's total
deadline on the reads of a response (``docs/failures.md``, "Deadlines").

Every read of a response is checked against the request's deadline and the byte limit chunk by
chunk, before a line is assembled; the events are decoded and judged by :mod:`fastsmartway.wire`.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from typing import Any

import httpx

from . import deadline, wire
from .errors import BadResponseError, MLLMConnectionError, MLLMError, MLLMTimeoutError
from .protocols import Completion, Usage
from .wire import Redactor, RequestSettings

__all__ = ["DeadlinePassedError", "SSEStream", "deadline_errors", "read_body"]


class DeadlinePassedError(Exception):
    """The request's total deadline passed while reading the response (the client turns it
    into an ``MLLMTimeoutError`` naming the URL)."""


@contextlib.contextmanager
def deadline_errors(until: float) -> Iterator[None]:
    """Socket operations within the block end by ``until``; a timeout after it is the total
    deadline's (:class:`DeadlinePassedError`), one before it a per-operation timeout."""
    try:
        with deadline.reads_until(until):
            yield
    except httpx.TimeoutException:
        if time.monotonic() >= until:
            raise DeadlinePassedError from None
        raise


def read_body(response: httpx.Response, until: float, max_bytes: int, url: str) -> str:
    """The whole body of ``response`` as text, read chunk by chunk within ``until`` and
    ``max_bytes``.

    Raises:
        DeadlinePassedError: the deadline passed during the read.
        BadResponseError: the body is over ``max_bytes`` (read no further).
    """
    chunks: list[bytes] = []
    size = 0
    for chunk in response.iter_bytes():
        size += len(chunk)
        if size > max_bytes:
            raise BadResponseError(
                f"the response from {url} is over max_response_bytes={max_bytes}; read no further"
            )
        chunks.append(chunk)
        if time.monotonic() > until:
            raise DeadlinePassedError
    if time.monotonic() > until:
        raise DeadlinePassedError
    return b"".join(chunks).decode(response.encoding or "utf-8", errors="replace")


class SSEStream:
    """An open streaming response: iterate for text deltas (server-sent events, decoded and
    judged by :mod:`fastsmartway.wire`)."""

    def __init__(
        self,
        manager: Any,
        response: httpx.Response,
        deadline: float,
        settings: RequestSettings,
        redact: Redactor,
        url: str,
        limits: tuple[float, int],
        on_finished: Callable[[Completion], Any],
    ) -> None:
        self._manager = manager
        self._response = response
        self._deadline = deadline
        self._settings = settings
        self._redact = redact
        self._url = url
        self._timeout_s, self._max_bytes = limits
        self._on_finished = on_finished
        self._parts: list[str] = []
        self._completion: Completion | None = None
        self._started = False
        self._closed = False

    def __iter__(self) -> Iterator[str]:
        if self._started:
            raise MLLMError("a reply stream can be iterated once")
        self._started = True
        last = wire.StreamEvent()
        model: str | None = None
        usage: Usage | None = None
        finish: str | None = None
        usage_note: str | None = None
        try:
            for event in self._events():
                model, usage = event.model or model, event.usage or usage
                usage_note = event.usage_problem or usage_note
                finish = event.finish or finish
                last = event
                if event.done:
                    break
                if event.text:
                    self._parts.append(event.text)
                    yield event.text
        except httpx.TimeoutException as err:
            if time.monotonic() >= self._deadline:
                raise MLLMTimeoutError(
                    f"the stream from {self._url} took longer than timeout_s={self._timeout_s:g} "
                    f"s, after {len(''.join(self._parts))} characters"
                ) from None
            raise MLLMTimeoutError(
                f"the stream from {self._url} stalled after {len(''.join(self._parts))} "
                f"characters ({type(err).__name__})"
            ) from None
        except httpx.TransportError as err:
            raise MLLMConnectionError(
                f"the stream from {self._url} was cut off after "
                f"{len(''.join(self._parts))} characters ({type(err).__name__})"
            ) from None
        finally:
            self.close()
        if not last.done and finish is None:
            raise MLLMConnectionError(
                f"the stream from {self._url} ended without finishing, after "
                f"{len(''.join(self._parts))} characters"
            )
        self._completion = wire.stream_completion(
            "".join(self._parts), model, usage, finish, self._settings, self._redact, usage_note
        )
        self._on_finished(self._completion)

    def _lines(self) -> Iterator[str]:
        """The stream's lines, checked against the deadline and the byte limit on every chunk
        read (a server trickling bytes without a newline, or sending one 400 MB line, is
        stopped before the line is assembled)."""
        pending: list[str] = []
        size = 0
        chunks = self._response.iter_text()
        while True:
            with deadline.reads_until(self._deadline):  # every read, in whichever thread
                chunk = next(chunks, None)
            if chunk is None:
                break
            if time.monotonic() > self._deadline:
                raise MLLMTimeoutError(
                    f"the stream from {self._url} took longer than timeout_s={self._timeout_s:g} s"
                )
            size += len(chunk)
            if size > self._max_bytes:
                raise BadResponseError(
                    f"the stream from {self._url} is over max_response_bytes={self._max_bytes}; "
                    "read no further"
                )
            parts = chunk.split("\n")
            pending.append(parts[0])
            if len(parts) == 1:
                continue  # no line end yet: the piece waits (each character is looked at once)
            yield "".join(pending).rstrip("\r")
            for line in parts[1:-1]:
                yield line.rstrip("\r")
            pending = [parts[-1]]
        if "".join(pending):
            yield "".join(pending).rstrip("\r")

    def _events(self) -> Iterator[wire.StreamEvent]:
        decoder = wire.SSEDecoder()
        for line in self._lines():
            data = decoder.line(line)
            if data is not None:
                yield wire.stream_event(data, self._url, self._redact)
        data = decoder.end()
        if data is not None:
            yield wire.stream_event(data, self._url, self._redact)

    @property
    def completion(self) -> Completion:
        """The whole reply, once the iteration has ended."""
        if self._completion is None:
            raise MLLMError("the stream has not finished: iterate it to the end first")
        return self._completion

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._manager.__exit__(None, None, None)
