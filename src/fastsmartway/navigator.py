"""The imperative shell: a :class:`Navigator` that observes, describes, asks, parses and acts.

Robot stacks call :meth:`Navigator.step` from their own loop (one decision a
call); :meth:`Navigator.run` loops until the episode ends. Every step yields a
:class:`~fastsmartway.StepRecord`; nothing the MLLM, the parser or the tagger
raises escapes ``step()`` unrecorded.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable, Sequence
from typing import Any

from . import agent
from .agent import AgentConfig, Failure, Phase, State, Transition
from .camera import View, wrap_deg
from .decisions import (
    disambiguation_schema,
    initial_schema,
    parse_disambiguation,
    parse_initial,
    parse_step,
    step_schema,
)
from .describe import SpatialDescription, describe_frontal, describe_panorama
from .errors import DecisionParseError, InvalidInputError, NavigationError
from .prompt import Prompt
from .prompts import (
    DisambiguationContext,
    InitialContext,
    Observation,
    PromptLibrary,
    StepContext,
)
from .protocols import (
    MLLM,
    Command,
    MotionResult,
    Move,
    NoTagger,
    PoseReporter,
    Robot,
    Sensor,
    Stop,
    Tagger,
)
from .records import ClampRecord, EpisodeResult, StageTimings, StepRecord, UsageRecord
from .traces import TraceWriter

__all__ = ["Navigator"]


def _command_dict(command: Command | None) -> dict[str, Any] | None:
    if command is None:
        return None
    if isinstance(command, Stop):
        return {"type": "stop"}
    return {"type": "move", "turn_deg": command.turn_deg, "forward_m": command.forward_m}


def _error_text(err: BaseException) -> str:
    return f"{type(err).__name__}: {err}"


def _same_yaw(a: float, b: float) -> bool:
    return abs(wrap_deg(a - b)) < 1e-6


class _EpisodeEndedError(Exception):
    """Internal: a sensor or robot failure that ends the episode."""


class Navigator:
    """Fast-SmartWay's agent loop around injected components.

    Args:
        mllm: the multimodal model (:class:`~fastsmartway.MLLM`).
        sensor: returns views at requested yaws (:class:`~fastsmartway.Sensor`).
        robot: executes moves and stops (:class:`~fastsmartway.Robot`).
        tagger: object names per image; :class:`~fastsmartway.NoTagger` by default.
        config: the agent's settings.
        clock: seconds, monotonic; ``time.perf_counter`` by default (tests
            inject a fake clock).
        library: the prompt templates; the package's by default.
        trace_dir: when given, each episode streams a JSONL trace there
            (``episode-<n>.jsonl``), or use ``reset(..., trace_path=...)``.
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
        self._instruction: str | None = None
        self._state: State = agent.initial_state()
        self._records: list[StepRecord] = []
        self._trace: TraceWriter | None = None
        self._episodes = 0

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

    def reset(self, instruction: str, *, trace_path: str | os.PathLike[str] | None = None) -> None:
        """Start a new episode for ``instruction``; the next ``step()`` is the initial panorama.

        Raises:
            InvalidInputError: the instruction is empty or not text.
        """
        if not isinstance(instruction, str) or not instruction.strip():
            raise InvalidInputError(f"instruction: expected a non-empty str, got {instruction!r}")
        self._close_trace()
        self._instruction = instruction
        self._state = agent.initial_state()
        self._records = []
        self._episodes += 1
        if trace_path is None and self.trace_dir is not None:
            trace_path = os.path.join(self.trace_dir, f"episode-{self._episodes}.jsonl")
        if trace_path is not None:
            from . import __version__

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
        """Reset, then step until the episode ends; returns the episode's result."""
        self.reset(instruction, trace_path=trace_path)
        while not self.done:
            self.step()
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

        Raises:
            NavigationError: before ``reset()`` or after the episode ended.
        """
        if self._instruction is None:
            raise NavigationError("step() before reset(): call reset(instruction) first")
        if self._state.done:
            raise NavigationError(
                f"the episode is done ({self._state.done_reason}); call reset() to start another"
            )
        state = self._state
        panorama = state.phase in (Phase.INITIAL, Phase.DISAMBIGUATE)
        yaws = self.config.panorama_yaws_deg if panorama else self.config.frontal_yaws_deg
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
        try:
            views, description = self._perceive(yaws, panorama, timings)
            fields["sentences"] = list(description.sentences)
            tags = self._tag(views, timings, notes)
            fields["tags"] = tags
            state = agent.observe_objects(state, tags, self.config.max_observed_objects)
            t = self.clock()
            prompt, schema, parse = self._prompt(state, views, description, tags)
            timings["prompt"] = self.clock() - t
            fields["prompt_chars"] = prompt.char_count
            fields["prompt_images"] = prompt.image_count
            outcome = self._ask(prompt, schema, parse, timings, fields)
            if isinstance(outcome, Failure):
                fields["failure"] = f"{outcome.kind}: {outcome.message}"
            else:
                fields["decision"] = outcome.to_json_dict()
            step = agent.transition(state, description, outcome, self.config)
            notes.extend(step.notes)
            fields["clamps"] = [
                ClampRecord(reason=c.reason, requested_m=c.requested_m, allowed_m=c.allowed_m)
                for c in step.clamps
            ]
            fields["command"] = _command_dict(step.command)
            self._act(step, timings, fields, notes)
            self._state = step.state
        except _EpisodeEndedError as end:
            reason = str(end)
            notes.append(reason)
            self._state = _ended(state, reason)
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
        return record

    def _perceive(
        self, yaws: Sequence[float], panorama: bool, timings: dict[str, float]
    ) -> tuple[list[View], SpatialDescription]:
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
        except InvalidInputError as err:
            raise _EpisodeEndedError(f"sensor error: unusable views: {err}") from err
        finally:
            timings["describe"] = self.clock() - t
        return views, description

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

    def _prompt(
        self,
        state: State,
        views: list[View],
        description: SpatialDescription,
        tags: list[list[str]],
    ) -> tuple[Prompt, dict[str, Any] | None, Callable[[str], Any]]:
        config = self.config
        observation = Observation.from_views(views, description, tags)
        instruction = self._instruction
        assert instruction is not None
        schema: dict[str, Any] | None
        if state.phase is Phase.INITIAL:
            prompt = self.library.render_initial(
                InitialContext(
                    instruction, observation, fpbr=config.fpbr, disambiguation=config.disambiguation
                )
            )
            schema = initial_schema(len(views))
            n = len(views)

            def parse(text: str) -> Any:
                return parse_initial(text, n_images=n)

        elif state.phase is Phase.DISAMBIGUATE:
            prompt = self.library.render_disambiguation(
                DisambiguationContext(
                    instruction,
                    observation,
                    history=state.history,
                    fpbr=config.fpbr,
                    disambiguation=config.disambiguation,
                )
            )
            schema = disambiguation_schema(len(views))
            n = len(views)

            def parse(text: str) -> Any:
                return parse_disambiguation(text, n_images=n)

        else:
            prompt = self.library.render_step(
                StepContext(
                    instruction=instruction,
                    observation=observation,
                    history=state.history,
                    observed_objects=state.observed_objects,
                    previous_selected_image=state.previous_selected_image,
                    previous_thought=state.previous_thought,
                    previous_prediction=state.previous_prediction if config.fpbr else None,
                    options=config.options,
                    step_index=state.decisions + 1,
                    fpbr=config.fpbr,
                    disambiguation=config.disambiguation,
                )
            )
            schema = step_schema(
                config.options, fpbr=config.fpbr, disambiguation=config.disambiguation
            )

            def parse(text: str) -> Any:
                return parse_step(
                    text,
                    options=config.options,
                    fpbr=config.fpbr,
                    disambiguation=config.disambiguation,
                )

        return prompt, (schema if config.structured_output else None), parse

    def _ask(
        self,
        prompt: Prompt,
        schema: dict[str, Any] | None,
        parse: Callable[[str], Any],
        timings: dict[str, float],
        fields: dict[str, Any],
    ) -> Any:
        replies: list[str] = []
        problems: list[list[str]] = []
        usage = UsageRecord()
        fields["replies"] = replies
        fields["problems"] = problems
        current = prompt
        outcome: Any = None
        for _attempt in range(self.config.max_parse_retries + 1):
            t = self.clock()
            try:
                completion = self.mllm.complete(current, response_schema=schema)
            except Exception as err:  # recorded as a failed step, never swallowed
                outcome = Failure("mllm", _error_text(err))
                break
            finally:
                timings["inference"] += self.clock() - t
            text = getattr(completion, "text", None)
            if not isinstance(text, str):
                outcome = Failure(
                    "mllm", f"the MLLM returned {type(completion).__name__}, not a Completion"
                )
                break
            replies.append(text)
            fields["model"] = getattr(completion, "model", None) or fields.get("model")
            reported = getattr(completion, "usage", None)
            if reported is not None:
                usage = UsageRecord(
                    prompt_tokens=usage.prompt_tokens + reported.prompt_tokens,
                    completion_tokens=usage.completion_tokens + reported.completion_tokens,
                    total_tokens=usage.total_tokens + reported.total_tokens,
                    reported=True,
                )
            t = self.clock()
            try:
                outcome = parse(text)
                break
            except DecisionParseError as err:
                problems.append(list(err.problems))
                outcome = Failure("parse", "; ".join(err.problems))
                current = self.library.render_reask(current, text, err)
            finally:
                timings["parse"] += self.clock() - t
        fields["usage"] = usage
        if isinstance(outcome, Failure) and outcome.kind == "parse":
            outcome = Failure(
                "parse",
                f"no usable reply after {len(replies)} attempts; last problems: {outcome.message}",
            )
        return outcome

    def _act(
        self, step: Transition, timings: dict[str, float], fields: dict[str, Any], notes: list[str]
    ) -> None:
        command = step.command
        if command is None:
            return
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
        fields["motion"] = {
            "turned_deg": result.turned_deg,
            "moved_m": result.moved_m,
            "collided": result.collided,
        }
        if result.collided:
            notes.append("the robot reported a collision")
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
                fields["pose"] = {"x": pose.x, "y": pose.y, "yaw_deg": pose.yaw_deg}
            except Exception as err:  # the pose is optional; its failure is noted
                notes.append(f"pose unavailable: {_error_text(err)}")

    def _send_stop(self, notes: list[str]) -> None:
        try:
            self.robot.execute(Stop())
        except Exception as err:  # noted: the episode is already over
            notes.append(f"sending Stop after the failure also failed: {_error_text(err)}")


def _ended(state: State, reason: str) -> State:
    return dataclasses.replace(state, phase=Phase.DONE, done_reason=reason)
