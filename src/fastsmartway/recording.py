"""One step's record from what the step gave, and the prompt's images kept beside the trace.

Who ended the episode (``StepRecord.ended_by``) is decided here once, from data classified by
type where each failure was caught (``errors.ending_of``): the evaluation's outcome table and the
command line read that field, never an exception's name.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from .acting import Acted, Decided
from .agent import Failure, State
from .chat import Prompt
from .errors import Ending
from .images import encode_jpeg
from .perception import Seen, Tagged
from .phases import PhaseSpec
from .records import ImageRef, StageTimings, StepRecord, sum_usage

__all__ = ["StepParts", "build_record", "keep_images"]


@dataclass
class StepParts:
    """What one ``step()`` gave: its phase and views, what it saw, the prompt, the decision and
    what the robot did (None where the step did not get that far), notes, seconds per stage,
    its start on the navigator's clock, what ended the episode (the exception's class, if any,
    and whose ending it is) and the tagging left to count (abandoned calls that ended)."""

    spec: PhaseSpec
    yaws: Sequence[float]
    seen: Seen | None
    prompt: Prompt | None
    decided: Decided | None
    notes: list[str]
    seconds: dict[str, float]
    start: float
    cause: tuple[str | None, Ending] | None
    extra: list[Tagged]


def _ending(step: StepParts, outcome: object, state: State) -> tuple[str | None, Ending | None]:
    """The error class and whose ending it is, for the record that ends the episode."""
    failure = outcome if isinstance(outcome, Failure) else None
    failed_by = None if failure is None else failure.error_type
    if step.cause is not None:
        return step.cause[0] or failed_by, step.cause[1] if state.done else None
    if not state.done:
        return failed_by, None
    if failure is not None and failure.error_type is not None:  # consecutive failures
        return failed_by, failure.ended_by
    return failed_by, "agent"  # a stop, max_steps, unusable replies


def build_record(
    step: StepParts, *, index: int, state: State, images: list[ImageRef], total_s: float
) -> StepRecord:
    """The :class:`~fastsmartway.StepRecord` of step ``index``, with ``state`` the state after it."""
    decided = step.decided
    answer = None if decided is None else decided.answer
    outcome = None if answer is None else answer.outcome
    acted = Acted() if decided is None else decided.acted
    seconds = dict(step.seconds)
    if decided is not None:
        seconds.update(inference=decided.answer.inference_s, parse=decided.answer.parse_s,
                       actuation=acted.actuation_s)  # fmt: skip
    seen = step.seen
    tagging = [*([] if seen is None or seen.tagged is None else [seen.tagged]), *step.extra]
    error_type, ended_by = _ending(step, outcome, state)
    return StepRecord(
        index=index,
        phase=step.spec.name,
        yaws_deg=list(step.yaws),
        sentences=[] if seen is None else list(seen.description.sentences),
        tags=[] if seen is None else seen.tags,
        images=images,
        tagging_calls=sum(t.calls for t in tagging),
        tagging_usage=sum_usage([t.usage for t in tagging]),
        tagging_usage_unknown=sum(t.usage_unknown for t in tagging),
        prompt_chars=0 if step.prompt is None else step.prompt.char_count,
        prompt_images=0 if step.prompt is None else step.prompt.image_count,
        replies=[] if answer is None else list(answer.replies),
        problems=[] if answer is None else [list(p) for p in answer.problems],
        decision=None if isinstance(outcome, Failure) else outcome,
        failure=f"{outcome.kind}: {outcome.message}" if isinstance(outcome, Failure) else None,
        command=None if decided is None else decided.step.command,
        clamps=[] if decided is None else list(decided.step.clamps),
        notes=step.notes,
        motion=acted.motion,
        pose=acted.pose,
        model=None if answer is None else answer.model,
        usage=None if answer is None else answer.usage,
        timings=StageTimings(total=total_s, **seconds),
        stream=None if answer is None else answer.stream,
        done_reason=state.done_reason if state.done else None,
        error_type=error_type,
        ended_by=ended_by,
    )


def keep_images(prompt: Prompt, trace: Path, index: int, notes: list[str]) -> list[ImageRef]:
    """The prompt's images written beside ``trace`` (``<stem>.images/step-NNN-KK.jpg``), as
    sent; a write that fails is a note and the trace goes on without them."""
    folder = trace.with_suffix(".images")
    kept = []
    try:
        folder.mkdir(exist_ok=True)
        parts = [part for message in prompt for part in message.images]
        for k, part in enumerate(parts, start=1):
            data = encode_jpeg(part.image)  # JPEG bytes as given; an array at quality 85
            name = f"step-{index:03d}-{k:02d}.jpg"
            (folder / name).write_bytes(data)
            digest = hashlib.sha256(data).hexdigest()
            kept.append(ImageRef(path=f"{folder.name}/{name}", sha256=digest, label=part.label))
    except OSError as err:  # the trace goes on without them, and says so
        notes.append(f"images not kept beside the trace: {err}")
    return kept
