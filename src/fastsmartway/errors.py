"""The exception tree of fastsmartway, drawn once.

::

    FastSmartWayError
    ├── InvalidInputError (also ValueError)   bad arguments: arrays, poses, configuration
    ├── TemplateError                         a prompt template is missing or fails to render
    ├── DecisionParseError                    an MLLM reply is not a valid decision
    ├── MLLMError                             the multimodal model could not answer
    │   └── ReplayMissError                   a replayed run met a prompt it never recorded
    ├── NavigationError                       the navigator was used out of order
    └── TraceError                            a trace file is malformed

Every exception the package raises on purpose derives from
:class:`FastSmartWayError`, so a robot stack can catch the package's errors in
one place. Messages say which argument was wrong, what was expected and what
came.
"""

from __future__ import annotations

from collections.abc import Sequence

__all__ = [
    "DecisionParseError",
    "FastSmartWayError",
    "InvalidInputError",
    "MLLMError",
    "NavigationError",
    "ReplayMissError",
    "TemplateError",
    "TraceError",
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


class MLLMError(FastSmartWayError):
    """The multimodal model could not answer (transport, server, or an unusable response)."""


class ReplayMissError(MLLMError):
    """A :class:`~fastsmartway.ReplayMLLM` was asked a prompt that is not in its recording."""


class NavigationError(FastSmartWayError):
    """The navigator was used out of order (``step()`` before ``reset()`` or after the end)."""


class TraceError(FastSmartWayError):
    """A trace file is malformed (not a fastsmartway trace, or a damaged line before the last)."""
