"""The imperative shell: a :class:`Navigator` that observes, describes, asks, parses and acts.

Robot stacks call :meth:`Navigator.step` from their own loop (one decision a
call); :meth:`Navigator.run` loops until the episode ends. Every step yields a
:class:`~fastsmartway.StepRecord`; nothing the MLLM, the parser or the tagger
raises escapes ``step()`` unrecorded.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import hashlib
import os
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from . import _checks, agent
from ._version import __version__
from .agent import AgentConfig, Failure, Phase, State, Transition
from .asking import Answer, Streamed, ask, error_text, stream_reply
from .camera import View, wrap_deg
from .chat import Prompt
from .clearance import ObstacleScan, merge_scans, obstacles_of, remember_obstacles
from .decisions import UpdatedHistory
from .describe import (
    SpatialDescription,
    frontal_description,
    panorama_description,
    scan_views,
)
from .errors import DecisionParseError, FastSmartWayError, InvalidInputError, NavigationError
from .images import encode_jpeg
from .phases import PHASES, Decision, PhaseSpec, ReplyRules, spec_of
from .protocols import (
    MLLM,
    MotionResult,
    Move,
    NoTagger,
    Pose,
    PoseReporter,
    Robot,
    Sensor,
    Stop,
    StreamingMLLM,
    Tagger,
    Usage,
)
from .reader import ReplyReader
from .records import EpisodeResult, ImageRef, StageTimings, StepRecord, TraceWriter
from .render import Observation, PromptLibrary

__all__ = ["Navigator"]


def _executed(executed: Decision, final: Decision, notes: list[str]) -> Decision:
    """The decision to record for an early-acted step: the whole reply's, unless its action
    differs from the one executed, which is then recorded (with the whole reply's history)
    and the difference noted; never a decision that was not executed as if it were."""
    spec = spec_of(final)
    # what moved the robot; the free text (Thought, Prediction) is the whole reply's, which the
    # client has redacted
    keys = [k for k in spec.action_keys(ReplyRules(1000)) if k not in ("Thought", "Prediction")]
    was, now = executed.to_json_dict(), final.to_json_dict()
    changed = [k for k in keys if k in was and was.get(k) != now.get(k)]
    if not changed:
        return final
    notes.append(
        "executed the action keys as they first arrived, but the whole reply differs in "
        + ", ".join(f"{k} ({was.get(k)!r} executed, {now.get(k)!r} in the reply)" for k in changed)
        + ": the record keeps the executed action"
    )
    return spec.restore({**now, **{k: was[k] for k in changed}})


def _same_yaw(a: float, b: float) -> bool:
    return abs(wrap_deg(a - b)) < 1e-6


class _EpisodeEndedError(Exception):
    """Internal: a sensor, prompt or robot failure that ends the episode; ``seconds`` holds the
    stage timings measured before it."""

    def __init__(self, reason: str, error_type: str | None = None, **seconds: float) -> None:
        super().__init__(reason)
        self.error_type = error_type
        self.seconds = seconds


@dataclass(frozen=True, slots=True)
class _Seen:
    """One observation: the views, their description and obstacle scan, the tags, and notes."""

    views: list[View]
    description: SpatialDescription
    obstacles: ObstacleScan
    tags: list[list[str]]
    notes: tuple[str, ...]
    seconds: dict[str, float]
    tagging_calls: int = 0
    tagging_usage: Usage | None = None


@dataclass(frozen=True, slots=True)
class _Tagged:
    """What the tagger gave for one step's images."""

    tags: list[list[str]]
    notes: tuple[str, ...]
    calls: int
    usage: Usage | None
    seconds: float


def _check_injected(**parts: tuple[Any, str]) -> None:
    """Each injected part has its method."""
    for name, (value, method) in parts.items():
        if not callable(getattr(value, method, None)):
            raise InvalidInputError(
                f"{name}: expected an object with a {method}() method, got {value!r}"
            )


def _one_thread(name: str) -> concurrent.futures.ThreadPoolExecutor:
    """A single worker thread (the tagger's beside the decision, the perception's ahead)."""
    return concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix=name)


def _images_of(views: Sequence[View]) -> list[Any]:
    return [view.rgb for view in views]


@dataclass(frozen=True, slots=True)
class _Acted:
    """What executing a command gave: the robot's report and pose, notes, seconds; ``error``
    when the robot failed (the episode then ends)."""

    motion: MotionResult | None = None
    pose: Pose | None = None
    notes: tuple[str, ...] = ()
    actuation_s: float = 0.0
    error: str | None = None
    error_type: str | None = None


@dataclass(frozen=True, slots=True)
class _Decided:
    """A decision's whole effect: the answer, the transition, what the robot did."""

    answer: Answer
    step: Transition
    acted: _Acted
    notes: tuple[str, ...] = ()


class Navigator:
    """Fast-SmartWay's agent loop around injected components.

    Not thread-safe: one navigator runs one episode at a time, stepped from
    one thread (a concurrent ``step()`` raises :class:`~fastsmartway.NavigationError`);
    run episodes in parallel with one navigator each (``docs/navigator.md``).

    Args:
        mllm: the multimodal model (:class:`~fastsmartway.MLLM`).
        sensor: returns views at requested yaws (:class:`~fastsmartway.Sensor`).
        robot: executes moves and stops (:class:`~fastsmartway.Robot`).
        tagger: object names per image; :class:`~fastsmartway.NoTagger` by default.
        config: the agent's settings.
        clock: seconds, monotonic; ``time.perf_counter`` by default (tests
            inject a fake clock).
        library: the prompt templates; the package's by default.
        trace_dir: when given, each episode streams a JSONL trace into this
            folder (created if missing) under a name no other navigator uses
            (``episode-<n>-<pid>-<random>.jsonl``), or use ``reset(..., trace_path=...)``.
        keep_images: with a trace, keep each image of each prompt, as sent (a JPEG), in a
            folder beside it (``<trace stem>.images/``), referenced from the step record by
            relative path and SHA-256 (``StepRecord.images``; docs/viewer.md).
        decision_timeout_s: when given, a decision whose MLLM calls (re-asks
            included) take longer fails, with no motion.
        early_action: with a :class:`~fastsmartway.StreamingMLLM` (an
            ``OpenAIChat(..., stream=True)``), stream the reply and start the
            motion as soon as its action keys are whole (``docs/latency.md``);
            False always waits for the whole reply.
    """

    def __init__(
        self,
        mllm: MLLM,
        sensor: Sensor,
        robot: Robot,
        tagger: Tagger | None = None,
        config: AgentConfig | None = None,
        clock: Callable[[], float] = time.perf_counter,
        library: PromptLibrary | None = None,
        trace_dir: str | os.PathLike[str] | None = None,
        decision_timeout_s: float | None = None,
        early_action: bool = True,
        keep_images: bool = False,
    ) -> None:
        _check_injected(mllm=(mllm, "complete"), sensor=(sensor, "observe"),
                        robot=(robot, "execute"))  # fmt: skip
        self.mllm = mllm
        self.sensor = sensor
        self.robot = robot
        self.tagger: Tagger = NoTagger() if tagger is None else tagger
        if not callable(getattr(self.tagger, "tag", None)):
            raise InvalidInputError(
                f"tagger: expected an object with a tag() method, got {tagger!r}"
            )
        self.config = AgentConfig() if config is None else config
        if not isinstance(self.config, AgentConfig):
            raise InvalidInputError(f"config: expected an AgentConfig, got {type(config).__name__}")
        self.clock = clock
        self.library = PromptLibrary() if library is None else library
        self.trace_dir = None if trace_dir is None else os.fspath(trace_dir)
        self.keep_images = bool(keep_images)
        if decision_timeout_s is not None:
            decision_timeout_s = _checks.non_negative(
                "decision_timeout_s", decision_timeout_s, "seconds"
            )
        self.decision_timeout_s = decision_timeout_s
        self.early_action = _checks.boolean("early_action", early_action)
        # an MLLM streams when it has stream() and does not say otherwise (OpenAIChat streams
        # when made with stream=True)
        self._streams = (
            self.early_action
            and isinstance(mllm, StreamingMLLM)
            and getattr(mllm, "streaming", True) is not False
        )
        self._instruction: str | None = None
        self._state: State = agent.initial_state()
        self._records: list[StepRecord] = []
        self._trace: TraceWriter | None = None
        self._episodes = 0
        self._busy = threading.Lock()
        self._tagging: concurrent.futures.ThreadPoolExecutor | None = None
        self._looking: concurrent.futures.ThreadPoolExecutor | None = None
        self._ahead: tuple[tuple[float, ...], concurrent.futures.Future[_Seen]] | None = None
        self._pending_tags: concurrent.futures.Future[_Tagged] | None = None
        self._memory: list[ObstacleScan] = []

    # -- episode control -----------------------------------------------------------

    @property
    def state(self) -> State:
        """The agent's current (immutable) state."""
        return self._state

    @property
    def done(self) -> bool:
        return self._state.done

    @property
    def records(self) -> list[StepRecord]:
        return list(self._records)

    @property
    def trace_path(self) -> str | None:
        """The current episode's trace file, if one is being written."""
        return None if self._trace is None else str(self._trace.path)

    def reset(self, instruction: str, *, trace_path: str | os.PathLike[str] | None = None) -> None:
        """Start a new episode for ``instruction``; the next ``step()`` is the initial panorama.

        Raises:
            InvalidInputError: the instruction is empty or not text.
            TraceError: the trace file exists already or cannot be created.
            NavigationError: called while a ``step()`` runs (the step would land in the new
                episode's trace and the new episode would skip its panorama).
        """
        if not isinstance(instruction, str) or not instruction.strip():
            raise InvalidInputError(f"instruction: expected a non-empty str, got {instruction!r}")
        if not self._busy.acquire(blocking=False):
            raise NavigationError(
                "reset() called while a step() of this Navigator is running; wait for it"
            )
        try:
            self._reset(instruction, trace_path)
        finally:
            self._busy.release()

    def _reset(self, instruction: str, trace_path: str | os.PathLike[str] | None) -> None:
        self._close_trace()
        self._drop_look_ahead()
        self._instruction = instruction
        self._state = agent.initial_state()
        self._records = []
        self._memory = []
        self._episodes += 1
        if trace_path is None and self.trace_dir is not None:
            unique = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
            trace_path = os.path.join(self.trace_dir, f"episode-{self._episodes}-{unique}.jsonl")
        if trace_path is not None:
            self._trace = TraceWriter(
                trace_path,
                {
                    "package_version": __version__,
                    "instruction": instruction,
                    "config": self.config.to_dict(),
                    "mllm": type(self.mllm).__name__,
                    "tagger": type(self.tagger).__name__,
                },
            )

    def run(
        self, instruction: str, *, trace_path: str | os.PathLike[str] | None = None
    ) -> EpisodeResult:
        """Reset, then step until the episode ends; returns the episode's result.

        On any exception or interrupt (``KeyboardInterrupt`` included) the robot
        is sent a Stop on the way out (best effort) and the trace is closed
        (still readable); the exception then propagates.
        """
        self.reset(instruction, trace_path=trace_path)
        try:
            while not self.done:
                self.step()
        except BaseException:
            # best effort: the exception on its way out is what the caller must see
            with contextlib.suppress(BaseException):
                self.robot.execute(Stop())
            self._close_trace()
            raise
        return self.result()

    def result(self) -> EpisodeResult:
        """The episode so far (complete once ``done``)."""
        if self._instruction is None:
            raise NavigationError("result() before reset(): no episode has started")
        return EpisodeResult.from_records(
            self._instruction, list(self._records), self._state.done_reason, self._state.stop_called
        )

    def close(self) -> None:
        """Close the current trace file, if any (an unfinished episode's trace stays readable),
        and end the worker threads (an unfinished tagging is not waited for)."""
        self._close_trace()
        self._end_threads()

    def _end_threads(self) -> None:
        """No worker outlives the episode: what is queued is cancelled, a running call (a
        tagger's request) finishes on its own and its thread then ends; none is waited for."""
        self._drop_look_ahead()
        for pool in (self._tagging, self._looking):
            if pool is not None:
                pool.shutdown(wait=False, cancel_futures=True)
        self._tagging = self._looking = None

    def __enter__(self) -> Navigator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _close_trace(self) -> None:
        if self._trace is not None:
            self._trace.close()
            self._trace = None

    # -- one step ------------------------------------------------------------------

    def step(self) -> StepRecord:
        """One decision: observe -> describe -> tag -> render -> ask -> parse (re-ask) ->
        transition -> act. Returns the step's record.

        Every failure of a component (an exception of the sensor, tagger, MLLM,
        parser or robot, a reply of the wrong type) is recorded in the step's
        record; none escapes. Interrupts (``KeyboardInterrupt``) propagate after
        the step's record is written.

        Raises:
            NavigationError: before ``reset()``, after the episode ended, or
                while another thread is inside ``step()`` or ``reset()``.
        """
        if not self._busy.acquire(blocking=False):
            raise NavigationError(
                "step() called while another step() of this Navigator is running; "
                "a Navigator is not thread-safe (use one per thread)"
            )
        try:
            return self._step()
        finally:
            self._busy.release()

    def _step(self) -> StepRecord:
        if self._instruction is None:
            raise NavigationError("step() before reset(): call reset(instruction) first")
        if self._state.done:
            raise NavigationError(
                f"the episode is done ({self._state.done_reason}); call reset() to start another"
            )
        state = self._state
        spec = PHASES[state.phase]
        yaws = self.config.panorama_yaws_deg if spec.panorama else self.config.frontal_yaws_deg
        start = self.clock()
        seconds: dict[str, float] = {}
        notes: list[str] = []
        seen: _Seen | None = None
        prompt: Prompt | None = None
        decided: _Decided | None = None
        interrupt: BaseException | None = None
        ended_by: str | None = None  # the class of the exception that ended the episode
        try:
            seen = self._look(yaws, spec.panorama, notes)
            seconds.update(seen.seconds)
            notes.extend(seen.notes)
            # the prompt's observed objects are those of the steps before this one (the
            # paper's "contextual information from the previous step"); this step's tags are
            # shown with its images (inline) and join the observed objects for the next step
            prompt, seconds["prompt"] = self._render(state, seen)
            decided = self._decide(prompt, spec, state, seen)
            notes.extend(decided.notes)
            if self._pending_tags is not None:
                seen = self._collect_tags(seen, decided.step.state.done, notes)
                seconds["tagging"] = seen.seconds.get("tagging", 0.0)
            self._state = agent.observe_objects(
                decided.step.state, seen.tags, self.config.max_observed_objects
            )
            self._remember(seen.obstacles, decided.acted.motion)
            if decided.acted.error is not None:
                raise _EpisodeEndedError(decided.acted.error, decided.acted.error_type)
        except _EpisodeEndedError as end:
            seconds.update(end.seconds)
            ended_by = end.error_type
            self._end(notes, str(end), stop=True)
        except (KeyboardInterrupt, SystemExit) as err:
            interrupt, ended_by = err, type(err).__name__
            self._end(notes, f"interrupted ({type(err).__name__})", stop=False)
        except Exception as err:  # a defect: recorded, the episode ends, the robot is stopped
            ended_by = type(err).__name__
            self._end(notes, f"internal error: {error_text(err)}", stop=True)
        self._abandon_tags(notes)  # the episode ended before its tags were collected
        record = self._record(spec, yaws, seen, prompt, decided, notes, seconds, start, ended_by)
        if self._state.done:
            self._end_threads()
        self._keep(record)
        if interrupt is not None:
            raise interrupt
        return record

    # -- perceive and render -------------------------------------------------------

    def _perceive(self, yaws: Sequence[float], panorama: bool, *, tag: bool = True) -> _Seen:
        """Views at ``yaws``, described, scanned for obstacles and tagged.

        Raises:
            _EpisodeEndedError: the sensor failed or its views are unusable.
        """
        t = self.clock()
        try:
            views = list(self.sensor.observe(list(yaws)))
        except Exception as err:  # a sensor failure ends the episode, recorded
            reason = f"sensor error: {error_text(err)}"
            raise _EpisodeEndedError(
                reason, type(err).__name__, perception=self.clock() - t
            ) from err
        perception = self.clock() - t
        if len(views) != len(yaws) or not all(
            isinstance(v, View) and _same_yaw(v.yaw_deg, y)
            for v, y in zip(views, yaws, strict=False)
        ):
            got = [getattr(v, "yaw_deg", type(v).__name__) for v in views]
            raise _EpisodeEndedError(
                f"sensor error: asked for views at yaws {list(yaws)}, got {got}",
                "InvalidInputError",
                perception=perception,
            )
        t = self.clock()
        try:
            # one scan of every column of every view serves the sentences and the safety
            # clamp (docs/safety.md)
            scan = scan_views(views, self.config.describer)
            describe = panorama_description if panorama else frontal_description
            description, obstacles = describe(scan), obstacles_of(scan)
        except InvalidInputError as err:
            raise _EpisodeEndedError(
                f"sensor error: unusable views: {err}",
                type(err).__name__,
                perception=perception,
                describe=self.clock() - t,
            ) from err
        seconds = {"perception": perception, "describe": self.clock() - t}
        missing = [i for i, view in enumerate(views) if view.rgb is None]
        if missing:
            raise _EpisodeEndedError(
                f"sensor error: views {missing} have no RGB image for the prompt",
                "InvalidInputError",
                **seconds,
            )
        if not tag:
            return _Seen(views, description, obstacles, [[] for _ in views], (), seconds)
        tagged = self._run_tagger(_images_of(views))
        seconds["tagging"] = tagged.seconds
        return _Seen(views, description, obstacles, tagged.tags, tagged.notes, seconds,
                     tagged.calls, tagged.usage)  # fmt: skip

    def _look(self, yaws: Sequence[float], panorama: bool, notes: list[str]) -> _Seen:
        """This step's views: the perception started ahead (during the previous reply's
        stream) or now; with tags beside the decision, the tagger is started on them."""
        ahead = self._take_look_ahead(yaws, panorama)
        if ahead is not None:  # started while the previous reply was streaming
            seen = ahead.result()
            notes.append("perception started as the previous motion ended, during its stream")
        else:
            seen = self._perceive(yaws, panorama, tag=not self._tags_beside)
        if self._tags_beside:  # the tagger works while the model decides (docs/latency.md)
            self._tagging = self._tagging or _one_thread("fastsmartway-tagging")
            self._pending_tags = self._tagging.submit(self._run_tagger, _images_of(seen.views))
        return seen

    @property
    def _tags_beside(self) -> bool:
        return self.config.tagging == "beside" and not isinstance(self.tagger, NoTagger)

    def _run_tagger(self, images: list[Any]) -> _Tagged:
        """The images' tags, with notes, the tagger's calls (0 for NoTagger), its usage (a
        tagger that asks a model says it in ``last_usage``) and its seconds. Never raises: a
        failure is the recorded fallback of no tags."""
        t = self.clock()
        calls = 0 if isinstance(self.tagger, NoTagger) else 1
        try:
            tags = self.tagger.tag(images)
            usage = getattr(self.tagger, "last_usage", None)
            usage = usage if isinstance(usage, Usage) else None
            if len(tags) != len(images) or not all(
                isinstance(names, (list, tuple)) and all(isinstance(n, str) for n in names)
                for names in tags
            ):
                raise InvalidInputError(
                    f"tagger: expected {len(images)} lists of names, got {tags!r:.120}"
                )
            kept = [list(names) for names in tags]
            return _Tagged(kept, (), calls, usage, self.clock() - t)
        except Exception as err:  # recorded fallback: the step goes on without tags
            note = f"tagging failed, continuing without object tags: {error_text(err)}"
            return _Tagged([[] for _ in images], (note,), calls, None, self.clock() - t)

    def _look_ahead(self, step: Transition) -> None:
        """The early motion has ended and the reply is still streaming: start the next
        frontal step's perception now, when the next step is one (docs/latency.md)."""
        if not self.config.look_ahead or step.state.phase is not Phase.STEP:
            return
        self._looking = self._looking or _one_thread("fastsmartway-perception")
        yaws = tuple(float(y) for y in self.config.frontal_yaws_deg)
        look = self._looking.submit(self._perceive, yaws, False, tag=not self._tags_beside)
        self._ahead = (yaws, look)

    def _take_look_ahead(
        self, yaws: Sequence[float], panorama: bool
    ) -> concurrent.futures.Future[_Seen] | None:
        """The perception started ahead for this step, or None (none, or for other views)."""
        ahead, self._ahead = self._ahead, None
        if ahead is None:
            return None
        if panorama or tuple(float(y) for y in yaws) != ahead[0]:
            ahead[1].cancel()
            return None
        return ahead[1]

    def _drop_look_ahead(self) -> None:
        ahead, self._ahead = self._ahead, None
        if ahead is not None:
            ahead[1].cancel()

    def _collect_tags(self, seen: _Seen, done: bool, notes: list[str]) -> _Seen:
        """The step's tags from the concurrent tagger, once the decision is in. At the
        episode's end they are not waited for (nothing would read them)."""
        pending = self._pending_tags
        assert pending is not None
        if done and not pending.done():
            self._abandon_tags(notes)
            return seen
        self._pending_tags = None
        tagged = pending.result()
        notes.extend(tagged.notes)
        return dataclasses.replace(
            seen, tags=tagged.tags, tagging_calls=tagged.calls, tagging_usage=tagged.usage,
            seconds={**seen.seconds, "tagging": tagged.seconds},
        )  # fmt: skip

    def _abandon_tags(self, notes: list[str]) -> None:
        """A tagging beside the decision that nothing will read: not waited for, noted."""
        pending, self._pending_tags = self._pending_tags, None
        if pending is not None:
            pending.cancel()
            notes.append("tagging abandoned: the episode ended before its tags were needed")

    def _render(self, state: State, seen: _Seen) -> tuple[Prompt, float]:
        t = self.clock()
        try:
            observation = Observation.from_views(seen.views, seen.description, seen.tags)
            assert self._instruction is not None
            context = agent.prompt_context(self._instruction, observation, state, self.config)
            return self.library.render(context), self.clock() - t
        except FastSmartWayError as err:
            reason = f"prompt error: {error_text(err)}"
            raise _EpisodeEndedError(reason, type(err).__name__, prompt=self.clock() - t) from err

    # -- ask, transition, act ------------------------------------------------------

    def _decide(self, prompt: Prompt, spec: PhaseSpec, state: State, seen: _Seen) -> _Decided:
        """Ask (streamed with early action when the MLLM streams), transition and act."""
        rules = self.config.reply_rules(spec.phase, len(seen.views))
        schema = spec.schema(rules) if self.config.structured_output else None
        # the clamp sees the current views and the obstacles of the last few observations
        clamp_scan = merge_scans(seen.obstacles, *self._memory)
        first = None
        streamed: Streamed | None = None
        if self._streams:
            decided, streamed = self._stream(prompt, spec, rules, schema, state, seen, clamp_scan)
            if decided is not None:
                return decided
            if streamed.error is not None:  # failed before the action was known: no motion
                failed = Answer(
                    Failure("mllm", error_text(streamed.error), type(streamed.error).__name__),
                    (streamed.text,) if streamed.text else (),
                    inference_s=streamed.inference_s,
                    stream=streamed.timings,
                )
                return self._apply(failed, state, seen.description, clamp_scan)
            first = streamed.completion  # whole, but its action keys were not valid
        answer = ask(
            self.mllm, prompt, schema, lambda text: spec.parse(text, rules),
            self.library.render_reask, attempts=self.config.max_parse_retries + 1,
            deadline_s=self.decision_timeout_s, clock=self.clock, first=first,
        )  # fmt: skip
        if streamed is not None:
            answer = dataclasses.replace(
                answer,
                inference_s=answer.inference_s + streamed.inference_s,
                stream=streamed.timings,
            )
        return self._apply(answer, state, seen.description, clamp_scan)

    def _apply(
        self, answer: Answer, state: State, description: SpatialDescription, scan: ObstacleScan
    ) -> _Decided:
        assert answer.outcome is not None
        step = agent.transition(state, description, answer.outcome, self.config, scan)
        acted = self._act(step.command)
        return _Decided(answer, step, acted, answer.notes + step.notes + acted.notes)

    def _stream(
        self,
        prompt: Prompt,
        spec: PhaseSpec,
        rules: ReplyRules,
        schema: dict[str, Any] | None,
        state: State,
        seen: _Seen,
        clamp_scan: ObstacleScan,
    ) -> tuple[_Decided | None, Streamed]:
        """Stream the reply and start the motion as soon as its action keys are whole and
        valid, finishing the stream while the robot moves (``docs/latency.md``). Returns the
        decided step when the motion started early, else None and what the stream gave."""
        reader = ReplyReader(
            spec.phase, options=rules.options, fpbr=rules.fpbr,
            disambiguation=rules.disambiguation, n_images=rules.n_images, lean=rules.lean,
        )  # fmt: skip
        motion: concurrent.futures.Future[_Acted] = concurrent.futures.Future()
        early: list[tuple[Decision, Transition]] = []
        failed = threading.Event()  # a fault of the early motion ends the stream at once

        def on_action(decision: Decision) -> None:
            step = agent.transition(state, seen.description, decision, self.config, clamp_scan)
            early.append((decision, step))
            threading.Thread(
                target=self._act_into, args=(step.command, motion, failed, step),
                name="fastsmartway-motion", daemon=True,
            ).start()  # fmt: skip

        streamed = stream_reply(self.mllm, prompt, None if schema is None else schema, reader,
                                self.clock, on_action, failed, self.decision_timeout_s)  # fmt: skip
        if not early:
            return None, streamed
        decision, step = early[0]
        return self._settle(decision, step, motion.result(), streamed, reader, state), streamed

    def _settle(
        self,
        executed: Decision,
        step: Transition,
        acted: _Acted,
        streamed: Streamed,
        reader: ReplyReader,
        state: State,
    ) -> _Decided:
        """The early-acted step once the reply has ended: the whole reply's history carried, or
        the previous history when the remainder is unusable (the motion stands). The record
        keeps the action that was executed; when the whole reply says otherwise (a draft
        object before the final one), a note says so."""
        notes = [*step.notes, *acted.notes]
        if streamed.completion is not None:
            notes = [*streamed.completion.notes, *notes]
        problems: tuple[tuple[str, ...], ...] = ()
        outcome: Decision | None = None
        history: UpdatedHistory | None
        try:
            if streamed.error is not None:
                raise streamed.error
            whole = streamed.completion  # redacted by the client; the raw text when none
            final = (
                reader.finish() if whole is None else reader.spec.parse(whole.text, reader.rules)
            )
            history = agent.settled_history(state, final, self.config)
            outcome = _executed(executed, final, notes)
        except Exception as err:
            problem = (
                tuple(err.problems) if isinstance(err, DecisionParseError) else (error_text(err),)
            )
            problems = (problem,)
            notes.append(
                "acted on the reply's action keys, but its remainder is unusable "
                f"({'; '.join(problem)[:300]}): the motion stands, the history carries over unchanged"
            )
            history = state.history
        completion = streamed.completion
        answer = Answer(
            # the client's whole reply is redacted (a server echoing the key); the raw text only
            # when the stream failed before it was whole
            outcome, (streamed.text if completion is None else completion.text,), problems,
            None if completion is None else completion.usage,
            None if completion is None else completion.model or None,
            streamed.inference_s, 0.0, streamed.timings,
            () if completion is None else completion.notes,
        )  # fmt: skip
        settled = dataclasses.replace(step.state, history=history)
        return _Decided(answer, dataclasses.replace(step, state=settled), acted, tuple(notes))

    def _act_into(
        self,
        command: Any,
        future: concurrent.futures.Future[_Acted],
        failed: threading.Event,
        step: Transition | None = None,
    ) -> None:
        try:
            acted = self._act(command)
            if acted.error is None and step is not None:
                self._look_ahead(step)  # before the step's thread learns the motion ended
        except BaseException as err:  # handed to the step's thread, which records it
            failed.set()
            future.set_exception(err)
            return
        if acted.error is not None:
            failed.set()  # the robot failed: the stream is abandoned at once
        future.set_result(acted)

    def _act(self, command: Move | Stop | None) -> _Acted:
        """Execute ``command``; a robot failure is returned as ``error`` (the episode ends)."""
        if command is None:
            return _Acted()
        t = self.clock()
        try:
            result = self.robot.execute(command)
        except Exception as err:  # a robot failure ends the episode, recorded
            return _Acted(
                actuation_s=self.clock() - t,
                error=f"robot error: {error_text(err)}",
                error_type=type(err).__name__,
            )
        actuation = self.clock() - t
        if not isinstance(result, MotionResult):
            return _Acted(
                actuation_s=actuation,
                error=f"robot error: execute() returned {type(result).__name__}, not a MotionResult",
                error_type="TypeError",
            )
        notes = []
        if result.collided:
            notes.append("the robot reported a collision")
        if result.guard_stopped:
            notes.append("the motion guard stopped the robot early")
        short = isinstance(command, Move) and result.moved_m + 1e-6 < command.forward_m
        if short and not result.collided:
            assert isinstance(command, Move)
            notes.append(
                f"the robot moved {result.moved_m:.2f} m of the {command.forward_m:.2f} m asked"
            )
        pose = None
        if isinstance(self.robot, PoseReporter):
            try:
                pose = self.robot.pose()
                if not isinstance(pose, Pose):
                    raise InvalidInputError(f"pose(): expected a Pose, got {type(pose).__name__}")
            except Exception as err:  # the pose is optional; its failure is noted
                pose = None
                notes.append(f"pose unavailable: {error_text(err)}")
        return _Acted(result, pose, tuple(notes), actuation)

    # -- record --------------------------------------------------------------------

    def _record(
        self,
        spec: PhaseSpec,
        yaws: Sequence[float],
        seen: _Seen | None,
        prompt: Prompt | None,
        decided: _Decided | None,
        notes: list[str],
        seconds: dict[str, float],
        start: float,
        ended_by: str | None,
    ) -> StepRecord:
        answer = None if decided is None else decided.answer
        outcome = None if answer is None else answer.outcome
        failed_by = outcome.error_type if isinstance(outcome, Failure) else None
        if decided is not None:
            seconds.update(
                inference=decided.answer.inference_s,
                parse=decided.answer.parse_s,
                actuation=decided.acted.actuation_s,
            )
        return StepRecord(
            index=len(self._records),
            phase=spec.name,
            yaws_deg=list(yaws),
            sentences=[] if seen is None else list(seen.description.sentences),
            tags=[] if seen is None else seen.tags,
            images=self._kept_images(prompt, len(self._records), notes),
            tagging_calls=0 if seen is None else seen.tagging_calls,
            tagging_usage=None if seen is None else seen.tagging_usage,
            prompt_chars=0 if prompt is None else prompt.char_count,
            prompt_images=0 if prompt is None else prompt.image_count,
            replies=[] if answer is None else list(answer.replies),
            problems=[] if answer is None else [list(p) for p in answer.problems],
            decision=None if isinstance(outcome, Failure) else outcome,
            failure=f"{outcome.kind}: {outcome.message}" if isinstance(outcome, Failure) else None,
            command=None if decided is None else decided.step.command,
            clamps=[] if decided is None else list(decided.step.clamps),
            notes=notes,
            motion=None if decided is None else decided.acted.motion,
            pose=None if decided is None else decided.acted.pose,
            model=None if answer is None else answer.model,
            usage=None if answer is None else answer.usage,
            timings=StageTimings(total=self.clock() - start, **seconds),
            stream=None if answer is None else answer.stream,
            done_reason=self._state.done_reason if self._state.done else None,
            error_type=ended_by or failed_by,
        )

    def _kept_images(self, prompt: Prompt | None, index: int, notes: list[str]) -> list[ImageRef]:
        """The prompt's images written beside the trace, when the navigator keeps them."""
        if not self.keep_images or self._trace is None or prompt is None:
            return []
        folder = self._trace.path.with_suffix(".images")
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

    def _keep(self, record: StepRecord) -> None:
        self._records.append(record)
        if self._trace is not None:
            self._trace.step(record)
            if self._state.done:
                self._trace.result(self.result())
                self._close_trace()

    def _end(self, notes: list[str], reason: str, *, stop: bool) -> None:
        notes.append(reason)
        self._state = dataclasses.replace(self._state, phase=Phase.DONE, done_reason=reason)
        if stop:
            self._send_stop(notes)

    def _remember(self, obstacles: ObstacleScan, motion: MotionResult | None) -> None:
        """Keep the obstacle points of the last observations, moved into the robot's new frame."""
        keep = self.config.obstacle_memory_steps
        turned, moved = (0.0, 0.0) if motion is None else (motion.turned_deg, motion.moved_m)
        self._memory = [
            remember_obstacles(scan, turned, moved) for scan in [obstacles, *self._memory][:keep]
        ]

    def _send_stop(self, notes: list[str]) -> None:
        try:
            self.robot.execute(Stop())
        except Exception as err:  # noted: the episode is already over
            notes.append(f"sending Stop after the failure also failed: {error_text(err)}")
