"""Which endings are the infrastructure's and which the agent's: the one table an evaluation
scores by (``docs/evaluation.md``, "What a paid run guarantees").

An episode that ended because the infrastructure failed (the MLLM's server after its
retries, the simulator or its bridge, a missing extra or scene, the spending cap, a defect) is
an error row: never scored, retried when the run resumes. Only what the agent did is scored:
its stops, its steps, and the replies it gave that could not be used.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

from ..records import EpisodeResult

__all__ = ["INFRASTRUCTURE", "NAVIGATION", "infrastructure_failure"]

INFRASTRUCTURE: Mapping[str, str] = MappingProxyType(
    {
        "AuthenticationError": "the server refused the API key (HTTP 401/403)",
        "RequestRejectedError": "the server rejected the request (HTTP 4xx: model unknown, bad parameters)",
        "RateLimitError": "rate limited on every retry (HTTP 429)",
        "ServerError": "server errors on every retry (HTTP 5xx, 408, 409)",
        "MLLMConnectionError": "the server could not be reached, or cut the connection",
        "MLLMTimeoutError": "no response within the request's deadline",
        "RetriesExhaustedError": "every attempt failed (its last error says which of the above)",
        "DecisionTimeoutError": "no decision within the navigator's decision_timeout_s",
        "SimulatorError": "the simulator or its bridge failed",
        "DatasetError": "the episode's scene or data is missing or damaged",
        "ImportError": "an optional extra is not installed",
        "ModuleNotFoundError": "an optional extra is not installed",
        "CapReachedError": "the spending cap stopped the episode at a step boundary",
        "(any other exception)": "a sensor, robot or internal failure that ended the episode",
    }
)
"""Endings that make an error row, by the exception's class."""

NAVIGATION: Mapping[str, str] = MappingProxyType(
    {
        "stop": "the agent called stop",
        "max_steps": "the agent used its decisions without stopping",
        "parse": "the model's replies stayed unusable after the re-asks (consecutive failures)",
        "BadResponseError": "the model's reply was cut off at max_tokens, withheld by the "
        "content filter, empty, or a refusal (the model answered; its answer was unusable)",
    }
)
"""Endings that are scored: what the agent did."""


def infrastructure_failure(result: EpisodeResult) -> tuple[str, str] | None:
    """``(error class, reason)`` when the episode ended because the infrastructure failed; None
    when it ended by what the agent did. The record's ``ended_by`` decides (classified by type
    where the failure was caught: a subclass of ``BadResponseError`` is the agent's); a trace
    or row older than that field is read by the class names of :data:`INFRASTRUCTURE` and
    :data:`NAVIGATION`."""
    if result.stop_called or not result.records:
        return None
    last = result.records[-1]
    if last.ended_by is not None:
        if last.ended_by == "agent" or last.done_reason is None:
            return None
        return last.error_type or "error", last.done_reason
    if last.done_reason is None or last.error_type is None:
        return None  # a stop, max_steps, or unusable replies: the agent's doing
    if last.error_type in NAVIGATION:
        return None
    return last.error_type, last.done_reason
