"""An OpenAI-compatible Chat Completions client over httpx (OpenAI, Azure OpenAI, vLLM,
SGLang, Ollama, LM Studio), implementing the :class:`~fastsmartway.MLLM` protocol.

All IO goes through one injected or owned ``httpx.Client`` (connection
pooling; thread-safe). The API key lives in a private holder whose ``repr``
is a mask; it is added to request headers only, and every excerpt of a
server's body that reaches an exception is redacted.
"""

from __future__ import annotations

import base64
import functools
import logging
import os
import random
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

import httpx

from . import _checks, deadline, wire
from .chat import Prompt
from .errors import (
    InvalidInputError,
    MLLMConnectionError,
    MLLMError,
    MLLMTimeoutError,
    RateLimitError,
    RequestRejectedError,
    RetriesExhaustedError,
    ServerError,
)
from .protocols import Completion, Usage
from .ratelimit import RateLimiter
from .sse import DeadlinePassedError, SSEStream, deadline_errors, read_body
from .wire import Detail, Redactor, RequestSettings, ResponseFormat

__all__ = ["ENVIRONMENT", "OpenAIChat", "RetryPolicy"]

log = logging.getLogger("fastsmartway.client")

_T = TypeVar("_T")

ENVIRONMENT = {
    "FASTSMARTWAY_MODEL": "model name (for Azure: the deployment name)",
    "OPENAI_API_KEY": "API key (Authorization: Bearer); optional for local servers",
    "OPENAI_BASE_URL": "base URL, e.g. https://api.openai.com/v1 or http://localhost:8000/v1",
    "AZURE_OPENAI_API_KEY": "Azure key (api-key header); selects Azure mode with AZURE_OPENAI_ENDPOINT",
    "AZURE_OPENAI_ENDPOINT": "Azure resource endpoint, e.g. https://my-resource.openai.azure.com",
    "OPENAI_API_VERSION": "Azure api-version query parameter (default 2024-10-21)",
    "FASTSMARTWAY_RESPONSE_FORMAT": "json_schema (default), json_object or none",
    "FASTSMARTWAY_IMAGE_DETAIL": "low (default), high or auto",
    "FASTSMARTWAY_MAX_TOKENS": "completion token limit (default 1024)",
    "FASTSMARTWAY_TIMEOUT_S": "total deadline of one request in seconds, finite (default 120)",
    "FASTSMARTWAY_MAX_RETRIES": "retries after the first attempt (default 4)",
    "FASTSMARTWAY_STREAM": "1/true/on: stream replies (early action); 0/false/off: whole replies",
}
"""The environment variables :meth:`OpenAIChat.from_env` reads, and what each means."""

DEFAULT_AZURE_API_VERSION = "2024-10-21"


def _without_credentials(url: str) -> tuple[str, _Secret, tuple[str, ...]]:
    """``url`` without ``user:password@`` (and its trailing slash), the HTTP Basic credentials
    it carried, and the strings to redact. URL credentials are sent as a header, never kept in
    the URL, so they are in no repr, message, trace or log line (httpx's request line too)."""
    from urllib.parse import unquote, urlsplit, urlunsplit

    parts = urlsplit(url)
    if parts.username is None:
        return url.rstrip("/"), _Secret(None), ()
    netloc = (parts.hostname or "") + (f":{parts.port}" if parts.port else "")
    user = unquote(parts.username)
    password = "" if parts.password is None else unquote(parts.password)
    basic = base64.b64encode(f"{user}:{password}".encode()).decode()
    bare = urlunsplit(parts._replace(netloc=netloc)).rstrip("/")
    return bare, _Secret(basic), tuple(x for x in (password, user) if x)


def _switch(variable: str, raw: str) -> bool:
    """An on/off environment variable."""
    value = raw.strip().lower()
    if value in ("1", "true", "yes", "on"):
        return True
    if value in ("0", "false", "no", "off"):
        return False
    raise InvalidInputError(f"{variable}: expected 1/true/on or 0/false/off, got {raw!r}")


def _env_settings(env: Mapping[str, str]) -> dict[str, Any]:
    """The client's keyword arguments the environment sets (:data:`ENVIRONMENT`), the model
    included when ``FASTSMARTWAY_MODEL`` names one.

    Raises:
        InvalidInputError: a malformed number or switch.
    """
    kwargs: dict[str, Any] = {}
    if env.get("AZURE_OPENAI_ENDPOINT"):
        kwargs.update(
            azure=True,
            base_url=env["AZURE_OPENAI_ENDPOINT"],
            api_key=env.get("AZURE_OPENAI_API_KEY") or env.get("OPENAI_API_KEY"),
            api_version=env.get("OPENAI_API_VERSION", DEFAULT_AZURE_API_VERSION),
        )
    else:
        if env.get("OPENAI_BASE_URL"):
            kwargs["base_url"] = env["OPENAI_BASE_URL"]
        if env.get("OPENAI_API_KEY"):
            kwargs["api_key"] = env["OPENAI_API_KEY"]
    for variable, name, kind in (
        ("FASTSMARTWAY_RESPONSE_FORMAT", "response_format", str),
        ("FASTSMARTWAY_IMAGE_DETAIL", "detail", str),
        ("FASTSMARTWAY_MAX_TOKENS", "max_tokens", int),
        ("FASTSMARTWAY_TIMEOUT_S", "timeout_s", float),
    ):
        if env.get(variable):
            try:
                kwargs[name] = kind(env[variable])
            except ValueError as err:
                raise InvalidInputError(
                    f"{variable}: expected a {kind.__name__}, got {env[variable]!r}"
                ) from err
    if env.get("FASTSMARTWAY_MAX_RETRIES"):
        raw = env["FASTSMARTWAY_MAX_RETRIES"]
        try:
            retries = int(raw)
        except ValueError:
            retries = -1
        if retries < 0:
            raise InvalidInputError(
                f"FASTSMARTWAY_MAX_RETRIES: expected a whole number of retries >= 0, got {raw!r}"
            )
        kwargs["retry"] = RetryPolicy(max_retries=retries)
    if env.get("FASTSMARTWAY_STREAM"):
        kwargs["stream"] = _switch("FASTSMARTWAY_STREAM", env["FASTSMARTWAY_STREAM"])
    if env.get("FASTSMARTWAY_MODEL"):
        kwargs["model"] = env["FASTSMARTWAY_MODEL"]
    return kwargs


class _Secret:
    """Holds the API key; shows only a mask."""

    __slots__ = ("_value",)

    def __init__(self, value: str | None) -> None:
        self._value = value or None

    def reveal(self) -> str | None:
        return self._value

    def __repr__(self) -> str:
        return "'***'" if self._value else "None"

    __str__ = __repr__

    def __reduce__(self) -> Any:
        raise TypeError("an API key holder cannot be pickled")


@dataclass(frozen=True, slots=True)
class RetryPolicy:
    """When and how long to wait before retrying.

    Attributes:
        max_retries: retries after the first attempt (0: no retry).
        base_delay_s: the first backoff; doubled each retry.
        max_delay_s: cap on one backoff.
        max_retry_after_s: cap on a server's Retry-After.
        jitter: backoffs are drawn uniformly from ``[(1 - jitter) * d, d]``.
    """

    max_retries: int = 4
    base_delay_s: float = 1.0
    max_delay_s: float = 30.0
    max_retry_after_s: float = 60.0
    jitter: float = 0.5

    def __post_init__(self) -> None:
        _checks.integer("RetryPolicy.max_retries", self.max_retries, 0)
        for name in ("base_delay_s", "max_delay_s", "max_retry_after_s"):
            _checks.non_negative(f"RetryPolicy.{name}", getattr(self, name), "seconds")
        _checks.in_range("RetryPolicy.jitter", self.jitter, 0.0, 1.0)

    def backoff(self, retry: int, rng: random.Random) -> float:
        """Seconds to wait before retry number ``retry`` (1-based), without a Retry-After."""
        delay = min(self.max_delay_s, self.base_delay_s * 2.0 ** (retry - 1))
        return delay * (1.0 - self.jitter * rng.random())


class OpenAIChat:
    """Chat Completions client implementing :class:`~fastsmartway.MLLM`.

    Args:
        model: the model name (OpenAI, vLLM, Ollama) or, in Azure mode, the deployment.
        base_url: the API root, ending in ``/v1`` for OpenAI-style servers; the
            resource endpoint in Azure mode.
        api_key: the key; None for local servers that need none.
        azure: Azure OpenAI mode: ``{base_url}/openai/deployments/{model}/chat/completions``
            with ``?api-version=`` and an ``api-key`` header.
        api_version: Azure's api-version.
        temperature: sampling temperature (0 by default, as Open-Nav runs; the paper does
            not state one).
        max_tokens: completion token limit (sent as ``max_tokens``).
        seed: sent when given (OpenAI and vLLM honour it).
        response_format: ``"json_schema"`` (strict structured output from the
            decision's schema), ``"json_object"`` (JSON mode) or ``"none"``.
        detail: the ``image_url.detail`` of every image (low / high / auto).
        jpeg_quality: quality of encoded RGB arrays (JPEG bytes pass untouched).
        max_image_side_px: downscale arrays whose longer side exceeds this.
        connect_timeout_s, read_timeout_s: per request: connecting, and the
            longest wait for the next bytes of the response.
        timeout_s: the total deadline of one request, from sending it to the
            last byte of the response (a server trickling bytes cannot hold a
            call longer); each retry has its own.
        max_response_bytes: a response body larger than this is a
            :class:`~fastsmartway.BadResponseError` (read no further).
        retry: the retry policy.
        http_client: an ``httpx.Client`` to use (proxies, tests); by default the
            client makes and owns one.
        sleep: the function that waits between retries (tests inject a fake).
        rng: the random source of the jitter.
        stream: read every reply as server-sent events (``complete`` then
            consumes the stream); :meth:`stream` is there either way.

    Raises:
        InvalidInputError: on a bad setting.
    """

    def __init__(
        self,
        model: str,
        *,
        base_url: str = "https://api.openai.com/v1",
        api_key: str | None = None,
        azure: bool = False,
        api_version: str = DEFAULT_AZURE_API_VERSION,
        temperature: float = 0.0,
        max_tokens: int = 1024,
        seed: int | None = None,
        response_format: ResponseFormat = "json_schema",
        detail: Detail = "low",
        jpeg_quality: int = 85,
        max_image_side_px: int | None = None,
        connect_timeout_s: float = 10.0,
        read_timeout_s: float = 60.0,
        timeout_s: float = 120.0,
        max_response_bytes: int = 8 * 1024 * 1024,
        retry: RetryPolicy | None = None,
        http_client: httpx.Client | None = None,
        sleep: Callable[[float], None] = time.sleep,
        rng: random.Random | None = None,
        stream: bool = False,
    ) -> None:
        self.settings = RequestSettings(
            model, azure, temperature, max_tokens, seed, response_format, detail,
            jpeg_quality, max_image_side_px,
        )  # fmt: skip
        if not isinstance(base_url, str) or not base_url.startswith(("http://", "https://")):
            raise InvalidInputError(f"base_url: expected an http(s) URL, got {base_url!r}")
        for name, value in (
            ("connect_timeout_s", connect_timeout_s),
            ("read_timeout_s", read_timeout_s),
            ("timeout_s", timeout_s),
        ):
            _checks.positive(name, value)
        _checks.integer("max_response_bytes", max_response_bytes, 1024)
        if retry is not None and not isinstance(retry, RetryPolicy):
            raise InvalidInputError(f"retry: expected a RetryPolicy, got {type(retry).__name__}")
        self.base_url, self._basic, hidden = _without_credentials(base_url)
        self.api_version = api_version
        self.retry = RetryPolicy() if retry is None else retry
        self._key = _Secret(api_key)
        self._redactor = Redactor(api_key or None, hidden)
        self._timeout = httpx.Timeout(min(read_timeout_s, timeout_s), connect=connect_timeout_s)
        self.timeout_s = float(timeout_s)
        self.max_response_bytes = max_response_bytes
        self._owns_client = http_client is None
        # docs/failures.md, "Deadlines": the client's own transport holds the total deadline on
        # every socket operation; a caller's client keeps its own timeouts and the chunk checks
        self._http = deadline.deadline_client(self._timeout) if http_client is None else http_client
        self._sleep = sleep
        self._rng = rng if rng is not None else random.Random()
        self.streaming = bool(stream)
        self._lock = threading.Lock()
        self._usage = Usage()
        self._requests = 0
        self._completions = 0

    # the request settings, readable as the client's own attributes
    model = property(lambda self: self.settings.model)
    azure = property(lambda self: self.settings.azure)
    temperature = property(lambda self: self.settings.temperature)
    max_tokens = property(lambda self: self.settings.max_tokens)
    seed = property(lambda self: self.settings.seed)
    response_format = property(lambda self: self.settings.response_format)
    detail = property(lambda self: self.settings.detail)
    jpeg_quality = property(lambda self: self.settings.jpeg_quality)
    max_image_side_px = property(lambda self: self.settings.max_image_side_px)

    # -- construction ----------------------------------------------------------------

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None, **overrides: Any) -> OpenAIChat:
        """A client configured from environment variables (:data:`ENVIRONMENT`).

        Azure mode when ``AZURE_OPENAI_ENDPOINT`` is set. Keyword arguments
        override the environment.

        Raises:
            InvalidInputError: no model named, or a malformed number.
        """
        kwargs = _env_settings(os.environ if environ is None else environ)
        model = overrides.pop("model", None) or kwargs.pop("model", None)
        if not model:
            raise InvalidInputError(
                "FASTSMARTWAY_MODEL: expected the model (or Azure deployment) name, got nothing"
            )
        kwargs.pop("model", None)
        kwargs.update(overrides)
        return cls(model, **kwargs)

    def close(self) -> None:
        """Close the HTTP client if this object made it."""
        if self._owns_client:
            self._http.close()

    def __enter__(self) -> OpenAIChat:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        mode = ", azure=True" if self.azure else ""
        return f"OpenAIChat(model={self.model!r}, base_url={self.base_url!r}, api_key={self._key!r}{mode})"

    # -- accounting ----------------------------------------------------------------------

    @property
    def usage(self) -> Usage:
        """Tokens reported over every completion of this client (for cost tracking)."""
        with self._lock:
            return self._usage

    @property
    def requests(self) -> int:
        """HTTP requests sent, retries included."""
        with self._lock:
            return self._requests

    # -- the request ---------------------------------------------------------------------

    @property
    def url(self) -> str:
        """The Chat Completions URL requests go to (``wire.chat_url``)."""
        return wire.chat_url(self.base_url, self.settings)

    def _headers(self) -> dict[str, str]:
        return wire.request_headers(self.azure, self._key.reveal(), self._basic.reveal())

    def messages(self, prompt: Prompt) -> list[dict[str, Any]]:
        """The ``messages`` array for ``prompt``: text parts and JPEG data-URL image parts."""
        return wire.messages(prompt, self.settings)

    def request_body(
        self, prompt: Prompt, response_schema: Mapping[str, Any] | None = None
    ) -> dict[str, Any]:
        """The JSON body :meth:`complete` sends."""
        return wire.request_body(prompt, self.settings, response_schema)

    def complete(
        self, prompt: Prompt, *, response_schema: Mapping[str, Any] | None = None
    ) -> Completion:
        """Send ``prompt`` and return the first choice.

        Raises:
            AuthenticationError, RequestRejectedError: at once (never retried).
            BadResponseError: the body is not a usable completion.
            RetriesExhaustedError: every attempt hit a retryable error
                (timeout, connection, 408, 409, 429, 5xx).
        """
        if self.streaming:
            reply = self.stream(prompt, response_schema=response_schema)
            for _ in reply:
                pass
            return reply.completion
        body = self.request_body(prompt, response_schema)
        tokens = wire.request_tokens(body, self.settings)
        return self._with_retries(lambda: self._post(body, tokens), tokens)

    # -- the rate limiter ----------------------------------------------------------------

    rate_limiter: RateLimiter | None = None
    """The shared limiter asked before every request (an evaluation attaches its own with
    :meth:`use_rate_limiter`); None: only this client's own Retry-After waits."""

    def use_rate_limiter(self, limiter: RateLimiter | None) -> None:
        """Ask ``limiter`` before every request and tell it what each response says of the
        budget; a 429's wait is then the limiter's, shared by every client that uses it."""
        self.rate_limiter = limiter

    def _with_retries(
        self, send: Callable[[], tuple[httpx.Response, str, _T | None]], tokens: int = 0
    ) -> _T:
        """Call ``send`` (one request) until it succeeds, retrying what the policy retries.

        ``send`` returns the response, the body's text (what an error status is judged by) and
        what the request gave when it succeeded: the completion, or the open stream.
        """
        attempts = self.retry.max_retries + 1
        last: MLLMError | None = None
        limiter = self.rate_limiter
        for attempt in range(1, attempts + 1):
            if limiter is not None:
                limiter.acquire(tokens)
            with self._lock:
                self._requests += 1
            try:
                response, raw, value = send()
            except DeadlinePassedError:
                last = MLLMTimeoutError(
                    f"the response from {self.url} took longer than timeout_s={self.timeout_s:g} s"
                )
                wait = self.retry.backoff(attempt, self._rng)
            except httpx.TimeoutException as err:
                last = MLLMTimeoutError(
                    f"{type(err).__name__} after the configured timeout calling {self.url}"
                )
                last.__cause__ = err
                wait = self.retry.backoff(attempt, self._rng)
            except httpx.TransportError as err:  # refused, reset, cut off mid-response
                last = MLLMConnectionError(
                    f"{type(err).__name__}: {self._redactor.excerpt(str(err), 1000)}"
                )
                last.__cause__ = err
                wait = self.retry.backoff(attempt, self._rng)
            else:
                status = response.status_code
                if limiter is not None:
                    limiter.observe(status, response.headers)
                if status < 400 and value is not None:
                    return value
                error = wire.status_error(
                    status, raw, response.reason_phrase, self.url, self.model, self._redactor
                )
                if not isinstance(error, (RateLimitError, ServerError)):
                    raise error
                last = error
                asked = wire.retry_after(response.headers.get("retry-after"), time.time())
                if limiter is not None and (asked is not None or status == 429):
                    wait = 0.0  # the limiter holds every client until the server's wait ends
                elif asked is not None:
                    wait = min(asked, self.retry.max_retry_after_s)
                else:
                    wait = self.retry.backoff(attempt, self._rng)
            log.warning("attempt %d of %d failed: %s", attempt, attempts, last)
            if attempt < attempts:
                self._sleep(wait)
        assert last is not None
        raise RetriesExhaustedError(attempts, last) from last

    @property
    def _params(self) -> dict[str, str] | None:
        return wire.query_params(self.azure, self.api_version)

    def _post(
        self, body: dict[str, Any], tokens: int = 0
    ) -> tuple[httpx.Response, str, Completion | None]:
        """POST ``body`` and read the whole response within ``timeout_s`` and
        ``max_response_bytes``: the response, its text, and the completion when it succeeded."""
        until = time.monotonic() + self.timeout_s
        with deadline_errors(until), self._http.stream(
            "POST", self.url, json=body, headers=self._headers(), params=self._params,
            timeout=self._timeout,
        ) as response:  # fmt: skip
            raw = read_body(response, until, self.max_response_bytes, self.url)
        if response.status_code >= 400:
            return response, raw, None
        completion = wire.completion_of(raw, self.settings, self._redactor)
        return response, raw, self._finished(completion, tokens)

    # -- responses -----------------------------------------------------------------------

    def _finished(self, completion: Completion, tokens: int = 0) -> Completion:
        """Count a finished reply's usage (and settle the limiter's estimate of ``tokens``);
        the reply itself."""
        if self.rate_limiter is not None and tokens:
            used = None if completion.usage is None else completion.usage.total_tokens
            self.rate_limiter.settle(tokens, used)
        with self._lock:
            self._completions += 1
            if completion.usage is not None:
                self._usage = self._usage + completion.usage
        return completion

    # -- preflight ------------------------------------------------------------------------

    @property
    def models_url(self) -> str:
        """The models list the preflight reads (``wire.models_url``)."""
        return wire.models_url(self.base_url, self.azure)

    def preflight(self) -> None:
        """One cheap request before a run (the models list; nothing is generated or billed):
        fails fast with one line naming the URL and what is wrong.

        Raises:
            AuthenticationError: the key is refused (401/403).
            MLLMConnectionError: the host does not resolve, refuses, or resets the connection.
            MLLMTimeoutError: no answer within the connect or read timeout.
            RequestRejectedError: the server lists its models and ``model`` is not among them,
                or rejects the request (another 4xx).
            ServerError: a 5xx answer.
        """
        url = self.models_url
        try:
            with deadline.reads_until(time.monotonic() + self.timeout_s):
                response = self._http.get(
                    url, headers=self._headers(), params=self._params, timeout=self._timeout
                )
        except httpx.TimeoutException as err:
            raise MLLMTimeoutError(f"preflight: {url}: no answer ({type(err).__name__})") from None
        except httpx.TransportError as err:
            cause = self._redactor.excerpt(str(err) or type(err).__name__, 200)
            raise MLLMConnectionError(
                f"preflight: {url}: cannot connect ({type(err).__name__}: {cause})"
            ) from None
        raw = response.text[: self.max_response_bytes]
        if response.status_code in (404, 405, 501):
            return  # a server without a models list: nothing more to check before the run
        if response.status_code >= 400:
            error = wire.status_error(
                response.status_code, raw, response.reason_phrase, url, self.model, self._redactor
            )
            raise type(error)(f"preflight: {error}", response.status_code)
        ids = wire.model_ids(raw)
        if ids and self.model not in ids:
            listed = ", ".join(sorted(ids)[:8]) + (" ..." if len(ids) > 8 else "")
            raise RequestRejectedError(
                f"preflight: {url}: the server does not list the model {self.model!r} "
                f"(it lists {listed})",
                response.status_code,
            )

    # -- streaming -----------------------------------------------------------------------

    def stream(
        self, prompt: Prompt, *, response_schema: Mapping[str, Any] | None = None
    ) -> SSEStream:
        """Send ``prompt`` with ``stream: true`` and return the reply as it arrives.

        Iterate the returned stream for text deltas; afterwards its
        ``completion`` holds the whole reply, with usage from the final chunk
        (``stream_options.include_usage`` is asked for). Errors until the
        response's status arrives are retried as in :meth:`complete`; errors
        while streaming are raised from the iteration and never retried.

        Raises:
            AuthenticationError, RequestRejectedError, RetriesExhaustedError: as
                :meth:`complete`, before any delta.
        """
        body = wire.request_body(prompt, self.settings, response_schema, stream=True)
        tokens = wire.request_tokens(body, self.settings)
        return self._with_retries(lambda: self._open_stream(body, tokens), tokens)

    def _open_stream(
        self, body: dict[str, Any], tokens: int = 0
    ) -> tuple[httpx.Response, str, SSEStream | None]:
        until = time.monotonic() + self.timeout_s
        manager = self._http.stream(
            "POST", self.url, json=body, headers=self._headers(), params=self._params,
            timeout=self._timeout,
        )  # fmt: skip
        with deadline_errors(until):
            response = manager.__enter__()
            if response.status_code >= 400:
                try:
                    raw = response.read()[: self.max_response_bytes].decode("utf-8", "replace")
                finally:
                    manager.__exit__(None, None, None)
                return response, raw, None
        limits = (self.timeout_s, self.max_response_bytes)
        stream = SSEStream(
            manager, response, until, self.settings, self._redactor, self.url, limits,
            functools.partial(self._finished, tokens=tokens),
        )  # fmt: skip
        return response, "", stream
