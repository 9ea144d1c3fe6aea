"""What the navigator records: one :class:`StepRecord` per decision and an :class:`EpisodeResult`.

Pydantic models, so a record is JSON as it stands (traces are one record a
line) and a trace reads back into the same models.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["ClampRecord", "EpisodeResult", "StageTimings", "StepRecord", "UsageRecord"]

STAGES = ("perception", "describe", "tagging", "prompt", "inference", "parse", "actuation")


class _Record(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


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


class UsageRecord(_Record):
    """Tokens over every attempt of a step (None where the server did not say)."""

    prompt_tokens: int = 0
    completion_tokens: int = 0
    total_tokens: int = 0
    reported: bool = False


class ClampRecord(_Record):
    """A limit applied to the forward distance."""

    reason: str
    requested_m: float
    allowed_m: float


class StepRecord(_Record):
    """Everything one ``Navigator.step()`` did.

    Attributes:
        index: 0 for the episode's first step.
        phase: the phase the decision was asked in.
        yaws_deg: the yaws observed.
        sentences: the spatial sentences shown.
        tags: the object names per image shown.
        prompt_chars, prompt_images: size of the first prompt sent.
        replies: every raw reply, re-asks included, in order.
        problems: the parse problems of each unusable reply, in order.
        decision: the parsed decision (SPEC.md keys), or None.
        failure: why no decision could be had, or None.
        command: ``{"type": "move", "turn_deg", "forward_m"}``, ``{"type": "stop"}`` or None.
        clamps: limits applied to the forward distance.
        notes: rules that fired (anti-stuck, confusion, budgets, fallbacks).
        motion: what the robot reported (``turned_deg``, ``moved_m``, ``collided``).
        pose: the robot's pose after the step (``x``, ``y``, ``yaw_deg``) if it reports one.
        model: the model that answered.
        usage: tokens over all attempts.
        timings: seconds per stage.
        done_reason: set on the step that ended the episode.
    """

    index: int
    phase: Literal["initial", "step", "disambiguate"]
    yaws_deg: list[float]
    sentences: list[str] = Field(default_factory=list)
    tags: list[list[str]] = Field(default_factory=list)
    prompt_chars: int = 0
    prompt_images: int = 0
    replies: list[str] = Field(default_factory=list)
    problems: list[list[str]] = Field(default_factory=list)
    decision: dict[str, Any] | None = None
    failure: str | None = None
    command: dict[str, Any] | None = None
    clamps: list[ClampRecord] = Field(default_factory=list)
    notes: list[str] = Field(default_factory=list)
    motion: dict[str, Any] | None = None
    pose: dict[str, float] | None = None
    model: str | None = None
    usage: UsageRecord = Field(default_factory=UsageRecord)
    timings: StageTimings = Field(default_factory=StageTimings)
    done_reason: str | None = None

    def comparable(self) -> dict[str, Any]:
        """The record without its timings: what a replay must reproduce exactly."""
        return self.model_dump(exclude={"timings"})


class EpisodeResult(_Record):
    """A finished (or interrupted) episode.

    ``mean_timings`` is the per-step mean of each stage, as in the paper's
    Table I (perception time against inference time per step).
    """

    instruction: str
    records: list[StepRecord]
    done_reason: str | None
    stop_called: bool
    steps: int
    decisions: int
    usage: UsageRecord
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
        usage = UsageRecord(
            prompt_tokens=sum(r.usage.prompt_tokens for r in records),
            completion_tokens=sum(r.usage.completion_tokens for r in records),
            total_tokens=sum(r.usage.total_tokens for r in records),
            reported=any(r.usage.reported for r in records),
        )
        return cls(
            instruction=instruction,
            records=records,
            done_reason=done_reason,
            stop_called=stop_called,
            steps=n,
            decisions=sum(1 for r in records if r.decision is not None),
            usage=usage,
            mean_timings=StageTimings(**means),
            total_seconds=sum(r.timings.total for r in records),
        )
