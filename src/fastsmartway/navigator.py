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

import dataclasses
import os
import threading
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from . import agent
from ._version import __version__
from .acting import Decided
from .agent import AgentConfig, State
from .asking import error_text
from .chat import Prompt
from .clearance import ObstacleScan, merge_scans, remembered
from .early import Decider, LookAhead
from .errors import Ending, FastSmartWayError, InvalidInputError, NavigationError, ending_of
from .hardware import Hardware
from .perception import PerceptionError, Seen, Tagged, Tagging, perceive
from .phases import PHASES, PhaseSpec
from .protocols import MLLM, NoTagger, Robot, Sensor, StreamingMLLM, Tagger
from .recording import StepParts, build_record, keep_images
from .records import EpisodeResult, ImageRef, StepRecord, TraceWriter
from .render import Observation, PromptLibrary
from .scheduling import Scheduling
from .tasks import TaskScope

__all__ = ["Navigator"]


class _EpisodeEndedError(Exception):
    """Internal: a prompt or robot failure that ends the episode (the infrastructure's);
    ``seconds`` holds the stage timings measured before it."""

    ended_by: Ending = "infrastructure"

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


def _scheduling(given: Scheduling | None, fields: dict[str, Any]) -> Scheduling:
    """The navigator's scheduling: ``given`` (or the defaults), with ``fields`` over it.

    Raises:
        InvalidInputError: not a Scheduling, an unknown keyword, or a bad value.
    """
    if given is not None and not isinstance(given, Scheduling):
        raise InvalidInputError(f"scheduling: expected a Scheduling, got {type(given).__name__}")
    names = {f.name for f in dataclasses.fields(Scheduling)}
    unknown = sorted(set(fields) - names)
    if unknown:
        raise InvalidInputError(
            f"Navigator: unknown keyword arguments {unknown} (Scheduling's are {sorted(names)})"
        )
    return dataclasses.replace(given or Scheduling(), **fields)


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
        scheduling: how the work is scheduled (:class:`~fastsmartway.Scheduling`: structured
            output, early action, tagging inline or beside, the look-ahead, the decision,
            tagging, halt and join deadlines); its fields may also be given as keywords
            (``decision_timeout_s=0.5``, ``tagging="beside"``), which override it.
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
        *,
        keep_images: bool = False,
        scheduling: Scheduling | None = None,
        owned: Sequence[Any] = (),
        **schedule: Any,
    ) -> None:
        _check_injected(mllm=(mllm, "complete"), sensor=(sensor, "observe"),
                        robot=(robot, "execute"), tagger=(tagger or NoTagger(), "tag"))  # fmt: skip
        self.mllm, self.sensor, self.robot = mllm, sensor, robot
        self.tagger: Tagger = NoTagger() if tagger is None else tagger
        self.config = AgentConfig() if config is None else config
        if not isinstance(self.config, AgentConfig):
            raise InvalidInputError(f"config: expected an AgentConfig, got {type(config).__name__}")
        self.scheduling = _scheduling(scheduling, schedule)
        self.clock = clock
        self.library = PromptLibrary() if library is None else library
        self.trace_dir = None if trace_dir is None else os.fspath(trace_dir)
        self.keep_images = bool(keep_images)
        # an MLLM streams when it has stream() and does not say otherwise (OpenAIChat streams
        # when made with stream=True)
        self._streams = (
            self.scheduling.early_action
            and isinstance(mllm, StreamingMLLM)
            and getattr(mllm, "streaming", True) is not False
        )
        sched = self.scheduling
        self._hardware = Hardware(robot, sensor, halt_join_s=sched.halt_timeout_s)
        self._tagging = Tagging(self.tagger, clock, sched.tags_within_s,
                                beside=sched.tagging == "beside")  # fmt: skip
        self._look_ahead = LookAhead(self._hardware, self.config, clock, sched.look_ahead,
                                     sched.perception_timeout_s)  # fmt: skip
        self._decider = Decider(mllm=mllm, hardware=self._hardware, config=self.config,
                                scheduling=sched, library=self.library, clock=clock,
                                look_ahead=self._look_ahead, streams=self._streams)  # fmt: skip
        self._instruction: str | None = None
        self._state: State = agent.initial_state()
        self._records: list[StepRecord] = []
        self._trace: TraceWriter | None = None
        self._episodes = 0
        self._busy = threading.Lock()
        self._scope: TaskScope | None = None  # the current episode's background work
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

    def reset(self, instruction: str, *, trace_path: str | os.PathLike[str] | None = None,
              episode: Mapping[str, Any] | None = None) -> None:  # fmt: skip
        """Start a new episode for ``instruction``; the next ``step()`` is the initial panorama.
        An unfinished episode is ended first (its background work joined, the robot stopped).
        ``episode`` (JSON values: its id, scene, the generator that made it) goes into the
        trace's header as ``"episode"``.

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
            self._reset(instruction, trace_path, dict(episode or {}))
        finally:
            self._busy.release()

    def _reset(self, instruction: str, trace_path: str | os.PathLike[str] | None,
               episode: dict[str, Any]) -> None:  # fmt: skip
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
            self._trace = TraceWriter(trace_path, trace_header(self, instruction, episode))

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
        if self._tagging.drop_pending():
            notes.append("tagging abandoned: the episode ended before its tags were needed")
        try:
            self._hardware.halt(notes)
        finally:
            stragglers = scope.close(self.scheduling.join_timeout_s)
            self._scope = None
        if stragglers:
            notes.append(
                f"still running {self.scheduling.join_timeout_s:g} s after the episode ended (left to end "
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

    def _check_steppable(self) -> None:
        if self._instruction is None or (self._scope is None and not self._state.done):
            raise NavigationError("step() before reset(): call reset(instruction) first")
        if self._state.done:
            raise NavigationError(
                f"the episode is done ({self._state.done_reason}); call reset() to start another"
            )

    def _step(self) -> StepRecord:
        self._check_steppable()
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
        cause: tuple[str | None, Ending] | None = None  # what ended the episode, and whose it is
        try:
            seen = self._look(yaws, spec.panorama, notes)
            seconds.update(seen.seconds)
            # the prompt's observed objects are those of the steps before this one (the
            # paper's "contextual information from the previous step"); this step's tags are
            # shown with its images (inline) and join the observed objects for the next step
            prompt, seconds["prompt"] = self._render(state, seen)
            decided = self._decide(prompt, spec, state, seen)
            notes.extend(decided.notes)
            if not decided.step.state.done:  # the tags beside the decision, when they ran
                seen = self._tagging.collect(seen, notes)
                seconds["tagging"] = seen.seconds.get("tagging", 0.0)
            self._state = agent.observe_objects(
                decided.step.state, seen.tags, self.config.max_observed_objects
            )
            self._memory = remembered([seen.obstacles, *self._memory], decided.acted.motion,
                                      self.config.obstacle_memory_steps)  # fmt: skip
            if decided.acted.error is not None:
                raise _EpisodeEndedError(decided.acted.error, decided.acted.error_type)
        except (_EpisodeEndedError, PerceptionError) as end:
            seconds.update(end.seconds)
            cause = (end.error_type, end.ended_by)
            self._end(notes, str(end))
        except (KeyboardInterrupt, SystemExit) as err:
            interrupt, cause = err, (type(err).__name__, ending_of(err))
            self._end(notes, f"interrupted ({type(err).__name__})")
        except Exception as err:  # a defect: recorded, the episode ends, the robot is stopped
            cause = (type(err).__name__, ending_of(err))
            self._end(notes, f"internal error: {error_text(err)}")
        left = self._close_episode(notes) if self._state.done else None
        extra = [t for t in (late, left) if t is not None]
        notes.extend(n for tagged in extra for n in tagged.notes)
        record = self._record(StepParts(spec=spec, yaws=yaws, seen=seen, prompt=prompt,
                                        decided=decided, notes=notes, seconds=seconds,
                                        start=start, cause=cause, extra=extra))  # fmt: skip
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
                seen = self._look_ahead.views(ahead)
            except PerceptionError:
                notes.append("the perception started ahead failed (during the previous stream)")
                raise
            notes.append("perception started as the previous motion ended, during its stream")
        else:
            seen = perceive(self._hardware, wanted, panorama, self.config.describer, self.clock)
        return self._tagging.look(self._scope, seen, len(self._records), notes)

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
        """Ask (streamed with early action when the MLLM streams), transition and act; the
        clamp sees the current views and the obstacles of the last few observations."""
        assert self._scope is not None
        clamp_scan = merge_scans(seen.obstacles, *self._memory)
        return self._decider.decide(self._scope, prompt, spec, state, seen, clamp_scan)

    # -- record --------------------------------------------------------------------

    def _record(self, step: StepParts) -> StepRecord:
        index = len(self._records)
        images: list[ImageRef] = []
        if self.keep_images and self._trace is not None and step.prompt is not None:
            images = keep_images(step.prompt, self._trace.path, index, step.notes)
        return build_record(step, index=index, state=self._state, images=images,
                            total_s=self.clock() - step.start)  # fmt: skip

    def _keep(self, record: StepRecord) -> None:
        self._records.append(record)
        if self._trace is not None:
            self._trace.step(record)
            if self._state.done:
                self._trace.result(self.result())
                self._close_trace()


def trace_header(navigator: Navigator, instruction: str, episode: dict[str, Any]) -> dict[str, Any]:
    """The header of an episode's trace: the package, the instruction, the settings, the model
    and tagger classes and, when the caller gave one, the episode's identity."""
    return {
        "package_version": __version__,
        "instruction": instruction,
        "config": navigator.config.to_dict(),
        "scheduling": navigator.scheduling.to_dict(),
        "mllm": type(navigator.mllm).__name__,
        "tagger": type(navigator.tagger).__name__,
        **({"episode": episode} if episode else {}),
    }
