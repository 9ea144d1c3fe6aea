"""The navigator's pure core: a frozen state and the transition function.

``transition(state, description, outcome, config)`` maps the state, the
spatial description of the views the decision was made on, and the parsed
decision (or a recorded failure) to the next state and the command to send.
No IO, no clock, no randomness: it is tested as a table of cases.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from . import _checks
from .actions import ACTION_OPTIONS, OPTIONS
from .camera import wrap_deg
from .clearance import ObstacleScan, corridor_clearance
from .decisions import FRONTAL_IMAGES, StepDecision, UpdatedHistory
from .describe import DescriberConfig, SpatialDescription
from .errors import Ending, InvalidInputError
from .phases import PHASES, Decision, Phase, ReplyRules, spec_of
from .protocols import Command, Move, Stop
from .render import DisambiguationContext, InitialContext, Observation, StepContext
from .scheduling import Scheduling

__all__ = [
    "AgentConfig",
    "Clamp",
    "Decision",
    "Failure",
    "Phase",
    "State",
    "Transition",
    "ended",
    "initial_state",
    "merge_progress",
    "observe_objects",
    "prompt_context",
    "settled_history",
    "transition",
    "with_history",
]


@dataclass(frozen=True, slots=True)
class AgentConfig:
    """Every setting of the agent (``docs/design.md``, "Agent"), with the paper's defaults.

    Attributes:
        describer: the spatial describer's settings.
        fpbr: Future-Past Bidirectional Reasoning (its reasoning steps: predict what each
            action would show, analyse the last action against what is seen now).
        fpbr_prediction: with ``fpbr``, its carried form: the step's reply has a
            "Prediction" and the next step shows it as "Previous Prediction". False: the
            paper-literal FPBR, whose step output has no Prediction key and whose inputs no
            Previous Prediction (``docs/evaluation.md``).
        disambiguation: the Confuse field and the panorama it triggers.
        max_steps: decisions per episode; then the episode ends without Stop.
        max_disambiguations: Confuse=true honoured at most this often per episode.
        max_parse_retries: re-asks after an unparseable reply (0 disables).
        max_consecutive_failures: failed steps in a row that end the episode.
        max_step_m: the longest forward motion of one step, metres.
        safety_margin_m: the gap kept between the robot's edge and the nearest
            measured obstacle along the drive corridor, metres.
        robot_radius_m: the radius of the robot's footprint (a disc), metres;
            the drive corridor is twice as wide (``docs/safety.md``).
        side_margin_m: the gap kept beside the robot as it passes obstacles, metres.
        obstacle_memory_steps: the navigator also clamps against the obstacle
            points of this many earlier observations, moved into the robot's
            current frame by its reported motion (0: only the current views).
        anti_stuck_turn_deg: added to the turn when the frontal sentences repeat
            (negative: a slight right turn, as in the paper).
        frontal_yaws_deg: the yaws of images 1, 2, 3 of a step (left, front, right).
        panorama_yaws_deg: the yaws of images 1..12 of a panorama.
        options: the step's action options offered (a subset of "ABCDE").
        reply_profile: ``"paper"`` (the paper's step reply) or ``"lean"`` (the
            same keys; concise Thought and Prediction; Instruction Progress
            lists only the subgoals that changed, merged here into the carried
            list; ``docs/latency.md``).
        motion_profile: ``"safe"`` (the default: every forward motion clamped
            to max_step_m and the drive corridor, ``docs/safety.md``) or
            ``"paper"``, which reproduces the paper's runs in a simulator: the
            Safe Distance is executed as answered, turns beyond the views'
            coverage move too, and only the environment's own collision
            handling limits motion. **Never use "paper" on a real robot.**
        max_observed_objects: most recent object names carried in the prompt.
        (How the navigator schedules its work, structured output, tagging beside the
        decision and the look-ahead among it, is :class:`~fastsmartway.Scheduling`.)
    """

    describer: DescriberConfig = field(default_factory=DescriberConfig)
    fpbr: bool = True
    fpbr_prediction: bool = True
    disambiguation: bool = True
    max_steps: int = 20
    max_disambiguations: int = 3
    max_parse_retries: int = 2
    max_consecutive_failures: int = 3
    max_step_m: float = 3.0
    safety_margin_m: float = 0.25
    robot_radius_m: float = 0.18
    side_margin_m: float = 0.05
    obstacle_memory_steps: int = 3
    anti_stuck_turn_deg: float = -15.0
    frontal_yaws_deg: tuple[float, ...] = (30.0, 0.0, -30.0)
    panorama_yaws_deg: tuple[float, ...] = tuple(30.0 * i for i in range(12))
    options: str = OPTIONS
    reply_profile: str = "paper"
    motion_profile: str = "safe"
    max_observed_objects: int = 30

    def __post_init__(self) -> None:
        if not isinstance(self.describer, DescriberConfig):
            raise InvalidInputError(
                f"AgentConfig.describer: expected a DescriberConfig, got {type(self.describer).__name__}"
            )
        for name in ("fpbr", "fpbr_prediction", "disambiguation"):
            _checks.boolean(f"AgentConfig.{name}", getattr(self, name))
        for name, low in (
            ("max_steps", 1),
            ("max_disambiguations", 0),
            ("max_parse_retries", 0),
            ("max_consecutive_failures", 1),
            ("max_observed_objects", 0),
            ("obstacle_memory_steps", 0),
        ):
            _checks.integer(f"AgentConfig.{name}", getattr(self, name), low)
        for name in ("max_step_m", "safety_margin_m", "robot_radius_m", "side_margin_m"):
            object.__setattr__(
                self, name, _checks.non_negative(f"AgentConfig.{name}", getattr(self, name))
            )
        if self.robot_radius_m <= 0.0:
            raise InvalidInputError(
                f"AgentConfig.robot_radius_m: expected a radius > 0 metres, got {self.robot_radius_m!r}"
            )
        object.__setattr__(
            self,
            "anti_stuck_turn_deg",
            _checks.finite("AgentConfig.anti_stuck_turn_deg", self.anti_stuck_turn_deg),
        )
        for name, count in (("frontal_yaws_deg", FRONTAL_IMAGES), ("panorama_yaws_deg", None)):
            value = getattr(self, name)
            if (
                not isinstance(value, (tuple, list))
                or not value
                or (count is not None and len(value) != count)
            ):
                raise InvalidInputError(
                    f"AgentConfig.{name}: expected {count or 'one or more'} finite yaws, got {value!r}"
                )
            yaws = tuple(_checks.finite(f"AgentConfig.{name}", y) for y in value)
            object.__setattr__(self, name, yaws)
        _checks.letters("AgentConfig.options", self.options, OPTIONS)
        if self.motion_profile not in ("safe", "paper"):
            raise InvalidInputError(
                f"AgentConfig.motion_profile: expected 'safe' or 'paper', got {self.motion_profile!r}"
            )
        if self.reply_profile not in ("paper", "lean"):
            raise InvalidInputError(
                f"AgentConfig.reply_profile: expected 'paper' or 'lean', got {self.reply_profile!r}"
            )

    def reply_rules(self, phase: Phase, n_images: int) -> ReplyRules:
        """What a reply of ``phase`` is judged against, ``n_images`` images having been shown
        (the reply profile applies where the phase table says it does)."""
        lean = self.reply_profile == "lean" and PHASES[phase].profiled
        return ReplyRules(n_images, self.options, self.predicts, self.disambiguation, lean)

    @property
    def predicts(self) -> bool:
        """The step asks for a Prediction and shows the previous one: FPBR in its carried form
        (``fpbr`` and ``fpbr_prediction``)."""
        return self.fpbr and self.fpbr_prediction

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready settings (for trace headers)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "describer":
                value = {
                    d.name: getattr(value, d.name) for d in dataclasses.fields(value) if d.init
                }
            elif isinstance(value, tuple):
                value = list(value)
            out[f.name] = value
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> AgentConfig:
        """The settings :meth:`to_dict` wrote (a trace header's ``config``); an older file's
        scheduling settings in it (``structured_output``, ``tagging``, ``look_ahead``, now
        :class:`~fastsmartway.Scheduling`'s) are left out.

        Raises:
            InvalidInputError: an unknown setting or a bad value.
        """
        if not isinstance(data, dict):
            raise InvalidInputError(f"config: expected a settings object, got {data!r:.80}")
        data = Scheduling.split_legacy(data)[0]
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise InvalidInputError(f"config: unknown settings {unknown}")
        values: dict[str, Any] = {
            k: tuple(v) if isinstance(v, list) else v for k, v in data.items()
        }
        if isinstance(values.get("describer"), dict):
            values["describer"] = DescriberConfig(**values["describer"])
        return cls(**values)


@dataclass(frozen=True, slots=True)
class Failure:
    """A step whose decision could not be had: ``kind`` is ``"mllm"`` or ``"parse"``;
    ``error_type`` names the exception's class when an exception caused it; ``ended_by`` says
    whose failure it is (``errors.ending_of`` of the exception, decided when it was caught;
    an unusable reply is the agent's), should it end the episode."""

    kind: str
    message: str
    error_type: str | None = None
    ended_by: Ending = "agent"


@dataclass(frozen=True, slots=True)
class Clamp:
    """A limit applied to the forward motion: what was asked, what was allowed, and why.

    ``limit_azimuth_deg`` and ``limit_distance_m`` locate the column that
    limited the corridor (robot frame at the observation), when one did.
    """

    reason: str
    requested_m: float
    allowed_m: float
    limit_azimuth_deg: float | None = None
    limit_distance_m: float | None = None


@dataclass(frozen=True, slots=True)
class State:
    """Everything the agent carries between decisions."""

    phase: Phase = Phase.INITIAL
    decisions: int = 0
    history: UpdatedHistory | None = None
    previous_selected_image: int | None = None
    previous_thought: str | None = None
    previous_prediction: str | None = None
    previous_sentences: tuple[str, ...] | None = None
    observed_objects: tuple[str, ...] = ()
    disambiguations_used: int = 0
    consecutive_failures: int = 0
    done_reason: str | None = None
    stop_called: bool = False

    @property
    def done(self) -> bool:
        return self.phase is Phase.DONE


@dataclass(frozen=True, slots=True)
class Transition:
    """The result of one transition: the next state, the command (None: no motion), the
    clamps applied to the forward distance and notes on the rules that fired."""

    state: State
    command: Command | None
    clamps: tuple[Clamp, ...] = ()
    notes: tuple[str, ...] = ()


def initial_state() -> State:
    return State()


def observe_objects(state: State, tags: Sequence[Sequence[str]], limit: int) -> State:
    """The state with newly seen object names added (most recent last, at most ``limit``)."""
    names = list(state.observed_objects)
    for image_tags in tags:
        for name in image_tags:
            if name in names:
                names.remove(name)
            names.append(name)
    kept = tuple(names[-limit:]) if limit else ()
    return dataclasses.replace(state, observed_objects=kept)


def prompt_context(
    instruction: str, observation: Observation, state: State, c: AgentConfig
) -> InitialContext | StepContext | DisambiguationContext:
    """The prompt context of the state's phase: what the template is given (the carried
    history, the previous decision, the switches of ``c``)."""
    common = {
        "fpbr": c.fpbr,
        "prediction": c.fpbr_prediction,
        "disambiguation": c.disambiguation,
        "clamped": c.motion_profile == "safe",
    }
    if state.phase is Phase.INITIAL:
        return InitialContext(instruction, observation, **common)
    if state.phase is Phase.DISAMBIGUATION:
        return DisambiguationContext(
            instruction, observation, history=state.history,
            previous_thought=state.previous_thought, **common,  # why the model was confused
        )  # fmt: skip
    return StepContext(
        instruction=instruction,
        observation=observation,
        history=state.history,
        observed_objects=state.observed_objects,
        previous_selected_image=state.previous_selected_image,
        previous_thought=state.previous_thought,
        previous_prediction=state.previous_prediction if c.predicts else None,
        options=c.options,
        step_index=state.decisions,  # the paper's t: the initial panorama is t = 0
        profile=c.reply_profile,
        **common,
    )


def _forward(
    requested_m: float, heading_deg: float, obstacles: ObstacleScan | None, config: AgentConfig
) -> tuple[float, tuple[Clamp, ...]]:
    """The forward distance allowed along ``heading_deg`` (robot frame at the observation),
    and the clamps applied: max_step_m, then the drive corridor (``docs/safety.md``)."""
    clamps = []
    allowed = max(0.0, requested_m)
    if config.motion_profile == "paper":
        return allowed, ()  # the paper's runs: executed as answered (docs/evaluation.md)
    if obstacles is None:
        return 0.0, (Clamp("no obstacle scan of the views: turn only", requested_m, 0.0),)
    limit = corridor_clearance(
        obstacles,
        heading_deg,
        robot_radius_m=config.robot_radius_m,
        safety_margin_m=config.safety_margin_m,
        side_margin_m=config.side_margin_m,
    )
    heading = f"{limit.heading_deg:+.1f} degrees"
    if limit.status == "uncovered":
        reason = f"the corridor toward {heading} runs outside the views' coverage: turn only"
        return 0.0, (Clamp(reason, requested_m, 0.0),)
    if limit.status == "no_data":
        reason = (
            f"no depth data in the corridor toward {heading} (column at "
            f"{limit.azimuth_deg:+.1f} degrees): turn only"
        )
        return 0.0, (Clamp(reason, requested_m, 0.0, limit.azimuth_deg),)
    if allowed > config.max_step_m:
        clamps.append(Clamp(f"max_step_m ({config.max_step_m:g} m)", allowed, config.max_step_m))
        allowed = config.max_step_m
    if allowed > limit.free_m:
        what = "obstacle" if limit.status == "obstacle" else "end of the sensor's range"
        clamps.append(
            Clamp(
                f"corridor clearance toward {heading}: {what} at {limit.azimuth_deg:+.1f} degrees, "
                f"{limit.distance_m:.2f} m ({config.robot_radius_m:g} m robot radius, "
                f"{config.safety_margin_m:g} m margin)",
                allowed,
                limit.free_m,
                limit.azimuth_deg,
                limit.distance_m,
            )
        )
        allowed = limit.free_m
    return allowed, tuple(clamps)


def merge_progress(previous: UpdatedHistory | None, update: UpdatedHistory) -> UpdatedHistory:
    """The lean profile's history: ``update``'s summary, and the carried subgoals with the
    statuses ``update`` changed (matched by their text; a new subgoal is appended)."""
    if previous is None:
        return update
    progress = list(previous.instruction_progress)
    for changed in update.instruction_progress:
        for i, old in enumerate(progress):
            if old.subgoal.strip().lower() == changed.subgoal.strip().lower():
                progress[i] = changed
                break
        else:
            progress.append(changed)
    return UpdatedHistory(
        trajectory_summary=update.trajectory_summary, instruction_progress=tuple(progress)
    )


def settled_history(state: State, decision: Decision, config: AgentConfig) -> UpdatedHistory:
    """The history carried after ``decision``: the reply's own, or, under the lean profile in a
    phase it applies to, the carried subgoals with the statuses the reply changed."""
    spec = spec_of(decision)
    history = spec.history(decision)
    if config.reply_rules(spec.phase, spec.images).lean:  # the one rule of where lean applies
        history = merge_progress(state.history, history)
    return history


def with_history(step: Transition, history: UpdatedHistory | None) -> Transition:
    """``step`` with the history settled once its streamed reply has ended (early action: the
    transition ran on the action keys, before the reply's history had arrived)."""
    return dataclasses.replace(step, state=dataclasses.replace(step.state, history=history))


def ended(state: State, reason: str) -> State:
    """``state`` ended for ``reason`` by the shell (a fault, an interrupt), not by a decision."""
    return dataclasses.replace(state, phase=Phase.DONE, done_reason=reason)


def _after_decision(state: State, config: AgentConfig, **changes: Any) -> State:
    decisions = state.decisions + 1
    state = dataclasses.replace(state, decisions=decisions, consecutive_failures=0, **changes)
    if state.phase is not Phase.DONE and decisions >= config.max_steps:
        state = dataclasses.replace(
            state,
            phase=Phase.DONE,
            done_reason=f"max_steps ({config.max_steps}) reached without a stop",
        )
    return state


def transition(
    state: State,
    description: SpatialDescription,
    outcome: Decision | Failure,
    config: AgentConfig,
    obstacles: ObstacleScan | None = None,
) -> Transition:
    """Apply one decision (or failure) to the state.

    Args:
        state: the state the decision was asked in (not DONE).
        description: the spatial description of the views shown: a panorama
            in INITIAL and DISAMBIGUATION, the frontal description in STEP.
        outcome: the parsed decision of the state's phase, or a Failure.
        config: the agent's settings.
        obstacles: the per-column obstacles of the same views
            (:func:`~fastsmartway.scan_obstacles`); every forward motion is
            clamped to the free corridor they leave. Without them the robot
            only turns.

    Returns:
        The next state, the command (None for no motion), clamps and notes.

    Raises:
        InvalidInputError: the state is DONE, or the decision does not belong
            to the state's phase.
    """
    if state.phase is Phase.DONE:
        raise InvalidInputError("state: the episode is done; no transition applies")
    if isinstance(outcome, Failure):
        failures = state.consecutive_failures + 1
        if failures >= config.max_consecutive_failures:
            reason = f"{failures} consecutive failed steps; last: {outcome.kind}: {outcome.message}"
            return Transition(
                dataclasses.replace(
                    state, consecutive_failures=failures, phase=Phase.DONE, done_reason=reason
                ),
                None,
                notes=(f"failure ({outcome.kind}); the episode ends",),
            )
        return Transition(
            dataclasses.replace(state, consecutive_failures=failures),
            None,
            notes=(f"failure ({outcome.kind}); no motion this step",),
        )
    spec = PHASES[state.phase]
    if type(outcome) is not spec.decision_type:
        raise InvalidInputError(
            f"outcome: expected a {spec.decision_type.__name__} in phase {spec.name}, "
            f"got {type(outcome).__name__}"
        )
    if spec.panorama:
        return _panorama(state, description, outcome, config, obstacles)
    assert isinstance(outcome, StepDecision)
    return _step(state, description, outcome, config, obstacles)


def _panorama(
    state: State,
    description: SpatialDescription,
    decision: Decision,
    config: AgentConfig,
    obstacles: ObstacleScan | None,
) -> Transition:
    index = decision.selected_image - 1
    if index >= len(config.panorama_yaws_deg) or index >= len(description.directions):
        raise InvalidInputError(
            f"outcome: Selected Image {decision.selected_image} but only "
            f"{min(len(config.panorama_yaws_deg), len(description.directions))} panorama views were described"
        )
    turn = wrap_deg(config.panorama_yaws_deg[index])
    forward, clamps = _forward(decision.safe_distance, turn, obstacles, config)
    state = _after_decision(
        state,
        config,
        phase=Phase.STEP,
        history=settled_history(state, decision, config),
        # a panorama's image number means nothing among the next step's three frontal
        # images: the robot turned to face it, so the next prompt says "none"
        previous_selected_image=None,
        previous_thought=decision.thought,
        previous_prediction=None,
        previous_sentences=None,  # the robot re-oriented: nothing to compare with
    )
    return Transition(state, Move(turn, forward), clamps)


def _step(
    state: State,
    description: SpatialDescription,
    decision: StepDecision,
    config: AgentConfig,
    obstacles: ObstacleScan | None,
) -> Transition:
    notes: list[str] = []
    carried = {
        "history": settled_history(state, decision, config),
        "previous_selected_image": decision.selected_image,
        "previous_thought": decision.thought,
        "previous_prediction": decision.prediction,
        "previous_sentences": description.sentences,
    }
    if decision.confuse and config.disambiguation:
        if state.disambiguations_used < config.max_disambiguations:
            state = _after_decision(
                state,
                config,
                phase=Phase.DISAMBIGUATION,
                disambiguations_used=state.disambiguations_used + 1,
                **carried,
            )
            return Transition(
                state, None, notes=("confused: no motion; the next decision is a panorama",)
            )
        notes.append(
            f"confused, but the disambiguation budget ({config.max_disambiguations}) is spent: acting on the decision"
        )
    option = ACTION_OPTIONS[decision.action_option]
    if option.motion == "stop":
        state = _after_decision(
            state, config, phase=Phase.DONE, done_reason="stop", stop_called=True, **carried
        )
        return Transition(state, Stop(), notes=tuple(notes))
    if option.motion == "turn_around":
        turn, requested = 180.0, None
    elif option.motion == "toward_image":
        turn, requested = (
            config.frontal_yaws_deg[decision.selected_image - 1],
            decision.safe_distance,
        )
    else:
        assert decision.degree is not None  # the parser requires it for turn_left/turn_right
        turn = float(decision.degree) if option.motion == "turn_left" else -float(decision.degree)
        requested = decision.safe_distance
    if state.previous_sentences is not None and state.previous_sentences == description.sentences:
        turn += config.anti_stuck_turn_deg
        notes.append(
            f"anti-stuck: the frontal sentences repeat; turn adjusted by {config.anti_stuck_turn_deg:g} degrees"
        )
    forward = 0.0
    clamps: tuple[Clamp, ...] = ()
    if requested is not None:  # D turns around without moving
        # the clearance is checked where the robot will actually drive (after any anti-stuck turn)
        forward, clamps = _forward(requested, wrap_deg(turn), obstacles, config)
    state = _after_decision(state, config, phase=Phase.STEP, **carried)
    return Transition(state, Move(wrap_deg(turn), forward), clamps, tuple(notes))
