"""Parsing the MLLM's replies: a table of replies with their outcome, round trips, schemas."""

from __future__ import annotations

import copy
import json

import pytest
from hypothesis import given, strategies as st

from fastsmartway import (
    DecisionParseError,
    DisambiguationDecision,
    InitialDecision,
    InvalidInputError,
    StepDecision,
)
from fastsmartway.decisions import (
    disambiguation_schema,
    initial_schema,
    parse_disambiguation,
    parse_initial,
    parse_step,
    step_schema,
)
from fastsmartway.phases import reply_keys

PROGRESS = [
    {"Subgoal": "Go straight past the pool", "Status": "Completed"},
    {"Subgoal": "Walk between the bar and chairs", "Status": "In Progress"},
]
HISTORY = {"Trajectory Summary": "Walked past the pool.", "Instruction Progress": PROGRESS}
STEP = {
    "Thought": "The bar is ahead.",
    "Prediction": "Stools in front of the bar.",
    "Selected Image": 2,
    "Action Option": "A",
    "Degree": None,
    "Safe Distance": 1.5,
    "Confuse": False,
    "Updated History": HISTORY,
}
INITIAL = {
    "Thought": "The pool is in image 1.",
    "Selected Image": 1,
    "Safe Distance": 2.0,
    "Trajectory Summary": "Beside a pool.",
    "Instruction Progress": [{"Subgoal": "Go straight past the pool", "Status": "In Progress"}],
}
DISAMBIGUATION = {
    "Thought": "Turn back to the bar.",
    "Selected Image": 7,
    "Safe Distance": 0,
    "Updated History": HISTORY,
}


def edit(base, **changes):
    out = copy.deepcopy(base)
    for key, value in changes.items():
        key = key.replace("_", " ")
        if value is ...:
            del out[key]
        else:
            out[key] = value
    return out


def without(base, *keys):
    out = copy.deepcopy(base)
    for key in keys:
        del out[key]
    return out


def js(obj) -> str:
    return json.dumps(obj)


STEP_NO_FPBR = without(STEP, "Prediction")
STEP_NEITHER = without(STEP, "Prediction", "Confuse")
TURN_LEFT = edit(STEP, Action_Option="B", Degree=30)

# (phase, keyword arguments, reply text, expected: None for success or a substring of one problem)
CASES = [
    ("step", {}, js(STEP), None),
    ("step", {}, "```json\n" + js(STEP) + "\n```", None),
    ("step", {}, "Here is my decision:\n```json\n" + js(STEP) + "\n```\nGood luck!", None),
    ("step", {}, "I will go ahead. " + js(STEP) + " That is all.", None),
    ("step", {}, "\n\n   " + js(STEP) + "   \n", None),
    ("step", {}, json.dumps(STEP, indent=2), None),
    ("step", {}, js(TURN_LEFT), None),
    ("step", {}, js(edit(STEP, Action_Option="C", Degree=180)), None),
    ("step", {}, js(edit(STEP, Action_Option="D")), None),
    ("step", {}, js(edit(STEP, Action_Option="E", Safe_Distance=0)), None),
    ("step", {}, js(edit(STEP, Safe_Distance=2)), None),  # an integer distance is a number
    ("step", {"fpbr": False}, js(STEP_NO_FPBR), None),
    ("step", {"fpbr": False, "disambiguation": False}, js(STEP_NEITHER), None),
    ("step", {"options": "ABC"}, js(TURN_LEFT), None),
    ("step", {}, js(STEP)[:-20], "ends before the object is closed"),
    ("step", {}, js(STEP)[:60], "ends before the object is closed"),
    ("step", {}, "I think we should go forward.", "no JSON object found"),
    ("step", {}, "", "no JSON object found"),
    ("step", {}, js(STEP) + "\n" + js(STEP), "exactly one JSON object, found 2"),
    ("step", {}, js(edit(STEP, Extra=1)), "Extra: unknown key"),
    ("step", {}, js(without(STEP, "Thought")), "Thought: missing"),
    ("step", {}, js(edit(STEP, Thought="   ")), "Thought: Thought must not be empty"),
    (
        "step",
        {},
        js(edit(STEP, Selected_Image=4)),
        "Selected Image: must be an image number from 1 to 3",
    ),
    (
        "step",
        {},
        js(edit(STEP, Selected_Image=0)),
        "Selected Image: must be an image number from 1 to 3",
    ),
    (
        "step",
        {},
        js(edit(STEP, Selected_Image="2")),
        'Selected Image: Input should be a valid integer, got "2"',
    ),
    (
        "step",
        {},
        js(edit(STEP, Selected_Image=2.0)),
        "Selected Image: Input should be a valid integer",
    ),
    (
        "step",
        {},
        js(edit(STEP, Selected_Image=True)),
        "Selected Image: Input should be a valid integer",
    ),
    ("step", {"options": "ABCD"}, js(edit(STEP, Action_Option="E")), "'E' was not offered"),
    (
        "step",
        {},
        js(edit(STEP, Action_Option="F")),
        "Action Option: 'F' was not offered; choose one of A, B, C, D, E",
    ),
    ("step", {}, js(edit(STEP, Action_Option="a")), "Action Option"),
    ("step", {}, js(edit(TURN_LEFT, Degree=None)), "Degree: option B needs a Degree"),
    ("step", {}, js(edit(STEP, Action_Option="C", Degree=None)), "Degree: option C needs a Degree"),
    (
        "step",
        {},
        js(edit(TURN_LEFT, Degree=0)),
        "Degree: must be a whole number of degrees in (0, 180]",
    ),
    (
        "step",
        {},
        js(edit(TURN_LEFT, Degree=181)),
        "Degree: must be a whole number of degrees in (0, 180]",
    ),
    (
        "step",
        {},
        js(edit(TURN_LEFT, Degree=-30)),
        "Degree: must be a whole number of degrees in (0, 180]",
    ),
    ("step", {}, js(edit(TURN_LEFT, Degree=30.5)), "Degree: Input should be a valid integer"),
    ("step", {}, js(edit(STEP, Degree=30)), "Degree: must be null for option A"),
    ("step", {}, js(without(STEP, "Degree")), "Degree: missing"),
    (
        "step",
        {},
        js(edit(STEP, Safe_Distance=-0.5)),
        "Safe Distance: must be a finite distance >= 0",
    ),
    ("step", {}, js(edit(STEP, Safe_Distance=1e6)), "Safe Distance: must be at most 50 metres"),
    ("step", {}, js(STEP).replace("1.5", "NaN"), "NaN is not a JSON number"),
    ("step", {}, js(STEP).replace("1.5", "Infinity"), "Infinity is not a JSON number"),
    (
        "step",
        {},
        js(edit(STEP, Safe_Distance="1.5")),
        "Safe Distance: Input should be a valid number",
    ),
    ("step", {}, js(edit(STEP, Confuse="false")), "Confuse: Input should be a valid boolean"),
    ("step", {}, js(without(STEP, "Confuse")), "Confuse: missing"),
    ("step", {"disambiguation": False}, js(STEP_NO_FPBR), "Confuse: not expected"),
    ("step", {}, js(without(STEP, "Prediction")), "Prediction: missing"),
    ("step", {"fpbr": False}, js(STEP), "Prediction: not expected"),
    ("step", {}, js(edit(STEP, Prediction="")), "Prediction: must not be empty"),
    ("step", {}, js(without(STEP, "Updated History")), "Updated History: missing"),
    (
        "step",
        {},
        js(
            edit(
                STEP,
                Updated_History={
                    **HISTORY,
                    "Instruction Progress": [{"Subgoal": "x", "Status": "Done"}],
                },
            )
        ),
        "Updated History.Instruction Progress[0].Status",
    ),
    (
        "step",
        {},
        js(edit(STEP, Updated_History={**HISTORY, "Instruction Progress": []})),
        "at least one subgoal",
    ),
    (
        "step",
        {},
        js(
            edit(
                STEP,
                Updated_History={
                    "Trajectory Summary": "s",
                    "Instruction Progress": PROGRESS,
                    "Notes": 1,
                },
            )
        ),
        "Updated History.Notes: unknown key",
    ),
    (
        "step",
        {},
        js(STEP).replace('"Thought"', '"Thought": "a", "Thought"', 1),
        "Thought: the key appears more than once",
    ),
    (
        "step",
        {},
        "[" + js(STEP) + "]",
        None,
    ),  # brackets around the one object count as surrounding text
    (
        "step",
        {},
        js(STEP).replace(', "Action Option"', ' "Action Option"'),
        "is malformed: Expecting ','",
    ),
    ("initial", {}, js(INITIAL), None),
    ("initial", {}, "```json\n" + js(edit(INITIAL, Selected_Image=12)) + "\n```", None),
    (
        "initial",
        {},
        js(edit(INITIAL, Selected_Image=13)),
        "Selected Image: must be an image number from 1 to 12",
    ),
    ("initial", {"n_images": 8}, js(edit(INITIAL, Selected_Image=9)), "from 1 to 8"),
    ("initial", {}, js(edit(INITIAL, Confuse=False)), "Confuse: unknown key"),
    ("initial", {}, js(without(INITIAL, "Instruction Progress")), "Instruction Progress: missing"),
    (
        "initial",
        {},
        js(edit(INITIAL, Instruction_Progress=[{"Subgoal": "", "Status": "In Progress"}])),
        "Subgoal must not be empty",
    ),
    (
        "initial",
        {},
        js(edit(INITIAL, Safe_Distance=None)),
        "Safe Distance: Input should be a valid number",
    ),
    ("disambiguation", {}, js(DISAMBIGUATION), None),
    ("disambiguation", {}, "Re-orienting.\n" + js(DISAMBIGUATION), None),
    ("disambiguation", {}, js(edit(DISAMBIGUATION, Selected_Image=0)), "from 1 to 12"),
    (
        "disambiguation",
        {},
        js(edit(DISAMBIGUATION, Trajectory_Summary="x")),
        "Trajectory Summary: unknown key",
    ),
    (
        "disambiguation",
        {},
        js(without(DISAMBIGUATION, "Updated History")),
        "Updated History: missing",
    ),
]

PARSERS = {"step": parse_step, "initial": parse_initial, "disambiguation": parse_disambiguation}


def test_the_table_is_large_and_covers_every_phase():
    """At least 40 replies, all three phases, successes and failures."""
    assert len(CASES) >= 40
    assert {phase for phase, *_ in CASES} == set(PARSERS)
    assert any(expected is None for *_, expected in CASES)


@pytest.mark.parametrize(("phase", "kwargs", "text", "expected"), CASES)
def test_reply_table(phase, kwargs, text, expected):
    """Each reply parses, or fails with DecisionParseError naming the key and the problem."""
    parse = PARSERS[phase]
    if expected is None:
        decision = parse(text, **kwargs)
        assert decision.thought.strip()
        return
    with pytest.raises(DecisionParseError) as caught:
        parse(text, **kwargs)
    assert caught.value.raw == text
    assert any(expected in problem for problem in caught.value.problems), caught.value.problems


def test_parsed_values_use_snake_case_attributes():
    """A step decision exposes its fields in snake_case with the expected values."""
    decision = parse_step(js(TURN_LEFT))
    assert (decision.selected_image, decision.action_option, decision.degree) == (2, "B", 30)
    assert decision.safe_distance == 1.5
    assert decision.confuse is False
    assert decision.prediction == "Stools in front of the bar."
    assert decision.updated_history.instruction_progress[1].status == "In Progress"
    assert decision.updated_history.trajectory_summary == "Walked past the pool."


def test_every_violation_is_listed():
    """Several violations give several problems, one per key."""
    bad = edit(STEP, Selected_Image=9, Safe_Distance=-1, Extra=True)
    with pytest.raises(DecisionParseError) as caught:
        parse_step(js(bad))
    keys = sorted(problem.split(":")[0] for problem in caught.value.problems)
    assert keys == ["Extra", "Safe Distance", "Selected Image"]


def test_decisions_are_frozen():
    """Parsed decisions cannot be changed."""
    decision = parse_initial(js(INITIAL))
    with pytest.raises(Exception, match="frozen"):
        decision.selected_image = 3


def test_bad_parser_arguments_are_invalid_input():
    """Unknown option letters or a non-positive image count are InvalidInputError, not parse errors."""
    with pytest.raises(InvalidInputError, match="options"):
        parse_step(js(STEP), options="AXZ")
    with pytest.raises(InvalidInputError, match="n_images"):
        parse_initial(js(INITIAL), n_images=0)


# ---------------------------------------------------------------------------- hypothesis

texts = st.text(min_size=1, max_size=60).filter(lambda s: s.strip())
progress = st.lists(
    st.builds(
        lambda g, s: {"Subgoal": g, "Status": s},
        texts,
        st.sampled_from(["Completed", "In Progress", "Not Started"]),
    ),
    min_size=1,
    max_size=4,
)
history = st.builds(
    lambda t, p: {"Trajectory Summary": t, "Instruction Progress": p},
    st.text(max_size=60),
    progress,
)
distance = st.floats(0.0, 50.0, allow_nan=False)


@st.composite
def step_replies(draw):
    fpbr, disamb = draw(st.booleans()), draw(st.booleans())
    option = draw(st.sampled_from("ABCDE"))
    reply = {
        "Thought": draw(texts),
        "Selected Image": draw(st.integers(1, 3)),
        "Action Option": option,
        "Degree": draw(st.integers(1, 180)) if option in "BC" else None,
        "Safe Distance": draw(distance),
        "Updated History": draw(history),
    }
    if fpbr:
        reply["Prediction"] = draw(texts)
    if disamb:
        reply["Confuse"] = draw(st.booleans())
    return reply, fpbr, disamb


@given(step_replies())
def test_valid_step_round_trips(case):
    """A valid step decision serialised with its aliases parses back to an equal object."""
    reply, fpbr, disamb = case
    decision = parse_step(js(reply), fpbr=fpbr, disambiguation=disamb)
    again = parse_step(json.dumps(decision.to_json_dict()), fpbr=fpbr, disambiguation=disamb)
    assert again == decision
    assert decision.to_json_dict() == reply


@given(texts, st.integers(1, 12), distance, st.text(max_size=40), progress, history)
def test_valid_initial_and_disambiguation_round_trip(thought, image, safe, summary, prog, hist):
    """Initial and disambiguation decisions round-trip through their aliased JSON."""
    initial = {
        "Thought": thought,
        "Selected Image": image,
        "Safe Distance": safe,
        "Trajectory Summary": summary,
        "Instruction Progress": prog,
    }
    decision = parse_initial(js(initial))
    assert parse_initial(json.dumps(decision.to_json_dict())) == decision
    assert isinstance(decision, InitialDecision)
    other = {
        "Thought": thought,
        "Selected Image": image,
        "Safe Distance": safe,
        "Updated History": hist,
    }
    decision2 = parse_disambiguation("```json\n" + js(other) + "\n```")
    assert parse_disambiguation(json.dumps(decision2.to_json_dict())) == decision2
    assert isinstance(decision2, DisambiguationDecision)


def outcome(parse, text):
    """The decision, or the DecisionParseError it raised (any other exception propagates)."""
    try:
        return parse(text)
    except DecisionParseError as err:
        return err


@given(st.text(max_size=300))
def test_arbitrary_text_raises_only_decision_parse_error(text):
    """Any text either parses or raises DecisionParseError carrying that text."""
    for parse in PARSERS.values():
        result = outcome(parse, text)
        if isinstance(result, DecisionParseError):
            assert result.raw == text
            assert result.problems


json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=10),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=10), inner, max_size=4)
    ),
    max_leaves=12,
)


@given(
    st.dictionaries(st.sampled_from([*STEP, "Other"]), json_values, max_size=9),
    st.text(max_size=20),
)
def test_arbitrary_objects_raise_only_decision_parse_error(obj, prose):
    """Any JSON object (right keys, wrong values) in prose parses or raises DecisionParseError."""
    text = prose.replace("{", "").replace("}", "") + js(obj)
    result = outcome(parse_step, text)
    assert isinstance(result, (StepDecision, DecisionParseError))
    if isinstance(result, DecisionParseError):
        assert result.problems


def walk_objects(schema):
    if isinstance(schema, dict):
        if schema.get("type") == "object":
            yield schema
        for value in schema.values():
            yield from walk_objects(value)
    elif isinstance(schema, list):
        for value in schema:
            yield from walk_objects(value)


@pytest.mark.parametrize(
    "response_format",
    [
        initial_schema(),
        disambiguation_schema(),
        step_schema(),
        step_schema(fpbr=False, disambiguation=False),
        step_schema("ABCE", fpbr=True, disambiguation=False),
    ],
)
def test_schemas_are_strict_structured_output_schemas(response_format):
    """Every object lists all its properties as required and forbids others; the name is set."""
    assert response_format["strict"] is True
    assert response_format["name"]
    objects = list(walk_objects(response_format["schema"]))
    assert objects
    for obj in objects:
        assert obj["additionalProperties"] is False
        assert sorted(obj["required"]) == sorted(obj["properties"])


def test_step_schema_follows_the_switches_and_options():
    """Prediction and Confuse exist only when switched on; options are the offered letters; Degree is nullable."""
    full = step_schema()["schema"]["properties"]
    assert {"Prediction", "Confuse"} <= set(full)
    bare = step_schema(fpbr=False, disambiguation=False)["schema"]["properties"]
    assert "Prediction" not in bare
    assert "Confuse" not in bare
    assert step_schema("ABE")["schema"]["properties"]["Action Option"]["enum"] == ["A", "B", "E"]
    assert full["Degree"]["type"] == ["integer", "null"]
    assert initial_schema(12)["schema"]["properties"]["Selected Image"]["enum"] == list(
        range(1, 13)
    )


def test_schema_keys_match_the_models():
    """The schemas' keys are exactly the models' JSON keys."""
    aliases = {f.alias for f in StepDecision.model_fields.values()}
    assert set(step_schema()["schema"]["properties"]) == aliases
    assert set(initial_schema()["schema"]["properties"]) == {
        f.alias for f in InitialDecision.model_fields.values()
    }
    assert set(disambiguation_schema()["schema"]["properties"]) == {
        f.alias for f in DisambiguationDecision.model_fields.values()
    }


@pytest.mark.parametrize("fpbr", [True, False])
@pytest.mark.parametrize("disambiguation", [True, False])
def test_reply_keys_are_the_schemas_keys_in_order(fpbr, disambiguation):
    """reply_keys() lists each phase's top-level keys in the order its JSON Schema requires them."""
    step = step_schema(fpbr=fpbr, disambiguation=disambiguation)["schema"]["required"]
    assert list(reply_keys("step", fpbr=fpbr, disambiguation=disambiguation)) == step
    assert list(reply_keys("initial")) == initial_schema()["schema"]["required"]
    assert list(reply_keys("disambiguation")) == disambiguation_schema()["schema"]["required"]
    with pytest.raises(InvalidInputError, match="phase"):
        reply_keys("tagging")
