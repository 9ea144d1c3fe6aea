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
from .errors import DecisionParseError, FastSmartWayError, InvalidInputError, TemplateError

if TYPE_CHECKING:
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

try:
    __version__ = version("fastsmartway")
except PackageNotFoundError:  # pragma: no cover - running from an uninstalled tree
    __version__ = "0+unknown"

_LAZY = {
    "ACTION_OPTIONS": "prompts",
    "DisambiguationContext": "prompts",
    "DisambiguationDecision": "decisions",
    "ImagePart": "prompt",
    "InitialContext": "prompts",
    "InitialDecision": "decisions",
    "Message": "prompt",
    "Observation": "prompts",
    "Prompt": "prompt",
    "PromptLibrary": "prompts",
    "StepContext": "prompts",
    "StepDecision": "decisions",
    "Subgoal": "decisions",
    "TaggingContext": "prompts",
    "TextPart": "prompt",
    "UpdatedHistory": "decisions",
    "disambiguation_schema": "decisions",
    "initial_schema": "decisions",
    "parse_disambiguation": "decisions",
    "parse_initial": "decisions",
    "parse_step": "decisions",
    "reask": "prompts",
    "step_schema": "decisions",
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
    "ColumnScan",
    "DecisionParseError",
    "DescriberConfig",
    "Direction",
    "DisambiguationContext",
    "DisambiguationDecision",
    "FastSmartWayError",
    "ImagePart",
    "InitialContext",
    "InitialDecision",
    "Intrinsics",
    "InvalidInputError",
    "Message",
    "Observation",
    "Prompt",
    "PromptLibrary",
    "SpatialDescription",
    "StepContext",
    "StepDecision",
    "Subgoal",
    "TaggingContext",
    "TemplateError",
    "TextPart",
    "UpdatedHistory",
    "View",
    "column_distances",
    "describe_frontal",
    "describe_panorama",
    "direction_label",
    "disambiguation_schema",
    "initial_schema",
    "parse_disambiguation",
    "parse_initial",
    "parse_step",
    "reask",
    "spatial_sentence",
    "step_schema",
    "warmup",
]
