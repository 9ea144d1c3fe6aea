"""The Chat Completions wire format, pure: request settings and bodies, responses, server-sent
events, the finish rules and usage (``docs/mllm.md``). :mod:`fastsmartway.client` sends it.

No IO: every function maps data to data, so the transport and its retries can be tested
apart from the format, as httpx keeps its models apart from its transports.
"""

from __future__ import annotations

import base64
import dataclasses
import email.utils
import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from . import _checks
from .chat import ImagePart, Prompt, TextPart
from .errors import (
    AuthenticationError,
    BadResponseError,
    InvalidInputError,
    MLLMError,
    RateLimitError,
    RequestRejectedError,
    ServerError,
)
from .images import encode_jpeg
from .protocols import Completion, Usage

__all__ = [
    "RETRY_STATUS",
    "Detail",
    "Redactor",
    "RequestSettings",
    "ResponseFormat",
    "SSEDecoder",
    "StreamEvent",
    "chat_url",
    "completion_of",
    "finish_problem",
    "messages",
    "model_ids",
    "models_url",
    "query_params",
    "request_body",
    "request_headers",
    "request_tokens",
    "retry_after",
    "status_error",
    "stream_completion",
    "stream_event",
    "usage_of",
    "usage_problem",
]

ResponseFormat = Literal["json_schema", "json_object", "none"]
Detail = Literal["low", "high", "auto"]
RETRY_STATUS = frozenset({408, 409, 429})
"""Statuses retried besides 5xx."""

_KEY_PATTERN = re.compile(r"(sk-[A-Za-z0-9_\-]{6,})|(Bearer\s+\S+)")


@dataclass(frozen=True, slots=True)
class Redactor:
    """Removes a secret (the API key) and anything shaped like a key from text for messages.

    Its repr never shows the secret, and it refuses to pickle (as the key's holder does).
    """

    secret: str | None = field(default=None, repr=False)
    others: tuple[str, ...] = field(default=(), repr=False)

    def __reduce__(self) -> Any:
        raise TypeError("a redactor holds an API key and cannot be pickled")

    def __call__(self, text: str) -> str:
        """``text`` with the secret replaced (exact match only: a reply's own text)."""
        for secret in (self.secret, *self.others):
            if secret:
                text = text.replace(secret, "[redacted]")
        return text

    def excerpt(self, text: str, limit: int = 300) -> str:
        """One redacted line of at most ``limit`` characters, for an error message."""
        text = _KEY_PATTERN.sub("[redacted]", self(text.replace("\n", " ")))
        return text if len(text) <= limit else text[:limit] + "..."


@dataclass(frozen=True, slots=True)
class RequestSettings:
    """What shapes a request body, validated once.

    Attributes are those of :class:`~fastsmartway.OpenAIChat` of the same names.
    """

    model: str
    azure: bool = False
    temperature: float = 0.0
    max_tokens: int = 1024
    seed: int | None = None
    response_format: ResponseFormat = "json_schema"
    detail: Detail = "low"
    jpeg_quality: int = 85
    max_image_side_px: int | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.model, str) or not self.model.strip():
            raise InvalidInputError(
                f"model: expected a model (or deployment) name, got {self.model!r}"
            )
        _checks.choice(
            "response_format", self.response_format, ("json_schema", "json_object", "none")
        )
        _checks.choice("detail", self.detail, ("low", "high", "auto"))
        _checks.positive_int("max_tokens", self.max_tokens)
        temperature = _checks.in_range("temperature", self.temperature, 0.0, 2.0)
        object.__setattr__(self, "temperature", temperature)
        object.__setattr__(self, "azure", bool(self.azure))
        _checks.integer("jpeg_quality", self.jpeg_quality, 1, 95)
        if self.max_image_side_px is not None:
            _checks.positive_int("max_image_side_px", self.max_image_side_px)
        if self.seed is not None:
            _checks.integer("seed", self.seed, -(2**63))


def messages(prompt: Prompt, settings: RequestSettings) -> list[dict[str, Any]]:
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
                    part.image,
                    quality=settings.jpeg_quality,
                    max_side_px=settings.max_image_side_px,
                )
                url = "data:image/jpeg;base64," + base64.b64encode(jpeg).decode("ascii")
                content.append(
                    {"type": "image_url", "image_url": {"url": url, "detail": settings.detail}}
                )
        out.append({"role": "user", "content": content})
    return out


def request_tokens(body: Mapping[str, Any], settings: RequestSettings) -> int:
    """About how many tokens a provider's rate limiter counts for ``body`` when it arrives: the
    prompt (a token per 4 characters of text, 85 per image at ``detail="low"``, 765 at a higher
    detail: a 512 x 1024 image) plus ``max_tokens``, as OpenAI counts requests against a
    tokens-per-minute limit. The reply's usage settles it (``ratelimit.RateLimiter.settle``)."""
    chars, images = 0, 0
    for message in body.get("messages", []):
        content = message.get("content")
        parts = [content] if isinstance(content, str) else content or []
        for part in parts:
            if isinstance(part, str):
                chars += len(part)
            elif isinstance(part, dict) and part.get("type") == "image_url":
                images += 1
            elif isinstance(part, dict):
                chars += len(str(part.get("text", "")))
    per_image = 85 if settings.detail == "low" else 765
    return chars // 4 + images * per_image + 3 * len(body.get("messages", [])) + settings.max_tokens


def request_body(
    prompt: Prompt,
    settings: RequestSettings,
    response_schema: Mapping[str, Any] | None = None,
    *,
    stream: bool = False,
) -> dict[str, Any]:
    """The JSON body of a Chat Completions request (``stream``: server-sent events, with the
    usage in the last chunk)."""
    body: dict[str, Any] = {
        "messages": messages(prompt, settings),
        "temperature": settings.temperature,
        "max_tokens": settings.max_tokens,
    }
    if not settings.azure:
        body = {"model": settings.model, **body}
    if settings.seed is not None:
        body["seed"] = settings.seed
    if settings.response_format == "json_schema" and response_schema is not None:
        body["response_format"] = {"type": "json_schema", "json_schema": dict(response_schema)}
    elif settings.response_format in ("json_object", "json_schema"):
        body["response_format"] = {"type": "json_object"}
    if stream:
        body["stream"] = True
        body["stream_options"] = {"include_usage": True}
    return body


_USAGE_KEYS = ("prompt_tokens", "completion_tokens", "total_tokens")


def usage_problem(reported: Any) -> str | None:
    """Why a server's usage block cannot be trusted (negative, non-integer, non-finite or
    overflowing counts, more cached than prompt tokens), or None when it can or is absent."""
    if reported is None:
        return None
    if not isinstance(reported, dict):
        return f"usage is not an object: {str(reported)[:60]!r}"
    details = reported.get("prompt_tokens_details")
    counts = {k: reported.get(k) for k in _USAGE_KEYS}
    counts["cached_tokens"] = details.get("cached_tokens") if isinstance(details, dict) else None
    for key, value in counts.items():
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**53:
            return f"usage {key} is not a token count: {str(value)[:40]!r}"
    if (counts["cached_tokens"] or 0) > (counts["prompt_tokens"] or 0):
        return (
            f"usage reports {counts['cached_tokens']} cached of {counts['prompt_tokens'] or 0} "
            "prompt tokens"
        )
    return None


def usage_of(reported: Any) -> Usage | None:
    """A server's usage block as :class:`~fastsmartway.Usage`; None when absent or untrustworthy
    (:func:`usage_problem`): the reply still counts, its usage is unknown."""
    if not isinstance(reported, dict) or usage_problem(reported) is not None:
        return None
    prompt_tokens = reported.get("prompt_tokens") or 0
    completion_tokens = reported.get("completion_tokens") or 0
    total = reported.get("total_tokens") or prompt_tokens + completion_tokens
    details = reported.get("prompt_tokens_details")
    cached = (details.get("cached_tokens") or 0) if isinstance(details, dict) else 0
    return Usage(prompt_tokens, completion_tokens, total, cached)


def finish_problem(finish: Any, text: Any, max_tokens: int, redact: Redactor) -> str | None:
    """Why a finished reply is unusable, or None: cut off at ``max_tokens``, withheld by the
    content filter, or no text. One rule for whole and streamed replies."""
    if finish == "length":
        return (
            f"the reply was cut off at max_tokens={max_tokens} (finish_reason 'length'): "
            f"{redact.excerpt(str(text))!r}"
        )
    if finish == "content_filter":
        return "the reply was withheld by the server's content filter"
    if not isinstance(text, str) or not text.strip():
        return (
            f"the reply has no text content (content={redact.excerpt(repr(text), 80)}, "
            f"finish_reason={finish!r})"
        )
    return None


def completion_of(raw: str, settings: RequestSettings, redact: Redactor) -> Completion:
    """The first choice of a whole response body.

    Raises:
        BadResponseError: not JSON, no choice, a refusal, or a finish rule broken.
    """
    # errors are raised outside except blocks: a decoder's exception holds the whole,
    # unredacted body, and would stay reachable as __context__ even "from None"
    data = _checks.loads_or_none(raw)
    if data is None:
        raise BadResponseError(f"the body is not JSON: {redact.excerpt(raw)!r}")
    try:
        choice = data["choices"][0]
        message = choice["message"]
    except (KeyError, IndexError, TypeError):
        message = None
    if not isinstance(message, dict):
        raise BadResponseError(f"no choices[0].message in the body: {redact.excerpt(raw)!r}")
    finish = choice.get("finish_reason")
    refusal = message.get("refusal")
    if refusal:
        raise BadResponseError(f"the model refused: {redact.excerpt(str(refusal))!r}")
    content = message.get("content")
    problem = finish_problem(finish, content, settings.max_tokens, redact)
    if problem is not None:
        raise BadResponseError(problem)
    assert isinstance(content, str)  # finish_problem refuses anything else
    # a server that echoes the key never leaks it
    completion = _completion(
        redact(content), data.get("model"), usage_of(data.get("usage")), finish, settings
    )
    return _with_usage_note(completion, data.get("usage"))


def _with_usage_note(completion: Completion, reported: Any) -> Completion:
    """The completion, noting a usage the server did not send or that cannot be trusted."""
    problem = usage_problem(reported)
    if problem is None and reported is not None:
        return completion
    note = "the server reported no usage" if problem is None else problem
    return dataclasses.replace(completion, notes=(*completion.notes, f"{note}: tokens unknown"))


def _completion(
    text: str, model: Any, usage: Usage | None, finish: Any, settings: RequestSettings
) -> Completion:
    return Completion(
        text, str(model or settings.model), usage, finish if isinstance(finish, str) else None
    )


def status_error(
    status: int, raw: str, reason: str, url: str, model: str, redact: Redactor
) -> MLLMError:
    """The typed error of an HTTP error response (auth, rate limit, server, rejected)."""
    try:
        detail = json.loads(raw).get("error", {})
        message = detail.get("message") if isinstance(detail, dict) else str(detail)
    except (ValueError, AttributeError, RecursionError):
        message = None
    text = redact.excerpt(str(message or raw or reason))
    where = f"HTTP {status} from {url}"
    if status in (401, 403):
        return AuthenticationError(
            f"{where}: {text} (check the API key and its access to {model!r})", status
        )
    if status == 429:
        return RateLimitError(f"{where}: {text}", status)
    if status in RETRY_STATUS or status >= 500:
        return ServerError(f"{where}: {text}", status)
    return RequestRejectedError(f"{where}: {text}", status)


def model_ids(raw: str) -> set[str]:
    """The model ids of a models-list body (``{"data": [{"id": ...}, ...]}``); empty when the
    body lists none or is not one."""
    data = _checks.loads_or_none(raw)
    items = data.get("data") if isinstance(data, dict) else None
    if not isinstance(items, list):
        return set()
    return {i["id"] for i in items if isinstance(i, dict) and isinstance(i.get("id"), str)}


def retry_after(value: str | None, now: float) -> float | None:
    """Seconds a ``Retry-After`` header asks to wait (seconds or an HTTP date), or None."""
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


# ----------------------------------------------------------------------------- streaming


class SSEDecoder:
    """Server-sent events from lines, as the HTML standard defines them: ``data:`` lines
    accumulate (joined by newlines) until a blank line dispatches the event; comments
    (``:``) and other fields are ignored; :meth:`end` dispatches what is left."""

    def __init__(self) -> None:
        self._data: list[str] = []

    def line(self, line: str) -> str | None:
        """Take one line (without its end); the data of the event it dispatched, or None."""
        if not line:
            return self.end()
        field, _, value = line.partition(":")
        if field == "data":
            self._data.append(value[1:] if value.startswith(" ") else value)
        return None

    def end(self) -> str | None:
        """The pending event's data, if any (the stream ended)."""
        if not self._data:
            return None
        data, self._data = "\n".join(self._data), []
        return data


@dataclass(frozen=True, slots=True)
class StreamEvent:
    """One chunk of a streamed reply: its text, and what it says of the whole."""

    text: str = ""
    model: str | None = None
    usage: Usage | None = None
    finish: str | None = None
    done: bool = False
    usage_problem: str | None = None


def stream_event(data: str, url: str, redact: Redactor) -> StreamEvent:
    """One event's data as a :class:`StreamEvent` (``[DONE]`` ends the stream).

    Raises:
        BadResponseError: the data is not a JSON object.
        ServerError: the event carries an error.
    """
    if data.strip() == "[DONE]":
        return StreamEvent(done=True)
    chunk = _checks.loads_or_none(data)
    if not isinstance(chunk, dict):
        raise BadResponseError(f"a stream event is not JSON: {redact.excerpt(data)!r}")
    if "error" in chunk:
        detail = chunk["error"]
        message = detail.get("message") if isinstance(detail, dict) else detail
        raise ServerError(f"the stream from {url} sent an error: {redact.excerpt(str(message))}")
    text, finish = "", None
    choices = chunk.get("choices")
    if isinstance(choices, list) and choices and isinstance(choices[0], dict):
        choice = choices[0]
        finish = choice.get("finish_reason")
        delta = choice.get("delta")
        content = delta.get("content") if isinstance(delta, dict) else None
        text = content if isinstance(content, str) else ""
    model = chunk.get("model")
    return StreamEvent(
        text,
        model if isinstance(model, str) and model else None,
        usage_of(chunk.get("usage")),
        finish if isinstance(finish, str) and finish else None,
        usage_problem=usage_problem(chunk.get("usage")),
    )


def stream_completion(
    text: str,
    model: str | None,
    usage: Usage | None,
    finish: str | None,
    settings: RequestSettings,
    redact: Redactor,
    usage_note: str | None = None,
) -> Completion:
    """The whole streamed reply, judged by the same finish rules as a whole one (``usage_note``:
    why the stream's usage is unknown, when it is).

    Raises:
        BadResponseError: a finish rule broken.
    """
    problem = finish_problem(finish, text, settings.max_tokens, redact)
    if problem is not None:
        raise BadResponseError(problem)
    completion = _completion(redact(text), model, usage, finish, settings)
    if usage is None:
        note = usage_note or "the server reported no usage"
        completion = dataclasses.replace(completion, notes=(f"{note}: tokens unknown",))
    return completion


# -------------------------------------------------------------------------- where it goes


def chat_url(base_url: str, settings: RequestSettings) -> str:
    """The Chat Completions URL: ``{base_url}/chat/completions``, or Azure's
    ``{endpoint}/openai/deployments/{deployment}/chat/completions``."""
    if settings.azure:
        return f"{base_url}/openai/deployments/{settings.model}/chat/completions"
    return f"{base_url}/chat/completions"


def models_url(base_url: str, azure: bool) -> str:
    """The models list: ``{base_url}/models`` (Azure: ``{endpoint}/openai/models``)."""
    return f"{base_url}/openai/models" if azure else f"{base_url}/models"


def request_headers(azure: bool, key: str | None, basic: str | None) -> dict[str, str]:
    """The headers of every request: JSON, the key (``Authorization: Bearer``, Azure's
    ``api-key``), or HTTP Basic credentials taken from the URL (a key, when given, wins)."""
    headers = {"Content-Type": "application/json"}
    if basic:
        headers["Authorization"] = f"Basic {basic}"
    if key:
        if azure:
            headers["api-key"] = key
        else:
            headers["Authorization"] = f"Bearer {key}"
    return headers


def query_params(azure: bool, api_version: str) -> dict[str, str] | None:
    """Azure's ``api-version`` query parameter; None elsewhere."""
    return {"api-version": api_version} if azure else None
