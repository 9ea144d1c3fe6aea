"""The pure transition function as a table of cases: every rule of docs/design.md ("Agent")."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import replies
from fastsmartway import (
    AgentConfig,
    Direction,
    InvalidInputError,
    Move,
    ObstacleScan,
    Phase,
    SpatialDescription,
    Stop,
)
from fastsmartway.agent import Failure, State, transition
from fastsmartway.decisions import parse_disambiguation, parse_initial, parse_step
from fastsmartway.describe import direction_label, spatial_sentence

CONFIG = AgentConfig()
FRONTAL_BINS = (
    (60.0, (36.0, 60.0)),
    (30.0, (12.0, 36.0)),
    (0.0, (-12.0, 12.0)),
    (-30.0, (-36.0, -12.0)),
    (-60.0, (-60.0, -36.0)),
)


def direction(yaw, span, distance):
    label = direction_label(yaw)
    status, sentence = spatial_sentence(label, distance)
    return Direction(yaw, label, distance, distance, span, status, sentence)


def frontal(*distances):
    distances = distances or (5.0,) * 5
    return SpatialDescription(
        "frontal",
        tuple(direction(y, span, d) for (y, span), d in zip(FRONTAL_BINS, distances, strict=True)),
    )


def panorama(*distances):
    distances = distances or (5.0,) * 12
    return SpatialDescription(
        "panorama",
        tuple(
            direction(30.0 * i, (30.0 * i - 22.5, 30.0 * i + 22.5), d)
            for i, d in enumerate(distances)
        ),
    )


def scan(description):
    """Columns every 0.25 degrees over each direction's azimuth range at its distance (an arc of
    obstacle points); the outer frontal bins reach +-75 degrees, as three 90-degree views do."""
    azimuths, distances = [], []
    first, last = len(description.directions) - 1, 0
    for i, d in enumerate(description.directions):
        low, high = d.azimuth_range_deg
        if description.kind == "frontal":
            low = -75.0 if i == first else low
            high = 75.0 if i == last else high
        for a in np.arange(low, high, 0.25):
            azimuths.append(a)
            distances.append(np.nan if d.distance_m is None else d.distance_m)
    return ObstacleScan(np.array(azimuths), np.array(distances), 0.25)


def arc_free(distance, arc, heading, radius=0.18, margin=0.25, side=0.05):
    """The corridor rule of docs/safety.md on an arc of obstacle points, literally."""
    best = np.inf
    inflated = radius + side
    for a in np.arange(arc[0], arc[1], 0.25):
        d = np.radians(a - heading)
        lateral = abs(distance * np.sin(d))
        if distance * np.cos(d) > 0 and lateral < inflated + distance * np.radians(0.25):
            extent = np.sqrt(max(0.0, inflated**2 - lateral**2))
            best = min(best, distance * np.cos(d) - extent - (margin - side))
    return best


STEPPING = State(phase=Phase.STEP, decisions=1)
CONFUSED_ONCE = dataclasses.replace(STEPPING, disambiguations_used=3)
REPEATING = dataclasses.replace(STEPPING, previous_sentences=frontal().sentences)


def wall(clear: float, index: int, n: int = 5):
    values = [5.0] * n
    values[index] = clear
    return values


# name, state, description, outcome, config, command, expected state fields, clamp reason prefixes, note words
CASES = [
    (
        "initial turns to the selected image",
        State(),
        panorama(),
        parse_initial(replies.initial(4, 2.0)),
        CONFIG,
        Move(90.0, 2.0),
        {"phase": Phase.STEP, "decisions": 1, "previous_selected_image": None},
        [],
        [],
    ),
    (
        "initial: image 7 is behind",
        State(),
        panorama(),
        parse_initial(replies.initial(7, 1.0)),
        CONFIG,
        Move(180.0, 1.0),
        {"phase": Phase.STEP},
        [],
        [],
    ),
    (
        "initial: image 10 is 90 degrees right",
        State(),
        panorama(),
        parse_initial(replies.initial(10, 1.0)),
        CONFIG,
        Move(-90.0, 1.0),
        {},
        [],
        [],
    ),
    (
        "initial: forward capped by max_step_m",
        State(),
        panorama(),
        parse_initial(replies.initial(1, 5.0)),
        CONFIG,
        Move(0.0, 3.0),
        {},
        ["max_step_m"],
        [],
    ),
    (
        "initial: forward capped by the view's clearance",
        State(),
        panorama(*wall(1.0, 0, 12)),
        parse_initial(replies.initial(1, 2.0)),
        CONFIG,
        Move(0.0, arc_free(1.0, (-22.5, 22.5), 0.0)),
        {},
        ["corridor clearance"],
        [],
    ),
    (
        "initial: no depth data toward the image: turn only",
        State(),
        panorama(*wall(None, 3, 12)),
        parse_initial(replies.initial(4, 2.0)),
        CONFIG,
        Move(90.0, 0.0),
        {},
        ["no depth data"],
        [],
    ),
    (
        "step A, image 1: turn left 30",
        STEPPING,
        frontal(),
        parse_step(replies.step("A", 1, 1.0)),
        CONFIG,
        Move(30.0, 1.0),
        {"phase": Phase.STEP, "decisions": 2},
        [],
        [],
    ),
    (
        "step A, image 2: straight",
        STEPPING,
        frontal(),
        parse_step(replies.step("A", 2, 1.0)),
        CONFIG,
        Move(0.0, 1.0),
        {},
        [],
        [],
    ),
    (
        "step A, image 3: turn right 30",
        STEPPING,
        frontal(),
        parse_step(replies.step("A", 3, 1.0)),
        CONFIG,
        Move(-30.0, 1.0),
        {},
        [],
        [],
    ),
    (
        "step A into a wall 1 m ahead asking 3 m",
        STEPPING,
        frontal(*wall(1.0, 2)),
        parse_step(replies.step("A", 2, 3.0)),
        CONFIG,
        Move(0.0, arc_free(1.0, (-12.0, 12.0), 0.0)),
        {},
        ["corridor clearance"],
        [],
    ),
    (
        "step B 40: left, the corridor meets the left-60 bin's obstacles",
        STEPPING,
        frontal(*wall(1.25, 0)),
        parse_step(replies.step("B", 1, 2.0, 40)),
        CONFIG,
        Move(40.0, arc_free(1.25, (36.0, 75.0), 40.0)),
        {},
        ["corridor clearance"],
        [],
    ),
    (
        "step C 20: right, the corridor meets the right-30 bin's obstacles",
        STEPPING,
        frontal(*wall(0.5, 3)),
        parse_step(replies.step("C", 3, 2.0, 20)),
        CONFIG,
        Move(-20.0, arc_free(0.5, (-36.0, -12.0), -20.0)),
        {},
        ["corridor clearance"],
        [],
    ),
    (
        "step B 90: outside the observed span: turn only",
        STEPPING,
        frontal(),
        parse_step(replies.step("B", 1, 2.0, 90)),
        CONFIG,
        Move(90.0, 0.0),
        {},
        ["the corridor toward +90.0 degrees runs outside"],
        [],
    ),
    (
        "step C 60: the corridor leaves the views' coverage: turn only",
        STEPPING,
        frontal(),
        parse_step(replies.step("C", 3, 1.0, 60)),
        CONFIG,
        Move(-60.0, 0.0),
        {},
        ["the corridor toward -60.0 degrees runs outside"],
        [],
    ),
    (
        "step D: turn around without moving",
        STEPPING,
        frontal(),
        parse_step(replies.step("D", 2, 2.0)),
        CONFIG,
        Move(180.0, 0.0),
        {"phase": Phase.STEP},
        [],
        [],
    ),
    (
        "step E: stop",
        STEPPING,
        frontal(),
        parse_step(replies.step("E", 2, 0.0)),
        CONFIG,
        Stop(),
        {"phase": Phase.DONE, "stop_called": True, "done_reason": "stop"},
        [],
        [],
    ),
    (
        "step A toward no depth data: turn only",
        STEPPING,
        frontal(*wall(None, 1)),
        parse_step(replies.step("A", 1, 1.0)),
        CONFIG,
        Move(30.0, 0.0),
        {},
        ["no depth data"],
        [],
    ),
    (
        "confuse: no motion, next a panorama",
        STEPPING,
        frontal(),
        parse_step(replies.step("A", 2, 1.0, confuse=True)),
        CONFIG,
        None,
        {"phase": Phase.DISAMBIGUATION, "disambiguations_used": 1},
        [],
        ["confused"],
    ),
    (
        "confuse with the budget spent: act on the decision",
        CONFUSED_ONCE,
        frontal(),
        parse_step(replies.step("A", 2, 1.0, confuse=True)),
        CONFIG,
        Move(0.0, 1.0),
        {"phase": Phase.STEP, "disambiguations_used": 3},
        [],
        ["budget"],
    ),
    (
        "anti-stuck: repeated sentences add a right turn",
        REPEATING,
        frontal(),
        parse_step(replies.step("A", 2, 1.0)),
        CONFIG,
        Move(-15.0, 1.0),
        {},
        [],
        ["anti-stuck"],
    ),
    (
        "anti-stuck turn is configurable",
        REPEATING,
        frontal(),
        parse_step(replies.step("A", 2, 1.0)),
        AgentConfig(anti_stuck_turn_deg=-30.0),
        Move(-30.0, 1.0),
        {},
        [],
        ["anti-stuck"],
    ),
    (
        "no anti-stuck when the sentences changed",
        dataclasses.replace(STEPPING, previous_sentences=frontal(*wall(2.0, 4)).sentences),
        frontal(),
        parse_step(replies.step("A", 2, 1.0)),
        CONFIG,
        Move(0.0, 1.0),
        {},
        [],
        [],
    ),
    (
        "the last allowed decision still moves, then the episode ends",
        dataclasses.replace(STEPPING, decisions=19),
        frontal(),
        parse_step(replies.step("A", 2, 1.0)),
        CONFIG,
        Move(0.0, 1.0),
        {
            "phase": Phase.DONE,
            "stop_called": False,
            "done_reason": "max_steps (20) reached without a stop",
        },
        [],
        [],
    ),
    (
        "a failure: no motion, same phase",
        STEPPING,
        frontal(),
        Failure("mllm", "timeout"),
        CONFIG,
        None,
        {"phase": Phase.STEP, "consecutive_failures": 1, "decisions": 1},
        [],
        ["failure"],
    ),
    (
        "the third failure in a row ends the episode",
        dataclasses.replace(STEPPING, consecutive_failures=2),
        frontal(),
        Failure("parse", "Thought: missing"),
        CONFIG,
        None,
        {
            "phase": Phase.DONE,
            "done_reason": "3 consecutive failed steps; last: parse: Thought: missing",
        },
        [],
        ["ends"],
    ),
    (
        "a decision resets the failure count",
        dataclasses.replace(STEPPING, consecutive_failures=2),
        frontal(),
        parse_step(replies.step("A", 2, 1.0)),
        CONFIG,
        Move(0.0, 1.0),
        {"consecutive_failures": 0},
        [],
        [],
    ),
    (
        "disambiguation re-orients and goes back to frontal steps",
        dataclasses.replace(STEPPING, phase=Phase.DISAMBIGUATION, previous_sentences=("x",)),
        panorama(),
        parse_disambiguation(replies.disambiguation(3, 1.5)),
        CONFIG,
        Move(60.0, 1.5),
        {"phase": Phase.STEP, "previous_sentences": None, "previous_selected_image": None},
        [],
        [],
    ),
]


@pytest.mark.parametrize(
    ("name", "state", "description", "outcome", "config", "command", "fields", "clamps", "notes"),
    CASES,
    ids=[case[0] for case in CASES],
)
def test_transition_table(
    name, state, description, outcome, config, command, fields, clamps, notes
):
    """Each rule gives the expected command, state, clamps and notes."""
    result = transition(state, description, outcome, config, scan(description))
    if command is None:
        assert result.command is None
    elif isinstance(command, Stop):
        assert isinstance(result.command, Stop)
    else:
        assert isinstance(result.command, Move)
        assert result.command.turn_deg == pytest.approx(command.turn_deg)
        assert result.command.forward_m == pytest.approx(command.forward_m)
    for key, value in fields.items():
        assert getattr(result.state, key) == value, key
    assert len(result.clamps) == len(clamps)
    for clamp, prefix in zip(result.clamps, clamps, strict=True):
        assert clamp.reason.startswith(prefix)
        assert clamp.allowed_m <= clamp.requested_m
    for word in notes:
        assert any(word in note for note in result.notes), result.notes
    if not notes:
        assert result.notes == ()


def test_history_and_previous_values_are_carried():
    """A step decision's history, thought, prediction, image and sentences become the state's."""
    decision = parse_step(replies.step("B", 1, 1.0, 30, thought="Turn toward the door."))
    result = transition(STEPPING, frontal(), decision, CONFIG)
    assert result.state.history == decision.updated_history
    assert result.state.previous_thought == "Turn toward the door."
    assert result.state.previous_prediction == "The kitchen counter ahead."
    assert result.state.previous_selected_image == 1
    assert result.state.previous_sentences == frontal().sentences
    initial = transition(State(), panorama(), parse_initial(replies.initial(2)), CONFIG)
    assert initial.state.history.trajectory_summary == "In a hallway."
    assert initial.state.history.instruction_progress[0].subgoal == "Walk into the kitchen"


def test_transition_is_pure():
    """The same inputs give equal results and the input state is unchanged."""
    decision = parse_step(replies.step("A", 2, 1.0))
    before = dataclasses.replace(REPEATING)
    a = transition(REPEATING, frontal(), decision, CONFIG)
    b = transition(REPEATING, frontal(), decision, CONFIG)
    assert a == b
    assert before == REPEATING


def test_misuse_is_a_clear_error():
    """A done state, or a decision of the wrong phase, raises InvalidInputError."""
    with pytest.raises(InvalidInputError, match="done"):
        transition(State(phase=Phase.DONE), frontal(), Failure("mllm", "x"), CONFIG)
    with pytest.raises(InvalidInputError, match="StepDecision"):
        transition(STEPPING, frontal(), parse_initial(replies.initial()), CONFIG)


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"max_steps": 0}, "max_steps"),
        ({"max_step_m": -1.0}, "max_step_m"),
        ({"options": "AXE"}, "options"),
        ({"frontal_yaws_deg": (30.0, 0.0)}, "frontal_yaws_deg"),
        ({"fpbr": "yes"}, "fpbr"),
        ({"describer": {}}, "describer"),
    ],
)
def test_bad_agent_config_is_rejected(kwargs, word):
    """AgentConfig validates every field and names the one that is wrong."""
    with pytest.raises(InvalidInputError, match=word):
        AgentConfig(**kwargs)
