"""The exception tree of fastsmartway, drawn once.

::

    FastSmartWayError
    ├── InvalidInputError (also ValueError)   bad arguments: arrays, poses, configuration
    ├── TemplateError                         a prompt template is missing or fails to render
    ├── DecisionParseError                    an MLLM reply is not a valid decision
    ├── MLLMError                             the multimodal model could not answer
    │   ├── AuthenticationError               401/403: the key or its rights are wrong (never retried)
    │   ├── RequestRejectedError              another 4xx: the request itself is wrong (never retried)
    │   ├── RateLimitError                    429 (retried; raised inside RetriesExhaustedError)
    │   ├── ServerError                       408, 409, 5xx (retried)
    │   ├── MLLMTimeoutError                  connect, read or total-deadline timeout (retried)
    │   │   └── DecisionTimeoutError          the navigator's deadline for one decision passed
    │   ├── MLLMConnectionError               refused, reset, or cut-off connection (retried)
    │   ├── BadResponseError                  a body that is not a usable completion
    │   ├── RetriesExhaustedError             every attempt failed: .attempts, .last_error
    │   └── ReplayMissError                   a replayed run met a prompt it never recorded
    ├── NavigationError                       the navigator was used out of order
    ├── DatasetError                          an episode, ground-truth or results file is malformed
    ├── TraceError                            a trace file is malformed
    ├── SimulatorError                        an outside simulator (habitat, its bridge) failed
    ├── RecordingError                        a RecordingMLLM file is malformed
    ├── CapReachedError                       an evaluation's spending cap stopped an episode
    └── RobotError                            the robot could not carry out a command (halted)

Every exception the package raises on purpose derives from
:class:`FastSmartWayError`, so a robot stack can catch the package's errors in
one place. Messages say which argument was wrong, what was expected and what
came. Every error pickles to the same type, attributes and message (so it
crosses a process pool intact).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

__all__ = [
    "AGENT_ERRORS",
    "AuthenticationError",
    "BadResponseError",
    "CapReachedError",
    "DatasetError",
    "DecisionParseError",
    "DecisionTimeoutError",
    "Ending",
    "FastSmartWayError",
    "InvalidInputError",
    "MLLMConnectionError",
    "MLLMError",
    "MLLMTimeoutError",
    "NavigationError",
    "RateLimitError",
    "RecordingError",
    "ReplayMissError",
    "RequestRejectedError",
    "RetriesExhaustedError",
    "RobotError",
    "ServerError",
    "SimulatorError",
    "TemplateError",
    "TraceError",
    "ending_of",
]


class FastSmartWayError(Exception):
    """Base class of every error raised on purpose by fastsmartway."""


class InvalidInputError(FastSmartWayError, ValueError):
    """An argument has the wrong shape, dtype, range or type.

    The message names the argument, what was expected and what was received.
    """


class TemplateError(FastSmartWayError):
    """A prompt template is missing, malformed, or references an undefined variable.

    Attributes:
        template: the template's name (``"step.j2"``, ...).
    """

    def __init__(self, template: str, message: str) -> None:
        super().__init__(f"template {template!r}: {message}")
        self.template = template
        self.message = message

    def __reduce__(self) -> tuple[type, tuple[str, str]]:
        return type(self), (self.template, self.message)


class DecisionParseError(FastSmartWayError):
    """An MLLM reply could not be turned into a decision.

    Attributes:
        raw: the reply text exactly as received.
        problems: one human-readable line per violation, naming the JSON key
            (these are what a re-ask feeds back to the model).
    """

    def __init__(self, raw: str, problems: Sequence[str]) -> None:
        self.raw = raw
        self.problems = tuple(problems)
        listed = "; ".join(self.problems) if self.problems else "unknown problem"
        super().__init__(f"the reply is not a valid decision: {listed}")

    def __reduce__(self) -> tuple[type, tuple[str, tuple[str, ...]]]:
        return type(self), (self.raw, self.problems)


class MLLMError(FastSmartWayError):
    """The multimodal model could not answer (transport, server, or an unusable response)."""


class _HTTPStatusError(MLLMError):
    """An HTTP error status; ``status`` is the code, the message holds a redacted excerpt."""

    def __init__(self, message: str, status: int | None = None) -> None:
        super().__init__(message)
        self.status = status

    def __reduce__(self) -> tuple[type, tuple[str, int | None]]:
        return type(self), (str(self), self.status)


class AuthenticationError(_HTTPStatusError):
    """401 or 403: the API key is missing, wrong, or lacks access. Never retried."""


class RequestRejectedError(_HTTPStatusError):
    """A 4xx other than 401, 403, 408, 409 and 429 (400, 404, 422, ...). Never retried."""


class RateLimitError(_HTTPStatusError):
    """429 Too Many Requests (retried, honouring Retry-After)."""


class ServerError(_HTTPStatusError):
    """408, 409 or 5xx (retried)."""


class MLLMTimeoutError(MLLMError):
    """The connection or the response took longer than the configured timeout (retried)."""


class DecisionTimeoutError(MLLMTimeoutError):
    """The navigator's ``decision_timeout_s`` passed before the MLLM answered (the step fails,
    no motion)."""


class MLLMConnectionError(MLLMError):
    """The connection was refused, reset or cut off mid-response (retried)."""


class BadResponseError(MLLMError):
    """The server answered, but not with a usable completion: a body that is not the
    expected JSON, no choices, empty or null content, a refusal, or a reply cut off by
    ``max_tokens`` (``finish_reason == "length"``). Not retried."""


class RetriesExhaustedError(MLLMError):
    """Every attempt failed with a retryable error.

    Attributes:
        attempts: how many requests were sent.
        last_error: the last attempt's error (also the ``__cause__``).
    """

    def __init__(self, attempts: int, last_error: MLLMError) -> None:
        super().__init__(
            f"gave up after {attempts} attempts; last error: {type(last_error).__name__}: {last_error}"
        )
        self.attempts = attempts
        self.last_error = last_error

    def __reduce__(self) -> tuple[type, tuple[int, MLLMError]]:
        return type(self), (self.attempts, self.last_error)


class ReplayMissError(MLLMError):
    """A :class:`~fastsmartway.ReplayMLLM` was asked a prompt that is not in its recording."""


class NavigationError(FastSmartWayError):
    """The navigator was used out of order (``step()`` before ``reset()`` or after the end)."""


class TraceError(FastSmartWayError):
    """A trace file is malformed (not a fastsmartway trace, or a damaged line before the last)."""


class DatasetError(FastSmartWayError):
    """An episode, ground-truth or results file is malformed (or does not match the run); the
    message names the file, episode and key."""


class SimulatorError(FastSmartWayError):
    """An outside simulator failed: habitat-sim not installed, a scene that does not load, the
    bridge interpreter missing or dead. The episode it happened in becomes an error row."""


class RecordingError(FastSmartWayError):
    """A :class:`~fastsmartway.RecordingMLLM` file is malformed (file and line in the message)."""


class CapReachedError(FastSmartWayError):
    """An evaluation's spending cap would be passed by the next model call: the episode stops at
    that step boundary and becomes a "capped" error row, resumed by a run with a higher cap."""


class RobotError(FastSmartWayError):
    """The robot could not carry out a command: a timeout with the base short of its target, a
    fault of its driver. The adapter halted the base before raising; the navigator ends the
    episode and records why."""


Ending = Literal["agent", "infrastructure"]
"""Who ended an episode: the agent (its stop, its steps, the model's unusable answers), which is
scored, or the infrastructure (a server, the simulator, the robot, a defect, an interrupt),
which makes an error row (``docs/evaluation.md``, "What a paid run guarantees")."""

AGENT_ERRORS: tuple[type[BaseException], ...] = (BadResponseError,)
"""Exceptions that are the model's answer, not a failure to get one: a reply cut off at
``max_tokens``, withheld by the content filter, empty, or a refusal (subclasses included)."""


def ending_of(err: BaseException) -> Ending:
    """Who an exception that ended an episode (or failed its step) speaks for, by its type
    (``isinstance`` against :data:`AGENT_ERRORS`: a subclass counts as its base)."""
    return "agent" if isinstance(err, AGENT_ERRORS) else "infrastructure"
