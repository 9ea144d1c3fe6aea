"""The imperative shell: a :class:`Navigator` that observes, describes, asks, parses and acts.

Robot stacks call :meth:`Navigator.step` from their own loop (one decision a
call); :meth:`Navigator.run` loops until the episode ends. Every step yields a
:class:`~fastsmartway.StepRecord`; nothing the MLLM, the parser or the tagger
raises escapes ``step()`` unrecorded.

This module is the synchronous loop and its record. The early action (streaming, settling, the
look-ahead) is :mod:`fastsmartway.early`, the sensor call and the tagger's are
:mod:`fastsmartway.perception`; each episode's background work runs in one
:class:`~fastsmartway.tasks.TaskScope`, and every robot or sensor call goes through one
:class:`~fastsmartway.hardware.Hardware`, which halts the robot on every exit
(``docs/navigator.md``, "Background work").
"""

from __future__ import annotations

import hashlib
import os
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from typing import Any

from . import _checks, agent
from ._version import __version__
from .acting import Acted, Decided, act
from .agent import AgentConfig, Failure, State
from .asking import Answer, ask, error_text
from .chat import Prompt
from .clearance import ObstacleScan, merge_scans, remember_obstacles
from .early import EarlyAction, LookAhead
from .errors import FastSmartWayError, InvalidInputError, NavigationError
from .hardware import Hardware
from .images import encode_jpeg
from .perception import PerceptionError, Seen, Tagged, Tagging, perceive
from .phases import PHASES, PhaseSpec
from .protocols import MLLM, MotionResult, NoTagger, Robot, Sensor, StreamingMLLM, Tagger
from .records import EpisodeResult, ImageRef, StageTimings, StepRecord, TraceWriter, sum_usage
from .render import Observation, PromptLibrary
from .tasks import Task, TaskScope

__all__ = ["Navigator"]


class _EpisodeEndedError(Exception):
    """Internal: a prompt or robot failure that ends the episode; ``seconds`` holds the stage
    timings measured before it."""

    def __init__(self, reason: str, error_type: str | None = None, **seconds: float) -> None:
        super().__init__(reason)
        self.error_type = error_type
        self.seconds = seconds


def _check_injected(**parts: tuple[Any, str]) -> None:
    """Each injected part has its method."""
    for name, (value, method) in parts.items():
        if not callable(getattr(value, method, None)):
            raise InvalidInputError(
                f"{name}: expected an object with a {method}() method, got {value!r}"
            )


def _timeout(name: str, value: float | None) -> float | None:
    return None if value is None else _checks.non_negative(name, value, "seconds")


class Navigator:
    """Fast-SmartWay's agent loop around injected components.

    Not thread-safe: one navigator runs one episode at a time, stepped from
    one thread (a concurrent ``step()`` raises :class:`~fastsmartway.NavigationError`);
    run episodes in parallel with one navigator each (``docs/navigator.md``).

    Args:
        mllm: the multimodal model (:class:`~fastsmartway.MLLM`).
        sensor: returns views at requested yaws (:class:`~fastsmartway.Sensor`).
        robot: executes moves and stops (:class:`~fastsmartway.Robot`; one whose ``execute()``
            blocks while moving should be :class:`~fastsmartway.Interruptible`).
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
        tagging_timeout_s: the longest wait for a step's tags (None: ``decision_timeout_s``,
            and no limit when that is None too); past it the step goes on without tags.
        halt_timeout_s: on every exit of an episode, how long the navigator waits for the robot
            call in progress to return after asking it to stop, before it sends Stop anyway.
        join_timeout_s: at the end of an episode, how long it waits for its background tasks
            (a tagging call, a look-ahead) to end; one still running is recorded.
        owned: parts the navigator owns (a client made for it): ``close()`` closes each.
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
        *,
        tagging_timeout_s: float | None = None,
        halt_timeout_s: float = 2.0,
        join_timeout_s: float = 1.0,
        owned: Sequence[Any] = (),
    ) -> None:
        _check_injected(mllm=(mllm, "complete"), sensor=(sensor, "observe"),
                        robot=(robot, "execute"))  # fmt: skip
        self.mllm, self.sensor, self.robot = mllm, sensor, robot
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
        self.decision_timeout_s = _timeout("decision_timeout_s", decision_timeout_s)
        tagging_timeout_s = _timeout("tagging_timeout_s", tagging_timeout_s)
        self.tagging_timeout_s = (
            self.decision_timeout_s if tagging_timeout_s is None else tagging_timeout_s
        )
        self.halt_timeout_s = _checks.non_negative("halt_timeout_s", halt_timeout_s, "seconds")
        self.join_timeout_s = _checks.non_negative("join_timeout_s", join_timeout_s, "seconds")
        self.early_action = _checks.boolean("early_action", early_action)
        # an MLLM streams when it has stream() and does not say otherwise (OpenAIChat streams
        # when made with stream=True)
        self._streams = (
            self.early_action
            and isinstance(mllm, StreamingMLLM)
            and getattr(mllm, "streaming", True) is not False
        )
        self._hardware = Hardware(robot, sensor, halt_join_s=self.halt_timeout_s)
        self._tagging = Tagging(self.tagger, clock, self.tagging_timeout_s)
        self._look_ahead = LookAhead(self._hardware, self.config, clock)
        self._early = EarlyAction(mllm, self._hardware, self.config, clock, self._look_ahead,
                                  self.decision_timeout_s)  # fmt: skip
        self._instruction: str | None = None
        self._state: State = agent.initial_state()
        self._records: list[StepRecord] = []
        self._trace: TraceWriter | None = None
        self._episodes = 0
        self._busy = threading.Lock()
        self._scope: TaskScope | None = None  # the current episode's background work
        self._pending_tags: Task[Tagged] | Tagged | None = None
        self._tags_started = 0.0
        self._memory: list[ObstacleScan] = []
        self._owned = tuple(owned)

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
        An unfinished episode is ended first (its background work joined, the robot stopped).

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
        if self._scope is not None:  # an episode left unfinished
            self._close_episode([])
        self._close_trace()
        self._instruction = instruction
        self._state = agent.initial_state()
        self._records = []
        self._memory = []
        self._episodes += 1
        self._scope = TaskScope(f"episode {self._episodes}")
        self._hardware.open()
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

        On any exception or interrupt (``KeyboardInterrupt`` included), wherever it lands,
        the motion in progress is asked to stop and has returned (or a bounded wait expired,
        recorded) before the robot is sent Stop, the last command it receives; the episode's
        background threads are joined and the trace is closed (still readable); the
        exception then propagates.
        """
        self.reset(instruction, trace_path=trace_path)
        try:
            while not self.done:
                self.step()
        except BaseException as err:
            self.abort(f"interrupted ({type(err).__name__})")
            raise
        return self.result()

    def abort(self, reason: str = "aborted") -> None:
        """End the current episode now, from the thread that steps it (``step()`` is not
        running): the robot halted and sent Stop, the background work joined, the trace
        closed. Does nothing when no episode is open."""
        if self._scope is None:
            return
        if not self._state.done:
            self._state = agent.ended(self._state, reason)
        try:
            self._close_episode([])
        finally:
            self._close_trace()

    def result(self) -> EpisodeResult:
        """The episode so far (complete once ``done``)."""
        if self._instruction is None:
            raise NavigationError("result() before reset(): no episode has started")
        return EpisodeResult.from_records(
            self._instruction, list(self._records), self._state.done_reason, self._state.stop_called
        )

    def close(self) -> None:
        """End an unfinished episode (the robot halted and stopped, its background work
        joined), close its trace, if any (an unfinished episode's trace stays readable), and
        close the parts the navigator owns (``owned``; each is closed once, even when another
        fails, whose error is then raised)."""
        try:
            if self._scope is not None:
                self._close_episode([])
        finally:
            self._close_trace()
            owned, self._owned = self._owned, ()
            errors = []
            for part in owned:
                try:
                    part.close()
                except Exception as err:  # raised below, once every part was closed
                    errors.append(err)
            if errors:
                raise errors[0]

    def __enter__(self) -> Navigator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _close_trace(self) -> None:
        if self._trace is not None:
            self._trace.close()
            self._trace = None

    def _close_episode(self, notes: list[str]) -> Tagged | None:
        """Every exit of an episode: nothing new starts, the robot is halted (the call in
        progress asked to stop and waited for) and sent Stop last, the episode's threads are
        joined within ``join_timeout_s``. Returns what tagging calls left to count. Safe to
        call again when an interrupt cut it short."""
        scope = self._scope
        if scope is None:
            return None
        scope.cancel()
        self._look_ahead.drop()
        pending, self._pending_tags = self._pending_tags, None
        if isinstance(pending, Task):
            self._tagging.abandon(pending, len(self._records))
            notes.append("tagging abandoned: the episode ended before its tags were needed")
        try:
            self._hardware.halt(notes)
        finally:
            stragglers = scope.close(self.join_timeout_s)
            self._scope = None
        if stragglers:
            notes.append(
                f"still running {self.join_timeout_s:g} s after the episode ended (left to end "
                f"on their own; nothing they return is used): {', '.join(stragglers)}"
            )
        return self._tagging.late(ending=True)

    # -- one step ------------------------------------------------------------------

    def step(self) -> StepRecord:
        """One decision: observe -> describe -> tag -> render -> ask -> parse (re-ask) ->
        transition -> act. Returns the step's record.

        Every failure of a component (an exception of the sensor, tagger, MLLM,
        parser or robot, a reply of the wrong type) is recorded in the step's
        record; none escapes. Interrupts (``KeyboardInterrupt``) end the episode (the robot
        halted and stopped, the background work joined) and propagate after the step's
        record is written.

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
        if self._instruction is None or (self._scope is None and not self._state.done):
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
        late = self._tagging.late(ending=False)
        seen: Seen | None = None
        prompt: Prompt | None = None
        decided: Decided | None = None
        interrupt: BaseException | None = None
        ended_by: str | None = None  # the class of the exception that ended the episode
        try:
            seen = self._look(yaws, spec.panorama, notes)
            seconds.update(seen.seconds)
            # the prompt's observed objects are those of the steps before this one (the
            # paper's "contextual information from the previous step"); this step's tags are
            # shown with its images (inline) and join the observed objects for the next step
            prompt, seconds["prompt"] = self._render(state, seen)
            decided = self._decide(prompt, spec, state, seen)
            notes.extend(decided.notes)
            if self._pending_tags is not None and not decided.step.state.done:
                seen = self._collect_tags(seen, notes)
                seconds["tagging"] = seen.seconds.get("tagging", 0.0)
            self._state = agent.observe_objects(
                decided.step.state, seen.tags, self.config.max_observed_objects
            )
            self._remember(seen.obstacles, decided.acted.motion)
            if decided.acted.error is not None:
                raise _EpisodeEndedError(decided.acted.error, decided.acted.error_type)
        except (_EpisodeEndedError, PerceptionError) as end:
            seconds.update(end.seconds)
            ended_by = end.error_type
            self._end(notes, str(end))
        except (KeyboardInterrupt, SystemExit) as err:
            interrupt, ended_by = err, type(err).__name__
            self._end(notes, f"interrupted ({type(err).__name__})")
        except Exception as err:  # a defect: recorded, the episode ends, the robot is stopped
            ended_by = type(err).__name__
            self._end(notes, f"internal error: {error_text(err)}")
        extra = [late] if late is not None else []
        if self._state.done:
            left = self._close_episode(notes)
            extra += [left] if left is not None else []
        for tagged in extra:
            notes.extend(tagged.notes)
        record = self._record(spec, yaws, seen, prompt, decided, notes, seconds, start, ended_by,
                              extra)  # fmt: skip
        self._keep(record)
        if interrupt is not None:
            raise interrupt
        return record

    def _end(self, notes: list[str], reason: str) -> None:
        notes.append(reason)
        self._state = agent.ended(self._state, reason)

    # -- perceive and render -------------------------------------------------------

    def _look(self, yaws: Sequence[float], panorama: bool, notes: list[str]) -> Seen:
        """This step's views: the perception started ahead (during the previous reply's
        stream) or now; tagged now, or with the tagger started beside the decision."""
        assert self._scope is not None
        wanted = tuple(float(y) for y in yaws)
        ahead = self._look_ahead.take(wanted, panorama)
        if ahead is not None:  # started while the previous reply was streaming
            try:
                seen = ahead.result()
            except PerceptionError:
                notes.append("the perception started ahead failed (during the previous stream)")
                raise
            notes.append("perception started as the previous motion ended, during its stream")
        else:
            seen = perceive(self._hardware, wanted, panorama, self.config.describer, self.clock)
        index = len(self._records)
        if self._tags_beside:  # the tagger works while the model decides (docs/latency.md)
            self._tags_started = self.clock()
            self._pending_tags = self._tagging.start(self._scope, seen.images, index)
            return seen
        tagged = self._tagging.tag(self._scope, seen.images, index)
        notes.extend(tagged.notes)
        return seen.with_tags(tagged)

    @property
    def _tags_beside(self) -> bool:
        return self.config.tagging == "beside" and self._tagging.active

    def _collect_tags(self, seen: Seen, notes: list[str]) -> Seen:
        """The step's tags from the tagger beside the decision, once the decision is in (at
        most until the tagging deadline)."""
        pending, self._pending_tags = self._pending_tags, None
        assert pending is not None
        tagged = self._tagging.wait(
            pending, self._tags_started, len(seen.views), len(self._records)
        )
        notes.extend(tagged.notes)
        return seen.with_tags(tagged)

    def _render(self, state: State, seen: Seen) -> tuple[Prompt, float]:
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

    def _decide(self, prompt: Prompt, spec: PhaseSpec, state: State, seen: Seen) -> Decided:
        """Ask (streamed with early action when the MLLM streams), transition and act."""
        assert self._scope is not None
        rules = self.config.reply_rules(spec.phase, len(seen.views))
        schema = spec.schema(rules) if self.config.structured_output else None
        # the clamp sees the current views and the obstacles of the last few observations
        clamp_scan = merge_scans(seen.obstacles, *self._memory)
        first = None
        streamed = None
        if self._streams:
            decided, streamed = self._early.decide(
                self._scope, prompt, spec, rules, schema, state, seen, clamp_scan
            )
            if decided is not None:
                return decided
            if streamed.error is not None:  # failed before the action was known: no motion
                error = streamed.error
                failed = Answer(
                    outcome=Failure("mllm", error_text(error), type(error).__name__),
                    replies=(streamed.text,) if streamed.text else (),
                    inference_s=streamed.inference_s,
                    stream=streamed.timings,
                )
                return self._apply(failed, state, seen, clamp_scan)
            first = streamed.completion  # whole, but not acted on early
        answer = ask(
            self.mllm, prompt, schema, lambda text: spec.parse(text, rules),
            self.library.render_reask, attempts=self.config.max_parse_retries + 1,
            deadline_s=self.decision_timeout_s, clock=self.clock, first=first, scope=self._scope,
        )  # fmt: skip
        if streamed is not None:
            answer = Answer(
                outcome=answer.outcome, replies=answer.replies, problems=answer.problems,
                usage=answer.usage, model=answer.model,
                inference_s=answer.inference_s + streamed.inference_s, parse_s=answer.parse_s,
                stream=streamed.timings, notes=answer.notes,
            )  # fmt: skip
        return self._apply(answer, state, seen, clamp_scan)

    def _apply(self, answer: Answer, state: State, seen: Seen, scan: ObstacleScan) -> Decided:
        assert answer.outcome is not None
        step = agent.transition(state, seen.description, answer.outcome, self.config, scan)
        acted = act(self._hardware, step.command, self.clock)
        notes = answer.notes + step.notes + acted.notes
        return Decided(answer=answer, step=step, acted=acted, notes=notes)

    # -- record --------------------------------------------------------------------

    def _record(
        self,
        spec: PhaseSpec,
        yaws: Sequence[float],
        seen: Seen | None,
        prompt: Prompt | None,
        decided: Decided | None,
        notes: list[str],
        seconds: dict[str, float],
        start: float,
        ended_by: str | None,
        extra: list[Tagged],
    ) -> StepRecord:
        answer = None if decided is None else decided.answer
        outcome = None if answer is None else answer.outcome
        failed_by = outcome.error_type if isinstance(outcome, Failure) else None
        acted = Acted() if decided is None else decided.acted
        if decided is not None:
            seconds.update(
                inference=decided.answer.inference_s,
                parse=decided.answer.parse_s,
                actuation=acted.actuation_s,
            )
        tagged = [] if seen is None or seen.tagged is None else [seen.tagged]
        tagging = [*tagged, *extra]
        return StepRecord(
            index=len(self._records),
            phase=spec.name,
            yaws_deg=list(yaws),
            sentences=[] if seen is None else list(seen.description.sentences),
            tags=[] if seen is None else seen.tags,
            images=self._kept_images(prompt, len(self._records), notes),
            tagging_calls=sum(t.calls for t in tagging),
            tagging_usage=sum_usage([t.usage for t in tagging]),
            tagging_usage_unknown=sum(t.usage_unknown for t in tagging),
            prompt_chars=0 if prompt is None else prompt.char_count,
            prompt_images=0 if prompt is None else prompt.image_count,
            replies=[] if answer is None else list(answer.replies),
            problems=[] if answer is None else [list(p) for p in answer.problems],
            decision=None if isinstance(outcome, Failure) else outcome,
            failure=f"{outcome.kind}: {outcome.message}" if isinstance(outcome, Failure) else None,
            command=None if decided is None else decided.step.command,
            clamps=[] if decided is None else list(decided.step.clamps),
            notes=notes,
            motion=acted.motion,
            pose=acted.pose,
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

    def _remember(self, obstacles: ObstacleScan, motion: MotionResult | None) -> None:
        """Keep the obstacle points of the last observations, moved into the robot's new frame."""
        keep = self.config.obstacle_memory_steps
        turned, moved = (0.0, 0.0) if motion is None else (motion.turned_deg, motion.moved_m)
        self._memory = [
            remember_obstacles(scan, turned, moved) for scan in [obstacles, *self._memory][:keep]
        ]
