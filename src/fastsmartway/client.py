"""An OpenAI-compatible Chat Completions client over httpx (OpenAI, Azure OpenAI, vLLM,
SGLang, Ollama, LM Studio), implementing the :class:`~fastsmartway.MLLM` protocol.

All IO goes through one injected or owned ``httpx.Client`` (connection
pooling; thread-safe). The API key lives in a private holder whose ``repr``
is a mask; it is added to request headers only, and every excerpt of a
server's body that reaches an exception is redacted.
"""

from __future__ import annotations

import base64
import email.utils
import json
import logging
import math
import os
import random
import re
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import httpx

from .chat import ImagePart, Prompt, TextPart
from .decisions import _loads_or_none
from .errors import (
    AuthenticationError,
    BadResponseError,
    InvalidInputError,
    MLLMConnectionError,
    MLLMError,
    MLLMTimeoutError,
    RateLimitError,
    RequestRejectedError,
    RetriesExhaustedError,
    ServerError,
)
from .images import encode_jpeg
from .protocols import Completion, Usage

__all__ = ["ENVIRONMENT", "OpenAIChat", "RetryPolicy"]

log = logging.getLogger("fastsmartway.client")

ResponseFormat = Literal["json_schema", "json_object", "none"]
Detail = Literal["low", "high", "auto"]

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
}
"""The environment variables :meth:`OpenAIChat.from_env` reads, and what each means."""

DEFAULT_AZURE_API_VERSION = "2024-10-21"
_RETRY_STATUS = {408, 409, 429}
_KEY_PATTERN = re.compile(r"(sk-[A-Za-z0-9_\-]{6,})|(Bearer\s+\S+)")


def _first_message(data: Any) -> dict[str, Any] | None:
    try:
        message = data["choices"][0]["message"]
    except (KeyError, IndexError, TypeError):
        return None
    return message if isinstance(message, dict) else None


def _usage_of(reported: Any) -> Usage | None:
    """A server's usage block as :class:`Usage`; None when absent or malformed (the reply still
    counts, its usage does not)."""
    if not isinstance(reported, dict):
        return None
    try:
        prompt_tokens = int(reported.get("prompt_tokens") or 0)
        completion_tokens = int(reported.get("completion_tokens") or 0)
        total = int(reported.get("total_tokens") or prompt_tokens + completion_tokens)
        details = reported.get("prompt_tokens_details")
        cached = int(details.get("cached_tokens") or 0) if isinstance(details, dict) else 0
        return Usage(prompt_tokens, completion_tokens, total, cached)
    except (TypeError, ValueError, InvalidInputError):
        return None


class _SSEStream:
    """An open streaming response: iterate for text deltas (server-sent events)."""

    def __init__(self, client: OpenAIChat, manager: Any, response: httpx.Response, deadline: float):
        self._client = client
        self._manager = manager
        self._response = response
        self._deadline = deadline
        self._parts: list[str] = []
        self._completion: Completion | None = None
        self._started = False
        self._closed = False

    def __iter__(self) -> Iterator[str]:
        if self._started:
            raise MLLMError("a reply stream can be iterated once")
        self._started = True
        client = self._client
        finish: Any = None
        model: Any = None
        usage: Usage | None = None
        done = False
        size = 0
        try:
            for line in self._response.iter_lines():
                if time.monotonic() > self._deadline:
                    raise MLLMTimeoutError(
                        f"the stream from {client.url} took longer than timeout_s="
                        f"{client.timeout_s:g} s"
                    )
                size += len(line)
                if size > client.max_response_bytes:
                    raise BadResponseError(
                        f"the stream from {client.url} is over max_response_bytes="
                        f"{client.max_response_bytes}; read no further"
                    )
                if not line.startswith("data:"):
                    continue  # comments, event names, keep-alives
                data = line[5:].strip()
                if data == "[DONE]":
                    done = True
                    break
                chunk = _loads_or_none(data)
                if not isinstance(chunk, dict):
                    raise BadResponseError(f"a stream event is not JSON: {client._excerpt(data)!r}")
                if "error" in chunk:
                    detail = chunk["error"]
                    message = detail.get("message") if isinstance(detail, dict) else detail
                    raise ServerError(
                        f"the stream from {client.url} sent an error: {client._excerpt(str(message))}"
                    )
                model = chunk.get("model") or model
                usage = _usage_of(chunk.get("usage")) or usage
                choices = chunk.get("choices")
                if isinstance(choices, list) and choices and isinstance(choices[0], dict):
                    choice = choices[0]
                    finish = choice.get("finish_reason") or finish
                    delta = choice.get("delta")
                    text = delta.get("content") if isinstance(delta, dict) else None
                    if isinstance(text, str) and text:
                        self._parts.append(text)
                        yield text
        except httpx.TimeoutException as err:
            raise MLLMTimeoutError(
                f"the stream from {client.url} stalled after {len(''.join(self._parts))} "
                f"characters ({type(err).__name__})"
            ) from None
        except httpx.TransportError as err:
            raise MLLMConnectionError(
                f"the stream from {client.url} was cut off after "
                f"{len(''.join(self._parts))} characters ({type(err).__name__})"
            ) from None
        finally:
            self.close()
        if not done and finish is None:
            raise MLLMConnectionError(
                f"the stream from {client.url} ended without finishing, after "
                f"{len(''.join(self._parts))} characters"
            )
        text = "".join(self._parts)
        if finish == "length":
            raise BadResponseError(
                f"the reply was cut off at max_tokens={client.max_tokens} (finish_reason 'length')"
            )
        if finish == "content_filter":
            raise BadResponseError("the reply was withheld by the server's content filter")
        if not text.strip():
            raise BadResponseError(f"the stream carried no text (finish_reason={finish!r})")
        self._completion = client._finished(client._redact_key(text), model, usage, finish)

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


class _DeadlineError(Exception):
    """Internal: the request's total deadline passed while reading the response."""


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
        if (
            isinstance(self.max_retries, bool)
            or not isinstance(self.max_retries, int)
            or self.max_retries < 0
        ):
            raise InvalidInputError(
                f"RetryPolicy.max_retries: expected an integer >= 0, got {self.max_retries!r}"
            )
        for name in ("base_delay_s", "max_delay_s", "max_retry_after_s"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise InvalidInputError(f"RetryPolicy.{name}: expected seconds >= 0, got {value!r}")
        if not 0.0 <= self.jitter <= 1.0:
            raise InvalidInputError(
                f"RetryPolicy.jitter: expected a fraction in [0, 1], got {self.jitter!r}"
            )

    def backoff(self, retry: int, rng: random.Random) -> float:
        """Seconds to wait before retry number ``retry`` (1-based), without a Retry-After."""
        delay = min(self.max_delay_s, self.base_delay_s * 2.0 ** (retry - 1))
        return delay * (1.0 - self.jitter * rng.random())


def _retry_after(response: httpx.Response, now: float) -> float | None:
    """Seconds the server asked to wait (Retry-After as seconds or an HTTP date), or None."""
    value = response.headers.get("retry-after")
    if value is None:
        return None
    value = value.strip()
    try:
        seconds = float(value)
    except ValueError:
        try:
            when = email.utils.parsedate_to_datetime(value)
        except (TypeError, ValueError):
            return None
        seconds = when.timestamp() - now
    return max(0.0, seconds) if math.isfinite(seconds) else None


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
        temperature: sampling temperature (the paper: 0).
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
        if not isinstance(model, str) or not model.strip():
            raise InvalidInputError(f"model: expected a model (or deployment) name, got {model!r}")
        if not isinstance(base_url, str) or not base_url.startswith(("http://", "https://")):
            raise InvalidInputError(f"base_url: expected an http(s) URL, got {base_url!r}")
        if response_format not in ("json_schema", "json_object", "none"):
            raise InvalidInputError(
                f"response_format: expected 'json_schema', 'json_object' or 'none', got {response_format!r}"
            )
        if detail not in ("low", "high", "auto"):
            raise InvalidInputError(f"detail: expected 'low', 'high' or 'auto', got {detail!r}")
        if isinstance(max_tokens, bool) or not isinstance(max_tokens, int) or max_tokens < 1:
            raise InvalidInputError(f"max_tokens: expected a positive integer, got {max_tokens!r}")
        if not isinstance(temperature, (int, float)) or not 0.0 <= temperature <= 2.0:
            raise InvalidInputError(
                f"temperature: expected a number in [0, 2], got {temperature!r}"
            )
        for name, value in (
            ("connect_timeout_s", connect_timeout_s),
            ("read_timeout_s", read_timeout_s),
            ("timeout_s", timeout_s),
        ):
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not math.isfinite(value)
                or not value > 0
            ):
                raise InvalidInputError(f"{name}: expected finite seconds > 0, got {value!r}")
        if (
            isinstance(max_response_bytes, bool)
            or not isinstance(max_response_bytes, int)
            or max_response_bytes < 1024
        ):
            raise InvalidInputError(
                f"max_response_bytes: expected an integer >= 1024, got {max_response_bytes!r}"
            )
        if (
            isinstance(jpeg_quality, bool)
            or not isinstance(jpeg_quality, int)
            or not 1 <= jpeg_quality <= 95
        ):
            raise InvalidInputError(
                f"jpeg_quality: expected an integer in 1..95, got {jpeg_quality!r}"
            )
        if max_image_side_px is not None and (
            isinstance(max_image_side_px, bool)
            or not isinstance(max_image_side_px, int)
            or max_image_side_px < 1
        ):
            raise InvalidInputError(
                f"max_image_side_px: expected a positive integer or None, got {max_image_side_px!r}"
            )
        self.model = model
        self.base_url = base_url.rstrip("/")
        self.azure = bool(azure)
        self.api_version = api_version
        self.temperature = float(temperature)
        self.max_tokens = max_tokens
        self.seed = seed
        self.response_format: ResponseFormat = response_format
        self.detail: Detail = detail
        self.jpeg_quality = jpeg_quality
        self.max_image_side_px = max_image_side_px
        self.retry = RetryPolicy() if retry is None else retry
        self._key = _Secret(api_key)
        self._timeout = httpx.Timeout(min(read_timeout_s, timeout_s), connect=connect_timeout_s)
        self.timeout_s = float(timeout_s)
        self.max_response_bytes = max_response_bytes
        self._owns_client = http_client is None
        self._http = httpx.Client(timeout=self._timeout) if http_client is None else http_client
        self._sleep = sleep
        self._rng = rng if rng is not None else random.Random()
        self.streaming = bool(stream)
        self._lock = threading.Lock()
        self._usage = Usage()
        self._requests = 0
        self._completions = 0

    # -- construction ----------------------------------------------------------------

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None, **overrides: Any) -> OpenAIChat:
        """A client configured from environment variables (:data:`ENVIRONMENT`).

        Azure mode when ``AZURE_OPENAI_ENDPOINT`` is set. Keyword arguments
        override the environment.

        Raises:
            InvalidInputError: no model named, or a malformed number.
        """
        env = os.environ if environ is None else environ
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
            try:
                kwargs["retry"] = RetryPolicy(max_retries=int(env["FASTSMARTWAY_MAX_RETRIES"]))
            except ValueError as err:
                raise InvalidInputError(
                    f"FASTSMARTWAY_MAX_RETRIES: expected an integer, got {env['FASTSMARTWAY_MAX_RETRIES']!r}"
                ) from err
        model = overrides.pop("model", None) or env.get("FASTSMARTWAY_MODEL")
        if not model:
            raise InvalidInputError(
                "FASTSMARTWAY_MODEL: expected the model (or Azure deployment) name, got nothing"
            )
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
        if self.azure:
            return f"{self.base_url}/openai/deployments/{self.model}/chat/completions"
        return f"{self.base_url}/chat/completions"

    def _headers(self) -> dict[str, str]:
        headers = {"Content-Type": "application/json"}
        key = self._key.reveal()
        if key:
            if self.azure:
                headers["api-key"] = key
            else:
                headers["Authorization"] = f"Bearer {key}"
        return headers

    def messages(self, prompt: Prompt) -> list[dict[str, Any]]:
        """The ``messages`` array for ``prompt``: text parts and JPEG data-URL image parts."""
        if not isinstance(prompt, Prompt):
            raise InvalidInputError(f"prompt: expected a Prompt, got {type(prompt).__name__}")
        out: list[dict[str, Any]] = []
        for message in prompt.messages:
            if message.role != "user" or not message.images:
                out.append({"role": message.role, "content": message.text})
                continue
            content: list[dict[str, Any]] = []
            for part in message.parts:
                if isinstance(part, TextPart):
                    if content and content[-1]["type"] == "text":
                        content[-1]["text"] += part.text
                    elif part.text:
                        content.append({"type": "text", "text": part.text})
                else:
                    assert isinstance(part, ImagePart)
                    jpeg = encode_jpeg(
                        part.image, quality=self.jpeg_quality, max_side_px=self.max_image_side_px
                    )
                    url = "data:image/jpeg;base64," + base64.b64encode(jpeg).decode("ascii")
                    content.append(
                        {"type": "image_url", "image_url": {"url": url, "detail": self.detail}}
                    )
            out.append({"role": "user", "content": content})
        return out

    def request_body(
        self, prompt: Prompt, response_schema: Mapping[str, Any] | None = None
    ) -> dict[str, Any]:
        """The JSON body :meth:`complete` sends."""
        body: dict[str, Any] = {
            "messages": self.messages(prompt),
            "temperature": self.temperature,
            "max_tokens": self.max_tokens,
        }
        if not self.azure:
            body = {"model": self.model, **body}
        if self.seed is not None:
            body["seed"] = self.seed
        if self.response_format == "json_schema" and response_schema is not None:
            body["response_format"] = {"type": "json_schema", "json_schema": dict(response_schema)}
        elif self.response_format == "json_object" or (
            self.response_format == "json_schema" and response_schema is None
        ):
            body["response_format"] = {"type": "json_object"}
        return body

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
        params = {"api-version": self.api_version} if self.azure else None
        completion: Completion = self._with_retries(lambda: self._post(body, params))
        return completion

    def _with_retries(self, send: Callable[[], tuple[httpx.Response, Any]]) -> Any:
        """Call ``send`` (one request) until it succeeds, retrying what the policy retries.

        ``send`` returns the response and its payload: the body text, or an
        open stream for a successful streaming request.
        """
        attempts = self.retry.max_retries + 1
        last: MLLMError | None = None
        for attempt in range(1, attempts + 1):
            with self._lock:
                self._requests += 1
            try:
                response, payload = send()
            except _DeadlineError:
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
                last = MLLMConnectionError(f"{type(err).__name__}: {self._redact(str(err))}")
                last.__cause__ = err
                wait = self.retry.backoff(attempt, self._rng)
            else:
                status = response.status_code
                if status < 400:
                    return payload if isinstance(payload, _SSEStream) else self._completion(payload)
                error = self._status_error(response, payload)
                if not isinstance(error, (RateLimitError, ServerError)):
                    raise error
                last = error
                asked = _retry_after(response, time.time())
                if asked is not None:
                    wait = min(asked, self.retry.max_retry_after_s)
                else:
                    wait = self.retry.backoff(attempt, self._rng)
            log.warning("attempt %d of %d failed: %s", attempt, attempts, last)
            if attempt < attempts:
                self._sleep(wait)
        assert last is not None
        raise RetriesExhaustedError(attempts, last) from last

    def _post(
        self, body: dict[str, Any], params: dict[str, str] | None
    ) -> tuple[httpx.Response, str]:
        """POST ``body`` and read the whole response within ``timeout_s`` and
        ``max_response_bytes``; returns the response and its text."""
        deadline = time.monotonic() + self.timeout_s
        with self._http.stream(
            "POST",
            self.url,
            json=body,
            headers=self._headers(),
            params=params,
            timeout=self._timeout,
        ) as response:
            chunks: list[bytes] = []
            size = 0
            for chunk in response.iter_bytes():
                size += len(chunk)
                if size > self.max_response_bytes:
                    raise BadResponseError(
                        f"the response from {self.url} is over max_response_bytes="
                        f"{self.max_response_bytes}; read no further"
                    )
                chunks.append(chunk)
                if time.monotonic() > deadline:
                    raise _DeadlineError
            if time.monotonic() > deadline:
                raise _DeadlineError
            raw = b"".join(chunks).decode(response.encoding or "utf-8", errors="replace")
        return response, raw

    # -- responses -----------------------------------------------------------------------

    def _redact_key(self, text: str) -> str:
        key = self._key.reveal()
        return text.replace(key, "[redacted]") if key else text

    def _redact(self, text: str) -> str:
        return _KEY_PATTERN.sub("[redacted]", self._redact_key(text))

    def _excerpt(self, text: str, limit: int = 300) -> str:
        text = self._redact(text.replace("\n", " "))
        return text if len(text) <= limit else text[:limit] + "..."

    def _status_error(self, response: httpx.Response, raw: str) -> MLLMError:
        status = response.status_code
        try:
            detail = json.loads(raw).get("error", {})
            message = detail.get("message") if isinstance(detail, dict) else str(detail)
        except (ValueError, AttributeError, RecursionError):
            message = None
        text = self._excerpt(str(message or raw or response.reason_phrase))
        where = f"HTTP {status} from {self.url}"
        if status in (401, 403):
            return AuthenticationError(
                f"{where}: {text} (check the API key and its access to {self.model!r})", status
            )
        if status == 429:
            return RateLimitError(f"{where}: {text}", status)
        if status in _RETRY_STATUS or status >= 500:
            return ServerError(f"{where}: {text}", status)
        return RequestRejectedError(f"{where}: {text}", status)

    def _completion(self, raw: str) -> Completion:
        # errors are raised outside the except blocks: a decoder's exception holds the whole,
        # unredacted body, and would stay reachable as __context__ even "from None"
        data = _loads_or_none(raw)
        if data is None:
            raise BadResponseError(f"the body is not JSON: {self._excerpt(raw)!r}")
        message = _first_message(data)
        if message is None:
            raise BadResponseError(f"no choices[0].message in the body: {self._excerpt(raw)!r}")
        choice = data["choices"][0]
        finish = choice.get("finish_reason")
        refusal = message.get("refusal") if isinstance(message, dict) else None
        if refusal:
            raise BadResponseError(f"the model refused: {self._excerpt(str(refusal))!r}")
        if finish == "length":
            raise BadResponseError(
                f"the reply was cut off at max_tokens={self.max_tokens} (finish_reason 'length'): "
                f"{self._excerpt(str(message.get('content')))!r}"
            )
        if finish == "content_filter":
            raise BadResponseError("the reply was withheld by the server's content filter")
        content = message.get("content")
        if not isinstance(content, str) or not content.strip():
            raise BadResponseError(
                f"the reply has no text content (content={self._excerpt(repr(content), 80)}, "
                f"finish_reason={finish!r})"
            )
        content = self._redact_key(content)  # a server that echoes the key never leaks it
        return self._finished(content, data.get("model"), _usage_of(data.get("usage")), finish)

    def _finished(self, content: str, model: Any, usage: Usage | None, finish: Any) -> Completion:
        with self._lock:
            self._completions += 1
            if usage is not None:
                self._usage = self._usage + usage
        return Completion(
            content, str(model or self.model), usage, finish if isinstance(finish, str) else None
        )

    # -- streaming -----------------------------------------------------------------------

    def stream(
        self, prompt: Prompt, *, response_schema: Mapping[str, Any] | None = None
    ) -> _SSEStream:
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
        body = self.request_body(prompt, response_schema)
        body["stream"] = True
        body["stream_options"] = {"include_usage": True}
        params = {"api-version": self.api_version} if self.azure else None
        opened: _SSEStream = self._with_retries(lambda: self._open_stream(body, params))
        return opened

    def _open_stream(self, body: dict[str, Any], params: dict[str, str] | None) -> Any:
        deadline = time.monotonic() + self.timeout_s
        manager = self._http.stream(
            "POST", self.url, json=body, headers=self._headers(), params=params,
            timeout=self._timeout,
        )  # fmt: skip
        response = manager.__enter__()
        if response.status_code >= 400:
            try:
                raw = response.read()[: self.max_response_bytes].decode("utf-8", "replace")
            finally:
                manager.__exit__(None, None, None)
            return response, raw
        return response, _SSEStream(self, manager, response, deadline)
