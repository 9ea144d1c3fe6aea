"""What the navigator records, and its file form.

One :class:`StepRecord` per decision and an :class:`EpisodeResult` per
episode, as typed pydantic models over the package's own value types
(:class:`~fastsmartway.Move`, :class:`~fastsmartway.MotionResult`, the
decisions, ...), so a record is JSON as it stands. A trace is a JSONL file:
a header, one line per step, a footer (format ``fastsmartway-trace/4``,
``docs/design.md``, "Traces"). :class:`TraceWriter` writes it incrementally,
:func:`read_trace` reads it back into the same models.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Annotated, Any, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PlainSerializer,
    ValidationInfo,
    field_validator,
)

from .agent import Clamp
from .decisions import DisambiguationDecision, InitialDecision, StepDecision
from .errors import DecisionParseError, InvalidInputError, TraceError
from .phases import PHASES, Phase, phase_named
from .protocols import Command, MotionResult, Move, Pose, Stop, Usage

__all__ = [
    "FORMAT",
    "EpisodeResult",
    "ImageRef",
    "StageTimings",
    "StepRecord",
    "StreamTimings",
    "Trace",
    "TraceWriter",
    "read_trace",
]

FORMAT = "fastsmartway-trace/4"
"""The trace format written; version 2 has typed decision, command, motion and pose fields,
version 3 spells the disambiguation phase as everywhere else ("disambiguation"), version 4
counts billed tagging calls of unknown usage (``tagging_usage_unknown``) and says who ended the
episode (``ended_by``)."""

READABLE_FORMATS = ("fastsmartway-trace/2", "fastsmartway-trace/3", FORMAT)
"""The trace formats :func:`read_trace` reads (a /2 trace's "disambiguate" reads as the phase)."""

STAGES = ("perception", "describe", "tagging", "prompt", "inference", "parse", "actuation")

Decision = InitialDecision | StepDecision | DisambiguationDecision


def command_to_json(command: Command) -> dict[str, Any]:
    """``{"type": "stop"}`` or ``{"type": "move", "turn_deg": ..., "forward_m": ...}``."""
    if isinstance(command, Stop):
        return {"type": "stop"}
    return {"type": "move", "turn_deg": command.turn_deg, "forward_m": command.forward_m}


def _command_from_json(value: Any) -> Any:
    if isinstance(value, (Move, Stop)) or not isinstance(value, dict):
        return value
    kind = value.get("type")
    if kind == "stop" and len(value) == 1:
        return Stop()
    if kind == "move" and set(value) == {"type", "turn_deg", "forward_m"}:
        return Move(value["turn_deg"], value["forward_m"])
    raise ValueError(f"expected a move or stop command, got {value!r:.80}")


CommandField = Annotated[
    Move | Stop,
    BeforeValidator(_command_from_json),
    PlainSerializer(command_to_json, return_type=dict),
]


def _decision_to_json(decision: Any) -> Any:
    if isinstance(decision, (InitialDecision, StepDecision, DisambiguationDecision)):
        return decision.to_json_dict()
    return decision


DecisionField = Annotated[
    Decision | None, PlainSerializer(_decision_to_json, return_type=dict | None)
]


class _Record(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", arbitrary_types_allowed=False)


class StageTimings(_Record):
    """Seconds spent per stage of one step (``total`` is the whole ``step()`` call)."""

    perception: float = 0.0
    describe: float = 0.0
    tagging: float = 0.0
    prompt: float = 0.0
    inference: float = 0.0
    parse: float = 0.0
    actuation: float = 0.0
    total: float = 0.0


class StreamTimings(_Record):
    """Seconds from sending a streamed request: to its first text (``first_token_s``), to the
    start of the motion on the reply's action keys (``action_s``; None when the step waited for
    the whole reply), and to the reply's end (``complete_s``)."""

    first_token_s: float | None = None
    action_s: float | None = None
    complete_s: float = 0.0


def _phase_name(value: Any) -> Any:
    if isinstance(value, (str, Phase)):
        try:
            return phase_named(value, legacy=True).value
        except InvalidInputError as err:
            raise ValueError(str(err)) from None
    return value


class ImageRef(_Record):
    """An image of a step's prompt kept beside its trace (``Navigator(keep_images=True)``).

    Attributes:
        path: relative to the trace's folder (``<trace stem>.images/step-003-02.jpg``).
        sha256: of the file's bytes (the JPEG as sent, or as encoded for the trace).
        label: the prompt's label ("Image 2 (go forward)").
    """

    path: str
    sha256: str
    label: str = ""


class StepRecord(_Record):
    """Everything one ``Navigator.step()`` did.

    Attributes:
        index: 0 for the episode's first step.
        phase: the phase the decision was asked in.
        yaws_deg: the yaws observed.
        sentences: the spatial sentences shown.
        tags: the object names per image shown.
        images: the prompt's images kept beside the trace, in prompt order (empty unless the
            navigator keeps them).
        tagging_calls: the tagger's calls for this step (0 without a tagger).
        tagging_usage: the tokens those calls spent (a tagger that asks a model), counted
            apart from ``usage`` (the decision's) and added to the run's cost; a call abandoned
            past its deadline is counted with the step during which it ended.
        tagging_usage_unknown: billed tagging calls whose tokens are unknown (the server
            reported none, or the call had not ended when the episode did).
        prompt_chars, prompt_images: size of the first prompt sent.
        replies: every raw reply, re-asks included, in order.
        problems: the parse problems of each unusable reply, in order.
        decision: the parsed decision of the phase (serialised with the
            reply's exact keys), or None.
        failure: why no decision could be had, or None.
        command: the command sent, or None (no motion).
        clamps: limits applied to the forward distance.
        notes: rules that fired (anti-stuck, confusion, budgets, fallbacks).
        motion: what the robot reported, or None (nothing executed).
        pose: the robot's pose after the step, if it reports one.
        model: the model that answered.
        usage: tokens over all attempts; None where the server reported none.
        timings: seconds per stage.
        stream: time to first token, to action and to the end of a streamed
            reply (None when the reply was not streamed).
        done_reason: set on the step that ended the episode.
        error_type: the class of the exception behind the step's failure or the episode's
            end (``"AuthenticationError"``, ``"SimulatorError"``, ...), None otherwise.
        ended_by: on the step that ended the episode, who ended it: ``"agent"`` (a stop,
            max_steps, the model's unusable answers; scored) or ``"infrastructure"`` (a server,
            the simulator, the robot, a defect, an interrupt; an error row), decided by the
            exception's type where it was caught (``errors.ending_of``). None on other steps
            and in traces older than format 4.
    """

    index: int
    phase: Annotated[Literal["initial", "step", "disambiguation"], BeforeValidator(_phase_name)]
    yaws_deg: list[float]
    sentences: list[str] = Field(default_factory=list)
    tags: list[list[str]] = Field(default_factory=list)
    images: list[ImageRef] = Field(default_factory=list)
    tagging_calls: int = 0
    tagging_usage: Usage | None = None
    tagging_usage_unknown: int = 0
    prompt_chars: int = 0
    prompt_images: int = 0
    replies: list[str] = Field(default_factory=list)
    problems: list[list[str]] = Field(default_factory=list)
    decision: DecisionField = None
    failure: str | None = None
    command: CommandField | None = None
    clamps: list[Clamp] = Field(default_factory=list)
    notes: list[str] = Field(default_factory=list)
    motion: MotionResult | None = None
    pose: Pose | None = None
    model: str | None = None
    usage: Usage | None = None
    timings: StageTimings = Field(default_factory=StageTimings)
    stream: StreamTimings | None = None
    done_reason: str | None = None
    error_type: str | None = None
    ended_by: Literal["agent", "infrastructure"] | None = None

    @field_validator("decision", mode="plain")
    @classmethod
    def _decision_of_phase(cls, value: Any, info: ValidationInfo) -> Any:
        # a decision read back from JSON is validated as its phase's type, with the
        # optional keys it carries (Prediction, Confuse) telling which mechanisms were on and
        # an Instruction Progress that may be empty (the lean profile's, docs/design.md,
        # "Traces"); a decision the parser made is already valid for what was asked
        phase = info.data.get("phase")
        spec = PHASES[Phase(phase)] if isinstance(phase, str) else None
        if value is None:
            return None
        if spec is not None and type(value) is spec.decision_type:
            return value
        if spec is None or not isinstance(value, dict):
            raise ValueError(f"expected a decision object of phase {phase!r}")
        try:
            return spec.restore(value)
        except DecisionParseError as err:
            raise ValueError(
                f"not a valid {spec.name} decision: {'; '.join(err.problems)}"
            ) from None

    def comparable(self) -> dict[str, Any]:
        """The record without its timings: what a replay must reproduce exactly."""
        return self.model_dump(mode="json", exclude={"timings", "stream"})


def sum_usage(usages: list[Usage | None]) -> Usage | None:
    """The sum of the reported usages; None when none was reported."""
    reported = [u for u in usages if u is not None]
    if not reported:
        return None
    total = reported[0]
    for usage in reported[1:]:
        total = total + usage
    return total


class EpisodeResult(_Record):
    """A finished (or interrupted) episode.

    ``mean_timings`` is the per-step mean of each stage, as in the paper's
    Table I (perception time against inference time per step). ``usage`` is
    None when the MLLM reported no token counts.
    """

    instruction: str
    records: list[StepRecord]
    done_reason: str | None
    stop_called: bool
    steps: int
    decisions: int
    usage: Usage | None
    mean_timings: StageTimings
    total_seconds: float

    @classmethod
    def from_records(
        cls, instruction: str, records: list[StepRecord], done_reason: str | None, stop_called: bool
    ) -> EpisodeResult:
        n = len(records)
        means = {
            stage: sum(getattr(r.timings, stage) for r in records) / n if n else 0.0
            for stage in STAGES
        }
        means["total"] = sum(r.timings.total for r in records) / n if n else 0.0
        return cls(
            instruction=instruction,
            records=records,
            done_reason=done_reason,
            stop_called=stop_called,
            steps=n,
            decisions=sum(1 for r in records if r.decision is not None),
            usage=sum_usage([r.usage for r in records]),
            mean_timings=StageTimings(**means),
            total_seconds=sum(r.timings.total for r in records),
        )


# ----------------------------------------------------------------------------- trace files


class TraceWriter:
    """Writes one episode's trace to ``path``, which must not exist yet.

    Each line is flushed and synced as it is written, so a crash loses at
    most the step in flight. Use as a context manager, or call :meth:`close`.
    Never receives secrets: it writes what the navigator gives it (config,
    instruction, records), none of which holds an API key.

    Raises:
        TraceError: ``path`` exists already (a trace is never overwritten or
            interleaved) or cannot be created.
    """

    def __init__(self, path: str | os.PathLike[str], header: dict[str, Any]) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file: IO[str] | None = self.path.open("x", encoding="utf-8")
        except FileExistsError as err:
            raise TraceError(
                f"{self.path}: a trace exists there already; traces are never overwritten"
            ) from err
        except OSError as err:
            raise TraceError(f"{self.path}: cannot create the trace: {err}") from err
        self._write({"type": "header", "format": FORMAT, **header})

    def _write(self, obj: dict[str, Any]) -> None:
        if self._file is None:
            raise TraceError(f"{self.path}: the trace is closed")
        self._file.write(json.dumps(obj, ensure_ascii=False) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def step(self, record: StepRecord) -> None:
        self._write({"type": "step", "record": record.model_dump(mode="json")})

    def result(self, result: EpisodeResult) -> None:
        summary = result.model_dump(mode="json", exclude={"records"})
        self._write({"type": "result", "result": summary})

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> TraceWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class Trace:
    """A trace read back.

    Attributes:
        header: the header line (format, package version, instruction, config).
        records: the complete step records, in order.
        result: the episode result (its records restored), or None when the
            trace ends before the footer (the run was interrupted).
        truncated: the last line was damaged and skipped.
    """

    header: dict[str, Any]
    records: list[StepRecord]
    result: EpisodeResult | None
    truncated: bool

    @property
    def last_step(self) -> StepRecord | None:
        return self.records[-1] if self.records else None


MAX_TRACE_BYTES = 256 * 1024 * 1024
"""The largest trace :func:`read_trace` loads (a guard against a wrong path)."""


def read_trace(path: str | os.PathLike[str]) -> Trace:
    """Load a trace written by :class:`TraceWriter`.

    The one tolerated damage is a cut-off last line, the header included
    (the line being written when the process died): ``truncated`` then says
    so, and a trace cut off in its header reads as an empty ``header``.

    Raises:
        TraceError: with the file and line: not a trace, a foreign format, a
            line that is not a valid header, step or result, a damaged line
            before the last, or a file over :data:`MAX_TRACE_BYTES`.
    """
    from pydantic import ValidationError

    file = Path(path)
    try:
        size = file.stat().st_size
        if size > MAX_TRACE_BYTES:
            raise TraceError(f"{file}: {size} bytes, over the {MAX_TRACE_BYTES}-byte trace limit")
        data = file.read_bytes()
    except OSError as err:
        raise TraceError(f"{file}: cannot read the trace: {err}") from err
    lines = data.split(b"\n")
    if lines and lines[-1] == b"":
        lines.pop()
    if not lines or not any(line.strip() for line in lines):
        raise TraceError(f"{file}: empty file, expected a fastsmartway trace")
    header: dict[str, Any] | None = None
    records: list[StepRecord] = []
    result: EpisodeResult | None = None
    truncated = False
    for number, raw in enumerate(lines, start=1):
        last = number == len(lines)
        try:
            obj = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
            if last and not data.endswith(b"\n"):
                truncated = True  # the line being written when the process died
                break
            raise TraceError(f"{file}:{number}: not a JSON line: {err}") from err
        kind = obj.get("type") if isinstance(obj, dict) else None
        try:
            if number == 1:
                if kind != "header" or obj.get("format") not in READABLE_FORMATS:
                    raise TraceError(
                        f"{file}:1: expected a {FORMAT} header, got {raw[:80].decode('utf-8', 'replace')!r}"
                    )
                header = obj
            elif kind == "step":
                records.append(StepRecord.model_validate(obj.get("record")))
            elif kind == "result" and isinstance(obj.get("result"), dict):
                result = EpisodeResult.model_validate({**obj["result"], "records": records})
            else:
                raise TraceError(f"{file}:{number}: unknown line type {kind!r}")
        except (ValidationError, ValueError, TypeError, RecursionError) as err:
            raise TraceError(f"{file}:{number}: not a valid {kind} line: {err}") from err
    # header is None only when the header itself was the cut-off last line
    return Trace(header or {}, records, result, truncated)
