"""fastsmartway: zero-shot vision-and-language navigation from three frontal RGB-D views.

The public surface is :data:`__all__`. Importing the package compiles
nothing and reads no environment; call :func:`warmup` to compile (or load)
the numba kernels before the first request. The prompt and decision modules
(jinja2, pydantic) are imported on first use of one of their names, so a
robot stack that only describes depth does not pay for them at start-up.
"""

from __future__ import annotations

import importlib
from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING, Any

from .camera import Intrinsics, View
from .describe import (
    ColumnScan,
    DescriberConfig,
    Direction,
    SpatialDescription,
    column_distances,
    describe_frontal,
    describe_panorama,
    direction_label,
    spatial_sentence,
    warmup,
)
from .errors import (
    AuthenticationError,
    BadResponseError,
    DatasetError,
    DecisionParseError,
    FastSmartWayError,
    InvalidInputError,
    MLLMConnectionError,
    MLLMError,
    MLLMTimeoutError,
    NavigationError,
    RateLimitError,
    ReplayMissError,
    RequestRejectedError,
    RetriesExhaustedError,
    ServerError,
    TemplateError,
    TraceError,
)

if TYPE_CHECKING:
    from .agent import (
        AgentConfig,
        Clamp,
        Failure,
        Phase,
        State,
        Transition,
        transition,
    )
    from .client import (
        OpenAIChat,
        RetryPolicy,
    )
    from .decisions import (
        DisambiguationDecision,
        InitialDecision,
        StepDecision,
        Subgoal,
        UpdatedHistory,
        disambiguation_schema,
        initial_schema,
        parse_disambiguation,
        parse_initial,
        parse_step,
        step_schema,
    )
    from .evaluation import (
        Environment,
        EpisodeRow,
        Report,
        evaluate,
        run_episode,
    )
    from .images import (
        encode_jpeg,
    )
    from .navigator import (
        Navigator,
    )
    from .prompt import ImagePart, Message, Prompt, TextPart
    from .prompts import (
        ACTION_OPTIONS,
        DisambiguationContext,
        InitialContext,
        Observation,
        PromptLibrary,
        StepContext,
        TaggingContext,
        reask,
    )
    from .protocols import (
        MLLM,
        Completion,
        MotionResult,
        Move,
        NoTagger,
        Pose,
        PoseReporter,
        Robot,
        Sensor,
        Stop,
        Tagger,
        Usage,
    )
    from .r2r import (
        Episode,
        load_r2r_ce,
    )
    from .records import (
        EpisodeResult,
        StageTimings,
        StepRecord,
    )
    from .replay import (
        RecordingMLLM,
        ReplayMLLM,
    )
    from .tagger import (
        MLLMTagger,
    )
    from .traces import (
        Trace,
        TraceWriter,
        read_trace,
    )

try:
    __version__ = version("fastsmartway")
except PackageNotFoundError:  # pragma: no cover - running from an uninstalled tree
    __version__ = "0+unknown"

_LAZY = {
    "ACTION_OPTIONS": "prompts",
    "AgentConfig": "agent",
    "Clamp": "agent",
    "Completion": "protocols",
    "DisambiguationContext": "prompts",
    "DisambiguationDecision": "decisions",
    "Environment": "evaluation",
    "Episode": "r2r",
    "EpisodeResult": "records",
    "EpisodeRow": "evaluation",
    "Failure": "agent",
    "ImagePart": "prompt",
    "InitialContext": "prompts",
    "InitialDecision": "decisions",
    "MLLM": "protocols",
    "MLLMTagger": "tagger",
    "Message": "prompt",
    "MotionResult": "protocols",
    "Move": "protocols",
    "Navigator": "navigator",
    "NoTagger": "protocols",
    "Observation": "prompts",
    "OpenAIChat": "client",
    "Phase": "agent",
    "Pose": "protocols",
    "PoseReporter": "protocols",
    "Prompt": "prompt",
    "PromptLibrary": "prompts",
    "RecordingMLLM": "replay",
    "ReplayMLLM": "replay",
    "Report": "evaluation",
    "RetryPolicy": "client",
    "Robot": "protocols",
    "Sensor": "protocols",
    "StageTimings": "records",
    "State": "agent",
    "StepContext": "prompts",
    "StepDecision": "decisions",
    "StepRecord": "records",
    "Stop": "protocols",
    "Subgoal": "decisions",
    "Tagger": "protocols",
    "TaggingContext": "prompts",
    "TextPart": "prompt",
    "Trace": "traces",
    "TraceWriter": "traces",
    "Transition": "agent",
    "UpdatedHistory": "decisions",
    "Usage": "protocols",
    "disambiguation_schema": "decisions",
    "encode_jpeg": "images",
    "evaluate": "evaluation",
    "initial_schema": "decisions",
    "load_r2r_ce": "r2r",
    "parse_disambiguation": "decisions",
    "parse_initial": "decisions",
    "parse_step": "decisions",
    "read_trace": "traces",
    "reask": "prompts",
    "run_episode": "evaluation",
    "step_schema": "decisions",
    "transition": "agent",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'fastsmartway' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "ACTION_OPTIONS",
    "MLLM",
    "AgentConfig",
    "AuthenticationError",
    "BadResponseError",
    "Clamp",
    "ColumnScan",
    "Completion",
    "DatasetError",
    "DecisionParseError",
    "DescriberConfig",
    "Direction",
    "DisambiguationContext",
    "DisambiguationDecision",
    "Environment",
    "Episode",
    "EpisodeResult",
    "EpisodeRow",
    "Failure",
    "FastSmartWayError",
    "ImagePart",
    "InitialContext",
    "InitialDecision",
    "Intrinsics",
    "InvalidInputError",
    "MLLMConnectionError",
    "MLLMError",
    "MLLMTagger",
    "MLLMTimeoutError",
    "Message",
    "MotionResult",
    "Move",
    "NavigationError",
    "Navigator",
    "NoTagger",
    "Observation",
    "OpenAIChat",
    "Phase",
    "Pose",
    "PoseReporter",
    "Prompt",
    "PromptLibrary",
    "RateLimitError",
    "RecordingMLLM",
    "ReplayMLLM",
    "ReplayMissError",
    "Report",
    "RequestRejectedError",
    "RetriesExhaustedError",
    "RetryPolicy",
    "Robot",
    "Sensor",
    "ServerError",
    "SpatialDescription",
    "StageTimings",
    "State",
    "StepContext",
    "StepDecision",
    "StepRecord",
    "Stop",
    "Subgoal",
    "Tagger",
    "TaggingContext",
    "TemplateError",
    "TextPart",
    "Trace",
    "TraceError",
    "TraceWriter",
    "Transition",
    "UpdatedHistory",
    "Usage",
    "View",
    "column_distances",
    "describe_frontal",
    "describe_panorama",
    "direction_label",
    "disambiguation_schema",
    "encode_jpeg",
    "evaluate",
    "initial_schema",
    "load_r2r_ce",
    "parse_disambiguation",
    "parse_initial",
    "parse_step",
    "read_trace",
    "reask",
    "run_episode",
    "spatial_sentence",
    "step_schema",
    "transition",
    "warmup",
]
