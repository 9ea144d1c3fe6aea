"""The imperative shell: a :class:`Navigator` that observes, describes, asks, parses and acts.

Robot stacks call :meth:`Navigator.step` from their own loop (one decision a
call); :meth:`Navigator.run` loops until the episode ends. Every step yields a
:class:`~fastsmartway.StepRecord`; nothing the MLLM, the parser or the tagger
raises escapes ``step()`` unrecorded.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from . import _checks, agent
from ._version import __version__
from .agent import AgentConfig, Decision, Failure, Phase, State, Transition
from .camera import View, wrap_deg
from .chat import Prompt
from .clearance import ObstacleScan, merge_scans, remember_obstacles, scan_obstacles
from .decisions import (
    ReplyReader,
    UpdatedHistory,
    disambiguation_schema,
    initial_schema,
    parse_disambiguation,
    parse_initial,
    parse_step,
    step_schema,
)
from .describe import SpatialDescription, describe_frontal, describe_panorama
from .errors import (
    DecisionParseError,
    DecisionTimeoutError,
    FastSmartWayError,
    InvalidInputError,
    NavigationError,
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
    StreamingMLLM,
    Tagger,
    Usage,
)
from .records import (
    EpisodeResult,
    StageTimings,
    StepRecord,
    StreamTimings,
    TraceWriter,
    sum_usage,
)
from .render import (
    DisambiguationContext,
    InitialContext,
    Observation,
    PromptLibrary,
    StepContext,
)

__all__ = ["Navigator"]


Parse = Callable[[str], Decision]


@dataclass(frozen=True, slots=True)
class _PhaseSpec:
    """What differs between the phases, in one place: which yaws are observed, how they are
    described, which prompt is rendered, and which schema and parser judge the reply."""

    panorama: bool
    render: Callable[[PromptLibrary, str, Observation, State, AgentConfig], Prompt]
    schema: Callable[[AgentConfig, int], dict[str, Any]]
    parser: Callable[[AgentConfig, int], Parse]

    def yaws(self, config: AgentConfig) -> tuple[float, ...]:
        return config.panorama_yaws_deg if self.panorama else config.frontal_yaws_deg


def _render_initial(
    library: PromptLibrary, instruction: str, observation: Observation, state: State, c: AgentConfig
) -> Prompt:
    context = InitialContext(instruction, observation, fpbr=c.fpbr, disambiguation=c.disambiguation)
    return library.render_initial(context)


def _render_disambiguation(
    library: PromptLibrary, instruction: str, observation: Observation, state: State, c: AgentConfig
) -> Prompt:
    context = DisambiguationContext(
        instruction,
        observation,
        history=state.history,
        fpbr=c.fpbr,
        disambiguation=c.disambiguation,
        previous_thought=state.previous_thought,  # why the model was confused
    )
    return library.render_disambiguation(context)


def _render_step(
    library: PromptLibrary, instruction: str, observation: Observation, state: State, c: AgentConfig
) -> Prompt:
    context = StepContext(
        instruction=instruction,
        observation=observation,
        history=state.history,
        observed_objects=state.observed_objects,
        previous_selected_image=state.previous_selected_image,
        previous_thought=state.previous_thought,
        previous_prediction=state.previous_prediction if c.fpbr else None,
        options=c.options,
        step_index=state.decisions,  # the paper's t: the initial panorama is t = 0
        fpbr=c.fpbr,
        disambiguation=c.disambiguation,
        profile=c.reply_profile,
    )
    return library.render_step(context)


_PHASES: dict[Phase, _PhaseSpec] = {
    Phase.INITIAL: _PhaseSpec(
        panorama=True,
        render=_render_initial,
        schema=lambda c, n: initial_schema(n),
        parser=lambda c, n: lambda text: parse_initial(text, n_images=n),
    ),
    Phase.DISAMBIGUATE: _PhaseSpec(
        panorama=True,
        render=_render_disambiguation,
        schema=lambda c, n: disambiguation_schema(n),
        parser=lambda c, n: lambda text: parse_disambiguation(text, n_images=n),
    ),
    Phase.STEP: _PhaseSpec(
        panorama=False,
        render=_render_step,
        schema=lambda c, n: step_schema(c.options, fpbr=c.fpbr, disambiguation=c.disambiguation),
        parser=lambda c, n: (
            lambda text: parse_step(
                text, options=c.options, fpbr=c.fpbr, disambiguation=c.disambiguation
            )
        ),
    ),
}


def _error_text(err: BaseException) -> str:
    return f"{type(err).__name__}: {err}"


def _same_yaw(a: float, b: float) -> bool:
    return abs(wrap_deg(a - b)) < 1e-6


class _EpisodeEndedError(Exception):
    """Internal: a sensor or robot failure that ends the episode."""


@dataclass(frozen=True, slots=True)
class _EarlyStep:
    """What streaming a reply did: ``acted`` (the motion started on the action keys, ``state``
    is the next state); else the whole ``completion`` or the stream's ``error``."""

    acted: bool
    state: State
    motion: MotionResult | None
    completion: Completion | None
    error: BaseException | None


def _complete_within(
    mllm: MLLM, prompt: Prompt, schema: dict[str, Any] | None, deadline_s: float | None
) -> Any:
    """``mllm.complete(...)``, given up on after ``deadline_s`` seconds (None: no deadline).

    A call past its deadline keeps running in its daemon thread (Python cannot
    stop it); its answer, if it ever comes, is dropped.
    """
    if deadline_s is None:
        return mllm.complete(prompt, response_schema=schema)
    box: dict[str, Any] = {}

    def call() -> None:
        try:
            box["value"] = mllm.complete(prompt, response_schema=schema)
        except BaseException as err:  # handed to the caller's thread below
            box["error"] = err

    worker = threading.Thread(target=call, name="fastsmartway-decision", daemon=True)
    worker.start()
    worker.join(deadline_s)
    if worker.is_alive():
        raise DecisionTimeoutError(f"the MLLM gave no answer within {deadline_s:g} s")
    if "error" in box:
        raise box["error"]
    return box["value"]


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
    ) -> None:
        for name, value, method in (
            ("mllm", mllm, "complete"),
            ("sensor", sensor, "observe"),
            ("robot", robot, "execute"),
        ):
            if not callable(getattr(value, method, None)):
                raise InvalidInputError(
                    f"{name}: expected an object with a {method}() method, got {value!r}"
                )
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
        """
        if not isinstance(instruction, str) or not instruction.strip():
            raise InvalidInputError(f"instruction: expected a non-empty str, got {instruction!r}")
        self._close_trace()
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
        """Close the current trace file, if any (an unfinished episode's trace stays readable)."""
        self._close_trace()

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
                while another thread is inside ``step()``.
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
        spec = _PHASES[state.phase]
        yaws = spec.yaws(self.config)
        timings = dict.fromkeys(
            ("perception", "describe", "tagging", "prompt", "inference", "parse", "actuation"), 0.0
        )
        fields: dict[str, Any] = {
            "index": len(self._records),
            "phase": state.phase.value,
            "yaws_deg": list(yaws),
        }
        notes: list[str] = []
        start = self.clock()
        interrupt: BaseException | None = None
        try:
            views, description, obstacles = self._perceive(yaws, spec.panorama, timings)
            fields["sentences"] = list(description.sentences)
            tags = self._tag(views, timings, notes)
            fields["tags"] = tags
            state = agent.observe_objects(state, tags, self.config.max_observed_objects)
            t = self.clock()
            try:
                observation = Observation.from_views(views, description, tags)
                assert self._instruction is not None
                prompt = spec.render(
                    self.library, self._instruction, observation, state, self.config
                )
            except FastSmartWayError as err:
                raise _EpisodeEndedError(f"prompt error: {_error_text(err)}") from err
            finally:
                timings["prompt"] = self.clock() - t
            fields["prompt_chars"] = prompt.char_count
            fields["prompt_images"] = prompt.image_count
            schema = spec.schema(self.config, len(views)) if self.config.structured_output else None
            # the clamp sees the current views and the obstacles of the last few observations
            clamp_scan = merge_scans(obstacles, *self._memory)
            parse = spec.parser(self.config, len(views))
            early: _EarlyStep | None = None
            if self._streams and prompt.phase:
                early = self._stream_and_act(
                    prompt,
                    schema,
                    state,
                    description,
                    clamp_scan,
                    len(views),
                    timings,
                    fields,
                    notes,
                )
            if early is not None and early.acted:
                self._state = early.state
                self._remember(obstacles, early.motion)
            else:
                if early is not None and early.error is not None:
                    # the stream failed before the action was known: a failed step, no motion
                    outcome: Decision | Failure = Failure("mllm", _error_text(early.error))
                else:
                    first = None if early is None else early.completion
                    outcome = self._ask(prompt, schema, parse, timings, fields, first=first)
                if isinstance(outcome, Failure):
                    fields["failure"] = f"{outcome.kind}: {outcome.message}"
                else:
                    fields["decision"] = outcome
                step = agent.transition(state, description, outcome, self.config, clamp_scan)
                notes.extend(step.notes)
                fields["clamps"] = list(step.clamps)
                fields["command"] = step.command
                self._state = step.state
                motion = self._act(step, timings, fields, notes)
                self._remember(obstacles, motion)
        except _EpisodeEndedError as end:
            reason = str(end)
            notes.append(reason)
            self._state = _ended(self._state, reason)
            self._send_stop(notes)
        except (KeyboardInterrupt, SystemExit) as err:
            interrupt = err
            reason = f"interrupted ({type(err).__name__})"
            notes.append(reason)
            self._state = _ended(self._state, reason)
        except Exception as err:  # a defect: recorded, the episode ends, the robot is stopped
            reason = f"internal error: {_error_text(err)}"
            notes.append(reason)
            self._state = _ended(self._state, reason)
            self._send_stop(notes)
        fields["notes"] = notes
        fields["timings"] = StageTimings(total=self.clock() - start, **timings)
        fields["done_reason"] = self._state.done_reason if self._state.done else None
        record = StepRecord(**fields)
        self._records.append(record)
        if self._trace is not None:
            self._trace.step(record)
            if self._state.done:
                self._trace.result(self.result())
                self._close_trace()
        if interrupt is not None:
            raise interrupt
        return record

    def _perceive(
        self, yaws: Sequence[float], panorama: bool, timings: dict[str, float]
    ) -> tuple[list[View], SpatialDescription, ObstacleScan]:
        t = self.clock()
        try:
            views = list(self.sensor.observe(list(yaws)))
        except Exception as err:  # a sensor failure ends the episode, recorded
            raise _EpisodeEndedError(f"sensor error: {_error_text(err)}") from err
        finally:
            timings["perception"] = self.clock() - t
        if len(views) != len(yaws) or not all(
            isinstance(v, View) and _same_yaw(v.yaw_deg, y)
            for v, y in zip(views, yaws, strict=False)
        ):
            got = [getattr(v, "yaw_deg", type(v).__name__) for v in views]
            raise _EpisodeEndedError(
                f"sensor error: asked for views at yaws {list(yaws)}, got {got}"
            )
        t = self.clock()
        try:
            description = (
                describe_panorama(views, self.config.describer)
                if panorama
                else describe_frontal(views, self.config.describer)
            )
            # the safety clamp's input: every column of every view (docs/safety.md)
            obstacles = scan_obstacles(views, self.config.describer)
        except InvalidInputError as err:
            raise _EpisodeEndedError(f"sensor error: unusable views: {err}") from err
        finally:
            timings["describe"] = self.clock() - t
        return views, description, obstacles

    def _tag(
        self, views: list[View], timings: dict[str, float], notes: list[str]
    ) -> list[list[str]]:
        images = [v.rgb for v in views]
        missing = [i for i, image in enumerate(images) if image is None]
        if missing:
            raise _EpisodeEndedError(
                f"sensor error: views {missing} have no RGB image for the prompt"
            )
        t = self.clock()
        try:
            tags = self.tagger.tag(images)  # type: ignore[arg-type]
            if len(tags) != len(images) or not all(
                isinstance(names, (list, tuple)) and all(isinstance(n, str) for n in names)
                for names in tags
            ):
                raise InvalidInputError(
                    f"tagger: expected {len(images)} lists of names, got {tags!r:.120}"
                )
            return [list(names) for names in tags]
        except Exception as err:  # recorded fallback: the step goes on without tags
            notes.append(f"tagging failed, continuing without object tags: {_error_text(err)}")
            return [[] for _ in images]
        finally:
            timings["tagging"] = self.clock() - t

    def _stream_and_act(
        self,
        prompt: Prompt,
        schema: dict[str, Any] | None,
        state: State,
        description: SpatialDescription,
        clamp_scan: ObstacleScan,
        n_images: int,
        timings: dict[str, float],
        fields: dict[str, Any],
        notes: list[str],
    ) -> _EarlyStep:
        """Stream the reply; act as soon as its action keys are whole and valid, finishing the
        stream while the robot moves (``docs/latency.md``).

        Returns what happened: ``acted`` with the new state when the motion was started on
        the early keys; otherwise the whole completion (or None after a stream error before
        acting), for the ordinary parse and re-ask path.
        """
        config = self.config
        phase = "disambiguation" if prompt.phase == "disambiguation" else str(prompt.phase)
        reader = ReplyReader(
            phase,
            options=config.options,
            fpbr=config.fpbr,
            disambiguation=config.disambiguation,
            n_images=n_images,
            lean=config.reply_profile == "lean" and phase == "step",
        )
        stream_timings: dict[str, float | None] = {"first_token_s": None, "action_s": None}
        start = self.clock()
        worker: threading.Thread | None = None
        motion_box: dict[str, Any] = {}
        step: Transition | None = None
        early_failed = False
        error: BaseException | None = None
        stream: Any = None
        try:
            stream = self.mllm.stream(prompt, response_schema=schema)  # type: ignore[attr-defined]
            for delta in stream:
                if stream_timings["first_token_s"] is None:
                    stream_timings["first_token_s"] = self.clock() - start
                reader.feed(delta if isinstance(delta, str) else "")
                if step is not None or early_failed or not reader.action_complete:
                    continue
                try:
                    decision = reader.action()
                except DecisionParseError:
                    early_failed = True  # judged with the whole reply, as usual
                    continue
                assert decision is not None
                stream_timings["action_s"] = self.clock() - start
                step = agent.transition(state, description, decision, config, clamp_scan)
                notes.extend(step.notes)
                fields["clamps"] = list(step.clamps)
                fields["command"] = step.command
                worker = threading.Thread(
                    target=self._act_into, args=(step, timings, fields, notes, motion_box),
                    name="fastsmartway-motion", daemon=True,
                )  # fmt: skip
                worker.start()
        except Exception as err:  # a stream error: typed, recorded below
            error = err
        finally:
            ended = self.clock()  # the reply's end, before waiting for the motion
            timings["inference"] += ended - start
            if worker is not None:
                worker.join()
        fields["stream"] = StreamTimings(
            first_token_s=stream_timings["first_token_s"],
            action_s=stream_timings["action_s"],
            complete_s=ended - start,
        )
        if "error" in motion_box:
            raise motion_box["error"]
        completion = None
        if error is None and stream is not None:
            completion = stream.completion
        if step is None:
            if error is not None:  # a failed step; the text that did arrive is recorded
                fields["replies"] = [reader.text] if reader.text else []
            return _EarlyStep(False, state, None, completion, error)
        # acted on the action keys: the rest only carries the history
        fields["replies"] = [reader.text]
        fields["problems"] = []
        fields["usage"] = None if completion is None else completion.usage
        if completion is not None:
            fields["model"] = completion.model or None
        try:
            if error is not None:
                raise error
            final = reader.finish()
        except Exception as err:
            problem = err.problems if isinstance(err, DecisionParseError) else [_error_text(err)]
            fields["problems"] = [list(problem)]
            notes.append(
                "acted on the reply's action keys, but its remainder is unusable "
                f"({'; '.join(problem)[:300]}): the motion stands, the history carries over unchanged"
            )
            new_state = dataclasses.replace(step.state, history=state.history)
        else:
            fields["decision"] = final
            history = getattr(final, "updated_history", None)
            if history is None:
                history = UpdatedHistory(
                    trajectory_summary=final.trajectory_summary,  # type: ignore[union-attr]
                    instruction_progress=final.instruction_progress,  # type: ignore[union-attr]
                )
            elif config.reply_profile == "lean" and phase == "step":
                history = agent.merge_progress(state.history, history)
            new_state = dataclasses.replace(step.state, history=history)
        return _EarlyStep(True, new_state, motion_box.get("motion"), completion, None)

    def _act_into(
        self,
        step: Transition,
        timings: dict[str, float],
        fields: dict[str, Any],
        notes: list[str],
        box: dict[str, Any],
    ) -> None:
        try:
            box["motion"] = self._act(step, timings, fields, notes)
        except BaseException as err:  # handed to the step's thread, which records it
            box["error"] = err

    def _ask(
        self,
        prompt: Prompt,
        schema: dict[str, Any] | None,
        parse: Parse,
        timings: dict[str, float],
        fields: dict[str, Any],
        first: Completion | None = None,
    ) -> Decision | Failure:
        replies: list[str] = []
        problems: list[list[str]] = []
        usages: list[Usage | None] = []
        fields["replies"] = replies
        fields["problems"] = problems
        current = prompt
        outcome: Decision | Failure = Failure("mllm", "no attempt was made")
        deadline = (
            None if self.decision_timeout_s is None else self.clock() + self.decision_timeout_s
        )
        for _attempt in range(self.config.max_parse_retries + 1):
            remaining = None if deadline is None else max(0.0, deadline - self.clock())
            t = self.clock()
            try:
                if first is not None:
                    completion, first = first, None  # the streamed reply, already whole
                else:
                    completion = _complete_within(self.mllm, current, schema, remaining)
            except Exception as err:  # recorded as a failed step, never swallowed
                outcome = Failure("mllm", _error_text(err))
                break
            finally:
                timings["inference"] += self.clock() - t
            if not isinstance(completion, Completion):
                outcome = Failure(
                    "mllm", f"the MLLM returned {type(completion).__name__}, not a Completion"
                )
                break
            replies.append(completion.text)
            fields["model"] = completion.model or fields.get("model")
            usages.append(completion.usage)
            t = self.clock()
            try:
                outcome = parse(completion.text)
                break
            except DecisionParseError as err:
                problems.append(list(err.problems))
                outcome = Failure("parse", "; ".join(err.problems))
                current = self.library.render_reask(current, completion.text, err)
            finally:
                timings["parse"] += self.clock() - t
        fields["usage"] = sum_usage(usages)
        if isinstance(outcome, Failure) and outcome.kind == "parse":
            outcome = Failure(
                "parse",
                f"no usable reply after {len(replies)} attempts; last problems: {outcome.message}",
            )
        return outcome

    def _remember(self, obstacles: ObstacleScan, motion: MotionResult | None) -> None:
        """Keep the obstacle points of the last observations, moved into the robot's new frame."""
        keep = self.config.obstacle_memory_steps
        turned, moved = (0.0, 0.0) if motion is None else (motion.turned_deg, motion.moved_m)
        self._memory = [
            remember_obstacles(scan, turned, moved) for scan in [obstacles, *self._memory][:keep]
        ]

    def _act(
        self, step: Transition, timings: dict[str, float], fields: dict[str, Any], notes: list[str]
    ) -> MotionResult | None:
        command = step.command
        if command is None:
            return None
        t = self.clock()
        try:
            result = self.robot.execute(command)
        except Exception as err:  # a robot failure ends the episode, recorded
            raise _EpisodeEndedError(f"robot error: {_error_text(err)}") from err
        finally:
            timings["actuation"] = self.clock() - t
        if not isinstance(result, MotionResult):
            raise _EpisodeEndedError(
                f"robot error: execute() returned {type(result).__name__}, not a MotionResult"
            )
        fields["motion"] = result
        if result.collided:
            notes.append("the robot reported a collision")
        if result.guard_stopped:
            notes.append("the motion guard stopped the robot early")
        if (
            isinstance(command, Move)
            and result.moved_m + 1e-6 < command.forward_m
            and not result.collided
        ):
            notes.append(
                f"the robot moved {result.moved_m:.2f} m of the {command.forward_m:.2f} m asked"
            )
        if isinstance(self.robot, PoseReporter):
            try:
                pose = self.robot.pose()
                if not isinstance(pose, Pose):
                    raise InvalidInputError(f"pose(): expected a Pose, got {type(pose).__name__}")
                fields["pose"] = pose
            except Exception as err:  # the pose is optional; its failure is noted
                notes.append(f"pose unavailable: {_error_text(err)}")
        return result

    def _send_stop(self, notes: list[str]) -> None:
        try:
            self.robot.execute(Stop())
        except Exception as err:  # noted: the episode is already over
            notes.append(f"sending Stop after the failure also failed: {_error_text(err)}")


def _ended(state: State, reason: str) -> State:
    return dataclasses.replace(state, phase=Phase.DONE, done_reason=reason)
