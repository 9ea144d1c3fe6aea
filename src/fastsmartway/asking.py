"""Asking the MLLM for one decision: whole replies with re-asks under a deadline, or a streamed
reply whose action keys start the motion early; each returns a frozen answer.

The navigator decides what an answer means for the robot; nothing here moves it.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .agent import Failure
from .chat import Prompt
from .errors import DecisionParseError, DecisionTimeoutError, ending_of
from .phases import Decision
from .protocols import MLLM, Completion, Usage
from .reader import ReplyReader
from .records import StreamTimings, sum_usage
from .tasks import TaskScope

__all__ = [
    "Answer",
    "StreamCancelledError",
    "Streamed",
    "ask",
    "complete_within",
    "error_text",
    "stream_reply",
]

Clock = Callable[[], float]
Parse = Callable[[str], Decision]
Reask = Callable[[Prompt, str, DecisionParseError], Prompt]


class StreamCancelledError(Exception):
    """The rest of a streamed reply was abandoned because the motion it started failed."""


def error_text(err: BaseException) -> str:
    """``"TypeName: message"``, the form every recorded failure takes."""
    return f"{type(err).__name__}: {err}"


@dataclass(frozen=True, slots=True)
class Answer:
    """What asking gave: the outcome, every raw reply and its problems, tokens, seconds.

    ``outcome`` is the parsed decision, a :class:`~fastsmartway.Failure`, or None when the
    motion started on a streamed reply's action keys and the rest of the reply was unusable
    (``problems`` then says why).
    """

    outcome: Decision | Failure | None
    replies: tuple[str, ...] = ()
    problems: tuple[tuple[str, ...], ...] = ()
    usage: Usage | None = None
    model: str | None = None
    inference_s: float = 0.0
    parse_s: float = 0.0
    stream: StreamTimings | None = None
    notes: tuple[str, ...] = ()


def complete_within(
    mllm: MLLM,
    prompt: Prompt,
    schema: dict[str, Any] | None,
    deadline_s: float | None,
    scope: TaskScope | None = None,
) -> Any:
    """``mllm.complete(...)``, given up on after ``deadline_s`` seconds (None: no deadline).

    Under a deadline the call runs as a task of ``scope`` (the episode's, which joins it when
    the episode ends; a scope of its own when None). A call past its deadline keeps running
    (Python cannot stop it); its answer, if it ever comes, is dropped.
    """
    if deadline_s is None:
        return mllm.complete(prompt, response_schema=schema)
    owner = TaskScope("a decision call") if scope is None else scope
    task = owner.start("fastsmartway-decision", _complete, mllm, prompt, schema)
    if not task.wait(deadline_s):
        raise DecisionTimeoutError(f"the MLLM gave no answer within {deadline_s:g} s")
    return task.result()


def _complete(mllm: MLLM, prompt: Prompt, schema: dict[str, Any] | None) -> Any:
    return mllm.complete(prompt, response_schema=schema)


def ask(
    mllm: MLLM,
    prompt: Prompt,
    schema: dict[str, Any] | None,
    parse: Parse,
    reask: Reask,
    *,
    attempts: int,
    deadline_s: float | None,
    clock: Clock,
    first: Completion | None = None,
    scope: TaskScope | None = None,
) -> Answer:
    """Ask until a reply parses, at most ``attempts`` times, each unusable reply answered
    with a re-ask listing its problems; all within ``deadline_s`` seconds.

    ``first``: a whole reply already had (a streamed one), judged as the first attempt.
    ``scope``: where a call under the deadline runs (:func:`complete_within`).
    """
    replies: list[str] = []
    problems: list[tuple[str, ...]] = []
    usages: list[Usage | None] = []
    notes: list[str] = []
    model, current, inference, parsing = None, prompt, 0.0, 0.0
    outcome: Decision | Failure = Failure("mllm", "no attempt was made")
    deadline = None if deadline_s is None else clock() + deadline_s
    for _attempt in range(attempts):
        remaining = None if deadline is None else max(0.0, deadline - clock())
        t = clock()
        got = _call(mllm, current, schema, remaining, scope, first)
        first, inference = None, inference + clock() - t
        if isinstance(got, Failure):
            outcome = got
            break
        replies.append(got.text)
        model = got.model or model
        usages.append(got.usage)
        notes.extend(got.notes)
        t = clock()
        try:
            outcome = parse(got.text)
            break
        except DecisionParseError as err:
            problems.append(tuple(err.problems))
            outcome = Failure("parse", "; ".join(err.problems))
            current = reask(current, got.text, err)
        finally:
            parsing += clock() - t
    return Answer(
        outcome=_final(outcome, len(replies)), replies=tuple(replies), problems=tuple(problems),
        usage=sum_usage(usages), model=model, inference_s=inference, parse_s=parsing,
        notes=tuple(notes),
    )  # fmt: skip


def _call(
    mllm: MLLM,
    prompt: Prompt,
    schema: dict[str, Any] | None,
    remaining_s: float | None,
    scope: TaskScope | None,
    first: Completion | None,
) -> Completion | Failure:
    """One attempt's reply (``first`` when already had, a streamed one), or the failure that
    ends the asking, classified by type where it is caught (``errors.ending_of``)."""
    try:
        completion = first or complete_within(mllm, prompt, schema, remaining_s, scope)
    except Exception as err:  # recorded as a failed step, never swallowed
        return Failure("mllm", error_text(err), type(err).__name__, ending_of(err))
    if not isinstance(completion, Completion):
        return Failure("mllm", f"the MLLM returned {type(completion).__name__}, not a Completion",
                       "TypeError", "infrastructure")  # fmt: skip
    return completion


def _final(outcome: Decision | Failure, attempts: int) -> Decision | Failure:
    """The outcome as recorded: a parse failure says how many replies were tried."""
    if isinstance(outcome, Failure) and outcome.kind == "parse":
        message = f"no usable reply after {attempts} attempts; last problems: {outcome.message}"
        return Failure("parse", message)
    return outcome


def _action_of(reader: ReplyReader) -> tuple[Decision | None, bool]:
    """The reply's action once its keys are whole and valid; (None, True) when they are whole
    and invalid (the whole reply is then judged as usual), (None, False) until then."""
    if not reader.action_complete:
        return None, False
    try:
        decision = reader.action()
    except DecisionParseError:
        return None, True
    return decision, decision is None


def _close(stream: Any) -> None:
    close = getattr(stream, "close", None)
    if callable(close):
        close()


@dataclass(frozen=True, slots=True)
class Streamed:
    """What streaming one reply gave.

    Attributes:
        early: the decision the motion was started on (its action keys), or None.
        text: the reply's text as it arrived.
        completion: the whole reply, when the stream ended cleanly.
        error: the stream's error, when it failed.
        inference_s: seconds from the request to the reply's end.
        timings: to the first text, to the action, to the end.
    """

    early: Decision | None
    text: str
    completion: Completion | None
    error: BaseException | None
    inference_s: float
    timings: StreamTimings


def _check_going(cancel: threading.Event | None, deadline_s: float | None, elapsed: float) -> None:
    """Raise when a stream must end: the motion it started failed, or the deadline passed."""
    if cancel is not None and cancel.is_set():
        raise StreamCancelledError("the motion started on the action keys failed")
    if deadline_s is not None and elapsed > deadline_s:
        raise DecisionTimeoutError(f"the streamed reply was not whole within {deadline_s:g} s")


def stream_reply(
    mllm: Any,
    prompt: Prompt,
    schema: dict[str, Any] | None,
    reader: ReplyReader,
    clock: Clock,
    on_action: Callable[[Decision], None] | None,
    cancel: threading.Event | None = None,
    deadline_s: float | None = None,
) -> Streamed:
    """Stream the reply into ``reader``; call ``on_action`` once, as soon as the action keys
    are whole and valid (``docs/latency.md``), and read the rest while it acts (None: read the
    whole reply, acting on nothing).

    Action keys that do not make a valid decision are not acted on: the whole reply is then
    judged as usual. An exception of ``on_action`` ends the stream and is raised; ``cancel``
    set (the motion failed) or ``deadline_s`` passed ends it at the next delta, closed, as a
    stream error (a stream sending nothing is bounded by the client's own timeout).
    """
    first_token: float | None = None
    action_at: float | None = None
    early: Decision | None = None
    early_failed = False
    error: BaseException | None = None
    acting: BaseException | None = None
    stream: Any = None
    start = clock()
    try:
        stream = mllm.stream(prompt, response_schema=schema)
        for delta in stream:
            _check_going(cancel, deadline_s, clock() - start)
            if first_token is None:
                first_token = clock() - start
            reader.feed(delta if isinstance(delta, str) else "")
            if on_action is None or early is not None or early_failed:
                continue
            decision, early_failed = _action_of(reader)
            if decision is None:
                continue
            action_at = clock() - start
            early = decision
            try:
                on_action(decision)
            except BaseException as err:  # raised below, once the stream is closed
                acting = err
                break
    except Exception as err:  # a stream error: typed, recorded by the caller
        error = err
    except BaseException:  # an interrupt: the connection is closed on the way out
        _close(stream)
        raise
    if acting is not None or error is not None:
        _close(stream)
    if acting is not None:
        raise acting
    ended = clock() - start
    completion = stream.completion if error is None and stream is not None else None
    timings = StreamTimings(first_token_s=first_token, action_s=action_at, complete_s=ended)
    return Streamed(early, reader.text, completion, error, ended, timings)
