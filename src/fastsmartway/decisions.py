"""The MLLM's replies as strict, frozen pydantic models, their parsers and JSON Schemas.

JSON keys are exactly those of ``docs/design.md`` ("Replies") (``"Selected Image"``, ...);
Python attributes are snake_case. What was shown to the model (the number of
images, the offered options, whether FPBR and Disambiguation are on) is an
argument of the parser, never global state.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Literal, TypeVar

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from .actions import ACTION_OPTIONS, OPTIONS
from .errors import DecisionParseError, InvalidInputError
from .extraction import MAX_NESTING, MAX_REPLY_CHARS, extract_json_object

__all__ = [
    "DISAMBIGUATION_FIELDS",
    "FRONTAL_IMAGES",
    "INITIAL_FIELDS",
    "MAX_NESTING",
    "MAX_REPLY_CHARS",
    "MAX_SAFE_DISTANCE_M",
    "STEP_FIELDS",
    "DisambiguationDecision",
    "InitialDecision",
    "ReplyField",
    "StepDecision",
    "Subgoal",
    "SubgoalStatus",
    "UpdatedHistory",
    "disambiguation_schema",
    "extract_json_object",
    "fields_asked",
    "initial_schema",
    "parse_disambiguation",
    "parse_initial",
    "parse_step",
    "reply_schema",
    "step_schema",
]

FRONTAL_IMAGES = 3
"""The images of a frontal step (1 = left, +30; 2 = front; 3 = right, -30): decided here once;
the parser, the schema, the reader, the renderer and the agent's yaws read it."""

SubgoalStatus = Literal["Completed", "In Progress", "Not Started"]
STATUSES: tuple[str, ...] = ("Completed", "In Progress", "Not Started")
MAX_SAFE_DISTANCE_M = 50.0
"""Safe Distances above this (metres) are treated as absurd and rejected."""


class _Strict(BaseModel):
    model_config = ConfigDict(
        frozen=True,
        extra="forbid",
        strict=True,
        populate_by_name=True,
        serialize_by_alias=True,
    )

    def to_json_dict(self) -> dict[str, Any]:
        """The decision as JSON-ready data with the exact keys of ``docs/design.md``."""
        return self.model_dump(by_alias=True, mode="json")


class _Checked(_Strict):
    """The checks the replies share, by field name; ``_images`` is the default number of images shown."""

    _images: ClassVar[int] = 12

    @field_validator("thought", check_fields=False)
    @classmethod
    def _thought(cls, value: str) -> str:
        return _non_empty(value, "Thought")

    @field_validator("selected_image", check_fields=False)
    @classmethod
    def _image(cls, value: int, info: ValidationInfo) -> int:
        return _selected(value, info, cls._images)

    @field_validator("safe_distance", check_fields=False)
    @classmethod
    def _distance(cls, value: float) -> float:
        return _safe_distance(value)

    @field_validator("instruction_progress", check_fields=False)
    @classmethod
    def _progress(cls, value: tuple[Subgoal, ...], info: ValidationInfo) -> tuple[Subgoal, ...]:
        if (info.context or {}).get("lean"):
            return value  # the lean profile lists only the subgoals that changed, maybe none
        return _at_least_one(value)


def _non_empty(value: str, key: str) -> str:
    if not value.strip():
        raise ValueError(f"{key} must not be empty")
    return value


class Subgoal(_Strict):
    """One part of the instruction and how far it is done."""

    subgoal: str = Field(alias="Subgoal")
    status: SubgoalStatus = Field(alias="Status")

    @field_validator("subgoal")
    @classmethod
    def _subgoal_text(cls, value: str) -> str:
        return _non_empty(value, "Subgoal")


class UpdatedHistory(_Checked):
    """The carried history: a trajectory summary and the instruction's progress."""

    trajectory_summary: str = Field(alias="Trajectory Summary")
    instruction_progress: tuple[Subgoal, ...] = Field(alias="Instruction Progress")


def _at_least_one(value: tuple[Subgoal, ...]) -> tuple[Subgoal, ...]:
    if not value:
        raise ValueError("must list at least one subgoal")
    return value


def _safe_distance(value: float) -> float:
    if not math.isfinite(value) or value < 0.0:
        raise ValueError(f"must be a finite distance >= 0 metres, got {value!r}")
    if value > MAX_SAFE_DISTANCE_M:
        raise ValueError(f"must be at most {MAX_SAFE_DISTANCE_M:g} metres, got {value!r}")
    return value


def _selected(value: int, info: ValidationInfo, default: int) -> int:
    n_images = (info.context or {}).get("n_images", default)
    if not 1 <= value <= n_images:
        raise ValueError(f"must be an image number from 1 to {n_images}, got {value}")
    return value


class InitialDecision(_Checked):
    """The reply at the first step (12-view panorama)."""

    thought: str = Field(alias="Thought")
    selected_image: int = Field(alias="Selected Image")
    safe_distance: float = Field(alias="Safe Distance")
    trajectory_summary: str = Field(alias="Trajectory Summary")
    instruction_progress: tuple[Subgoal, ...] = Field(alias="Instruction Progress")


class StepDecision(_Checked):
    """The reply at a frontal step.

    ``prediction`` is None exactly when FPBR is off, ``confuse`` is None
    exactly when Disambiguation is off (the keys are then absent from the JSON).
    """

    thought: str = Field(alias="Thought")
    prediction: str | None = Field(default=None, alias="Prediction")
    selected_image: int = Field(alias="Selected Image")
    action_option: str = Field(alias="Action Option")
    degree: int | None = Field(alias="Degree")
    safe_distance: float = Field(alias="Safe Distance")
    confuse: bool | None = Field(default=None, alias="Confuse")
    updated_history: UpdatedHistory = Field(alias="Updated History")
    _images: ClassVar[int] = FRONTAL_IMAGES

    @field_validator("action_option")
    @classmethod
    def _offered(cls, value: str, info: ValidationInfo) -> str:
        options = (info.context or {}).get("options", OPTIONS)
        if value not in options:
            raise ValueError(f"{value!r} was not offered; choose one of {', '.join(options)}")
        return value

    @field_validator("degree")
    @classmethod
    def _degree_range(cls, value: int | None) -> int | None:
        if value is not None and not 0 < value <= 180:
            raise ValueError(f"must be a whole number of degrees in (0, 180], got {value}")
        return value

    @model_validator(mode="after")
    def _consistent(self, info: ValidationInfo) -> StepDecision:
        context = info.context or {}
        problems = []
        needs_degree = ACTION_OPTIONS[self.action_option].needs_degree
        if needs_degree and self.degree is None:
            problems.append(
                f"Degree: option {self.action_option} needs a Degree in (0, 180], got null"
            )
        if not needs_degree and self.degree is not None:
            problems.append(
                f"Degree: must be null for option {self.action_option}, got {self.degree}"
            )
        if context.get("fpbr", True):
            if self.prediction is None:
                problems.append("Prediction: missing (what you expect to see after this action)")
            elif not self.prediction.strip():
                problems.append("Prediction: must not be empty")
        elif self.prediction is not None:
            problems.append("Prediction: not expected (future prediction is off)")
        if context.get("disambiguation", True):
            if self.confuse is None:
                problems.append("Confuse: missing (true or false)")
        elif self.confuse is not None:
            problems.append("Confuse: not expected (disambiguation is off)")
        if problems:
            raise ValueError("\n".join(problems))
        return self

    def to_json_dict(self) -> dict[str, Any]:
        data = super().to_json_dict()
        for key, value in (("Prediction", self.prediction), ("Confuse", self.confuse)):
            if value is None:
                del data[key]
        return data


class DisambiguationDecision(_Checked):
    """The reply after a Disambiguation panorama."""

    thought: str = Field(alias="Thought")
    selected_image: int = Field(alias="Selected Image")
    safe_distance: float = Field(alias="Safe Distance")
    updated_history: UpdatedHistory = Field(alias="Updated History")


# ----------------------------------------------------------------------------- validation

_Model = TypeVar("_Model", bound=_Strict)


def _location(loc: Sequence[int | str]) -> str:
    path = ""
    for item in loc:
        if isinstance(item, int):
            path += f"[{item}]"
        else:
            path += ("." if path else "") + str(item)
    return path


def _excerpt(value: Any) -> str:
    text = json.dumps(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _problems(err: ValidationError) -> list[str]:
    problems = []
    for item in err.errors(include_url=False):
        where = _location(item["loc"])
        message = item["msg"]
        kind = item["type"]
        if kind == "missing":
            message = "missing"
        elif kind == "extra_forbidden":
            message = "unknown key"
        elif message.startswith("Value error, "):
            message = message[len("Value error, ") :]
        elif "input" in item:
            message = f"{message}, got {_excerpt(item['input'])}"
        for line in message.split("\n"):
            problems.append(f"{where}: {line}" if where else line)
    return problems


def _validate(model: type[_Model], text: str, context: Mapping[str, Any]) -> _Model:
    obj = extract_json_object(text)
    try:
        # validated in JSON mode, where strictness means JSON's own types
        # (an array is a tuple, an integer is a float, "2" is not an integer)
        return model.model_validate_json(
            json.dumps(obj), context=dict(context), by_alias=True, by_name=False
        )
    except ValidationError as err:
        raise DecisionParseError(text, _problems(err)) from err


def _check_n_images(n_images: int) -> int:
    if isinstance(n_images, bool) or not isinstance(n_images, int) or n_images < 1:
        raise InvalidInputError(f"n_images: expected a positive integer, got {n_images!r}")
    return n_images


def _check_options(options: str) -> str:
    if not isinstance(options, str) or not options or any(o not in OPTIONS for o in options):
        raise InvalidInputError(f"options: expected letters from {OPTIONS!r}, got {options!r}")
    return options


def parse_initial(text: str, *, n_images: int = 12) -> InitialDecision:
    """Parse the first-step reply; ``Selected Image`` must be in 1..n_images.

    Raises:
        DecisionParseError: with ``.raw`` and ``.problems`` (one per violation).
    """
    return _validate(InitialDecision, text, {"n_images": _check_n_images(n_images)})


def parse_step(
    text: str,
    *,
    options: str = OPTIONS,
    fpbr: bool = True,
    disambiguation: bool = True,
    lean: bool = False,
) -> StepDecision:
    """Parse a frontal-step reply against what was offered.

    Args:
        text: the reply.
        options: the option letters that were offered (``"ABCDE"``).
        fpbr: Future-Past Bidirectional Reasoning on: ``Prediction`` is required
            (and forbidden when off).
        disambiguation: Disambiguation on: ``Confuse`` is required (and
            forbidden when off).
        lean: the lean reply profile: ``Instruction Progress`` lists only the
            subgoals that changed, and may be empty.

    Raises:
        DecisionParseError: with ``.raw`` and ``.problems`` (one per violation).
    """
    context = {
        "n_images": FRONTAL_IMAGES,
        "options": _check_options(options),
        "fpbr": bool(fpbr),
        "disambiguation": bool(disambiguation),
        "lean": bool(lean),
    }
    return _validate(StepDecision, text, context)


def parse_disambiguation(text: str, *, n_images: int = 12) -> DisambiguationDecision:
    """Parse a Disambiguation reply; ``Selected Image`` must be in 1..n_images.

    Raises:
        DecisionParseError: with ``.raw`` and ``.problems`` (one per violation).
    """
    return _validate(DisambiguationDecision, text, {"n_images": _check_n_images(n_images)})


# ----------------------------------------------------------------------------- JSON Schemas


def _object(properties: dict[str, Any]) -> dict[str, Any]:
    return {
        "type": "object",
        "properties": properties,
        "required": list(properties),
        "additionalProperties": False,
    }


_TEXT = {"type": "string"}
_DISTANCE = {"type": "number", "minimum": 0, "maximum": MAX_SAFE_DISTANCE_M}


def _progress() -> dict[str, Any]:
    return {
        "type": "array",
        "items": _object({"Subgoal": _TEXT, "Status": {"type": "string", "enum": list(STATUSES)}}),
    }


def _history() -> dict[str, Any]:
    return _object({"Trajectory Summary": _TEXT, "Instruction Progress": _progress()})


def _images(n_images: int) -> dict[str, Any]:
    return {"type": "integer", "enum": list(range(1, n_images + 1))}


def _schema(name: str, schema: dict[str, Any]) -> dict[str, Any]:
    return {"name": name, "strict": True, "schema": schema}


@dataclass(frozen=True, slots=True)
class ReplyField:
    """One top-level key of a reply: its JSON Schema given the images shown and the options
    offered, the mechanism it is asked with (``"fpbr"``: the step's Prediction,
    ``"disambiguation"``: its Confuse; None: always), and whether it carries the history."""

    key: str
    value: Callable[[int, str], dict[str, Any]]
    asked_with: str | None = None
    history: bool = False


def _text_value(n_images: int, options: str) -> dict[str, Any]:
    return dict(_TEXT)


def _image_value(n_images: int, options: str) -> dict[str, Any]:
    return _images(_check_n_images(n_images))


def _distance_value(n_images: int, options: str) -> dict[str, Any]:
    return dict(_DISTANCE)


def _option_value(n_images: int, options: str) -> dict[str, Any]:
    return {"type": "string", "enum": list(_check_options(options))}


def _degree_value(n_images: int, options: str) -> dict[str, Any]:
    return {"type": ["integer", "null"], "minimum": 1, "maximum": 180}


def _confuse_value(n_images: int, options: str) -> dict[str, Any]:
    return {"type": "boolean"}


_THOUGHT = ReplyField("Thought", _text_value)
_SELECTED = ReplyField("Selected Image", _image_value)
_SAFE = ReplyField("Safe Distance", _distance_value)
_UPDATED = ReplyField("Updated History", lambda n, o: _history(), history=True)

INITIAL_FIELDS: tuple[ReplyField, ...] = (
    _THOUGHT, _SELECTED, _SAFE,
    ReplyField("Trajectory Summary", _text_value, history=True),
    ReplyField("Instruction Progress", lambda n, o: _progress(), history=True),
)  # fmt: skip
"""The first-step reply's keys, in the order the prompt asks for them."""
STEP_FIELDS: tuple[ReplyField, ...] = (
    _THOUGHT, ReplyField("Prediction", _text_value, asked_with="fpbr"), _SELECTED,
    ReplyField("Action Option", _option_value), ReplyField("Degree", _degree_value), _SAFE,
    ReplyField("Confuse", _confuse_value, asked_with="disambiguation"), _UPDATED,
)  # fmt: skip
"""A frontal step's reply keys (Prediction with FPBR, Confuse with Disambiguation)."""
DISAMBIGUATION_FIELDS: tuple[ReplyField, ...] = (_THOUGHT, _SELECTED, _SAFE, _UPDATED)
"""The Disambiguation reply's keys."""


def fields_asked(
    fields: Sequence[ReplyField], *, fpbr: bool = True, disambiguation: bool = True
) -> tuple[ReplyField, ...]:
    """The fields of a reply asked for with these mechanisms on or off, in order."""
    on = {"fpbr": fpbr, "disambiguation": disambiguation}
    return tuple(f for f in fields if f.asked_with is None or on[f.asked_with])


def reply_schema(
    name: str, fields: Sequence[ReplyField], n_images: int, options: str = OPTIONS
) -> dict[str, Any]:
    """The ``json_schema`` entry of ``response_format`` for a reply of ``fields`` (those asked):
    every object lists all its properties as required and forbids others, as strict
    structured-output servers demand."""
    return _schema(name, _object({f.key: f.value(n_images, options) for f in fields}))


def _check_model(model: type[BaseModel], fields: Sequence[ReplyField]) -> None:
    """The typed model of a reply has exactly the field list's keys (a mismatch is a defect,
    found at import)."""
    aliases = {f.alias or name for name, f in model.model_fields.items()}
    if aliases != {f.key for f in fields}:
        raise RuntimeError(f"{model.__name__}: its keys {sorted(aliases)} are not its field list's")


_check_model(InitialDecision, INITIAL_FIELDS)
_check_model(StepDecision, STEP_FIELDS)
_check_model(DisambiguationDecision, DISAMBIGUATION_FIELDS)


def initial_schema(n_images: int = 12) -> dict[str, Any]:
    """The ``json_schema`` entry of ``response_format`` for the first-step reply."""
    return reply_schema("initial_decision", INITIAL_FIELDS, n_images)


def step_schema(
    options: str = OPTIONS, *, fpbr: bool = True, disambiguation: bool = True
) -> dict[str, Any]:
    """The ``json_schema`` entry of ``response_format`` for a frontal-step reply.

    ``Degree`` is nullable (``["integer", "null"]``); ``Prediction`` and
    ``Confuse`` appear only when FPBR and Disambiguation are on.
    """
    asked = fields_asked(STEP_FIELDS, fpbr=fpbr, disambiguation=disambiguation)
    return reply_schema("step_decision", asked, FRONTAL_IMAGES, options)


def disambiguation_schema(n_images: int = 12) -> dict[str, Any]:
    """The ``json_schema`` entry of ``response_format`` for a Disambiguation reply."""
    return reply_schema("disambiguation_decision", DISAMBIGUATION_FIELDS, n_images)
