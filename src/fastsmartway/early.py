"""Early action (``docs/latency.md``): stream the reply, start the motion as soon as its action
keys are whole and valid, settle the step once the reply has ended, and start the next step's
perception as soon as the motion has ended.

Every thread here is a task of the episode's :class:`~fastsmartway.tasks.TaskScope`, and every
robot or sensor call goes through its :class:`~fastsmartway.hardware.Hardware`: an interrupt or
a fault of the step halts the motion through the owner and the scope joins the threads.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from . import agent
from .acting import Acted, Decided, act
from .agent import AgentConfig, Failure, State, Transition
from .asking import Answer, Streamed, ask, error_text, stream_reply
from .chat import Prompt
from .clearance import ObstacleScan
from .decisions import UpdatedHistory
from .errors import DecisionParseError, ending_of
from .hardware import Hardware
from .perception import PerceptionError, Seen, perceive
from .phases import Decision, PhaseSpec, ReplyRules, spec_of
from .protocols import MLLM
from .reader import ReplyReader
from .render import PromptLibrary
from .scheduling import Scheduling
from .tasks import ScopeClosedError, Task, TaskScope

__all__ = ["Decider", "LookAhead", "executed_decision"]

Clock = Callable[[], float]


def executed_decision(executed: Decision, final: Decision, notes: list[str]) -> Decision:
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


@dataclass
class LookAhead:
    """The next frontal step's perception, started as the early motion ended: at most one, for
    the yaws it was started for, a task of the episode's scope."""

    hardware: Hardware
    config: AgentConfig
    clock: Clock
    enabled: bool = True
    timeout_s: float | None = None
    pending: tuple[tuple[float, ...], Task[Seen]] | None = None

    def start(self, scope: TaskScope, step: Transition) -> None:
        """After the early motion: start the next step's perception when it is a frontal one;
        nothing once the episode is ending (the scope refuses)."""
        if not self.enabled or step.state.phase is not agent.Phase.STEP:
            return
        yaws = tuple(float(y) for y in self.config.frontal_yaws_deg)
        try:
            task = scope.start("fastsmartway-perception", perceive, self.hardware, yaws, False,
                               self.config.describer, self.clock)  # fmt: skip
        except ScopeClosedError:
            return
        self.pending = (yaws, task)

    def take(self, yaws: tuple[float, ...], panorama: bool) -> Task[Seen] | None:
        """The perception started ahead for these views, or None (none, or for other views:
        then it is left to end in its scope, unread)."""
        pending, self.pending = self.pending, None
        if pending is None or panorama or yaws != pending[0]:
            return None
        return pending[1]

    def drop(self) -> None:
        self.pending = None

    def views(self, task: Task[Seen]) -> Seen:
        """The look-ahead's views, waited for at most ``timeout_s`` (``perception_timeout_s``).

        Raises:
            PerceptionError: the sensor failed, or gave no views within the limit.
        """
        if not task.wait(self.timeout_s):
            raise PerceptionError(
                f"sensor error: the look-ahead gave no views within {self.timeout_s:g} s "
                "(perception_timeout_s)", "TimeoutError",
            )  # fmt: skip
        return task.result()


@dataclass
class Decider:
    """Asks for one decision, transitions and acts: streamed with early action on the action
    keys when the MLLM streams (structured output only, see ``docs/latency.md``), else the whole
    reply with its re-asks; every motion goes through the robot's owner, an early one as a task
    of the episode's scope."""

    mllm: MLLM
    hardware: Hardware
    config: AgentConfig
    scheduling: Scheduling
    library: PromptLibrary
    clock: Clock
    look_ahead: LookAhead
    streams: bool

    def decide(
        self,
        scope: TaskScope,
        prompt: Prompt,
        spec: PhaseSpec,
        state: State,
        seen: Seen,
        clamp_scan: ObstacleScan,
    ) -> Decided:
        """The step's decision and what the robot did with it."""
        rules = self.config.reply_rules(spec.phase, len(seen.views))
        schema = spec.schema(rules) if self.scheduling.structured_output else None
        first, streamed = None, None
        if self.streams:
            decided, streamed = self._stream(scope, prompt, spec, rules, schema, state, seen,
                                             clamp_scan)  # fmt: skip
            if decided is not None:
                return decided
            if streamed.error is not None:  # failed before the action was known: no motion
                error = streamed.error
                failure = Failure("mllm", error_text(error), type(error).__name__, ending_of(error))
                failed = Answer(outcome=failure, replies=(streamed.text,) if streamed.text else (),
                                inference_s=streamed.inference_s, stream=streamed.timings)  # fmt: skip
                return self._apply(failed, state, seen, clamp_scan)
            first = streamed.completion  # whole, but not acted on early
        answer = ask(
            self.mllm, prompt, schema, lambda text: spec.parse(text, rules),
            self.library.render_reask, attempts=self.config.max_parse_retries + 1,
            deadline_s=self.scheduling.decision_timeout_s, clock=self.clock, first=first,
            scope=scope,
        )  # fmt: skip
        if streamed is not None:
            answer = dataclasses.replace(
                answer, inference_s=answer.inference_s + streamed.inference_s,
                stream=streamed.timings,
            )  # fmt: skip
        return self._apply(answer, state, seen, clamp_scan)

    def _apply(self, answer: Answer, state: State, seen: Seen, scan: ObstacleScan) -> Decided:
        assert answer.outcome is not None
        step = agent.transition(state, seen.description, answer.outcome, self.config, scan)
        acted = act(self.hardware, step.command, self.clock)
        notes = answer.notes + step.notes + acted.notes
        return Decided(answer=answer, step=step, acted=acted, notes=notes)

    def _stream(
        self,
        scope: TaskScope,
        prompt: Prompt,
        spec: PhaseSpec,
        rules: ReplyRules,
        schema: dict[str, Any] | None,
        state: State,
        seen: Seen,
        clamp_scan: ObstacleScan,
    ) -> tuple[Decided | None, Streamed]:
        """Stream the reply; when its action keys started the motion, wait for the motion and
        the reply and return the settled step, else None and what the stream gave."""
        reader = ReplyReader(spec.phase, rules)
        motion: list[Task[Acted]] = []
        early: list[tuple[Decision, Transition]] = []
        failed = threading.Event()  # a fault of the early motion ends the stream at once

        def on_action(decision: Decision) -> None:
            step = agent.transition(state, seen.description, decision, self.config, clamp_scan)
            early.append((decision, step))
            motion.append(scope.start("fastsmartway-motion", self._move, scope, step, failed))

        # free text: the full parser keeps the reply's one valid object, known only at its end,
        # so nothing is acted on early (docs/latency.md)
        acting = on_action if schema is not None else None
        streamed = stream_reply(self.mllm, prompt, schema, reader, self.clock, acting, failed,
                                self.scheduling.decision_timeout_s)  # fmt: skip
        if not early:
            return None, streamed
        decision, step = early[0]
        return self._settle(
            decision, step, self._waited(motion[0]), streamed, reader, state
        ), streamed

    def _waited(self, motion: Task[Acted]) -> Acted:
        """The early motion's result, waited for at most ``motion_timeout_s``; past it, a robot
        error (the episode ends and its halt asks the motion to stop)."""
        limit = self.scheduling.motion_timeout_s
        if motion.wait(limit):
            return motion.result()
        return Acted(error=f"robot error: the motion did not return within {limit:g} s "
                           "(motion_timeout_s); the robot is halted", error_type="TimeoutError")  # fmt: skip

    def _move(self, scope: TaskScope, step: Transition, failed: threading.Event) -> Acted:
        try:
            acted = act(self.hardware, step.command, self.clock)
        except BaseException:
            failed.set()  # the stream is abandoned at once
            raise
        if acted.error is not None:
            failed.set()
        elif not scope.cancelled.is_set():
            self.look_ahead.start(scope, step)  # before the step's thread learns the motion ended
        return acted

    def _settle(
        self,
        executed: Decision,
        step: Transition,
        acted: Acted,
        streamed: Streamed,
        reader: ReplyReader,
        state: State,
    ) -> Decided:
        """The early-acted step once the reply has ended: the whole reply's history carried, or
        the previous history when the remainder is unusable (the motion stands). The record
        keeps the action that was executed; when the whole reply says otherwise, a note says so."""
        notes = [*step.notes, *acted.notes]
        completion = streamed.completion
        if completion is not None:
            notes = [*completion.notes, *notes]
        problems: tuple[tuple[str, ...], ...] = ()
        outcome: Decision | None = None
        history: UpdatedHistory | None
        try:
            if streamed.error is not None:
                raise streamed.error
            final = (  # the client's whole reply is redacted; the raw text when none
                reader.finish() if completion is None
                else reader.spec.parse(completion.text, reader.rules)
            )  # fmt: skip
            history = agent.settled_history(state, final, self.config)
            outcome = executed_decision(executed, final, notes)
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
        answer = Answer(
            outcome=outcome,
            # the client's whole reply is redacted (a server echoing the key); the raw text only
            # when the stream failed before it was whole
            replies=(streamed.text if completion is None else completion.text,),
            problems=problems,
            usage=None if completion is None else completion.usage,
            model=None if completion is None else completion.model or None,
            inference_s=streamed.inference_s,
            stream=streamed.timings,
            notes=() if completion is None else completion.notes,
        )
        settled = agent.with_history(step, history)
        return Decided(answer=answer, step=settled, acted=acted, notes=tuple(notes))
