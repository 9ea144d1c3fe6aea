"""The second architecture step as a user meets it: scheduling apart from the policy, one field
list per reply, one name per describer operation, the environment declared with its optional
parts, and old files still read."""

from __future__ import annotations

import json
import warnings

import pytest

import replies
from fastsmartway import (
    AgentConfig,
    InvalidInputError,
    Navigator,
    Scheduling,
    describe_frontal,
    describe_panorama,
    read_trace,
    scan_obstacles,
)
from fastsmartway.decisions import STEP_FIELDS, parse_step
from fastsmartway.describe import scan_views
from fastsmartway.phases import PHASES, ReplyRules
from fastsmartway.protocols import DensePath, Environment, TopDownViewer
from fastsmartway.testing import FixedSensor, RecordingRobot, ScriptedMLLM, make_view


def test_scheduling_is_the_navigators_and_its_keywords_are_checked(tmp_path):
    """Scheduling's fields are the navigator's keywords; an unknown one names them; the trace
    header records the policy and the scheduling apart."""
    nav = Navigator(ScriptedMLLM([replies.initial(1, 1.0), replies.step("E")]), FixedSensor(),
                    RecordingRobot(), tagging="beside", decision_timeout_s=5.0)  # fmt: skip
    assert nav.scheduling == Scheduling(tagging="beside", decision_timeout_s=5.0)
    with pytest.raises(InvalidInputError, match=r"unknown keyword arguments \['tagger_mode'\]"):
        Navigator(ScriptedMLLM([]), FixedSensor(), RecordingRobot(), tagger_mode="beside")
    with pytest.raises(InvalidInputError, match=r"Scheduling\.tagging"):
        Scheduling(tagging="sideways")
    nav.run("Go.", trace_path=tmp_path / "t.jsonl")
    header = read_trace(tmp_path / "t.jsonl").header
    assert header["scheduling"]["tagging"] == "beside"
    assert "tagging" not in header["config"]
    assert "structured_output" not in AgentConfig().to_dict()


def test_an_older_files_config_with_scheduling_keys_still_reads():
    """A trace header or results file of 0.2 carried tagging, look_ahead and structured_output
    in its config: AgentConfig.from_dict reads it without them."""
    old = {**AgentConfig(max_steps=7).to_dict(), "tagging": "beside", "look_ahead": False,
           "structured_output": False}  # fmt: skip
    assert AgentConfig.from_dict(old) == AgentConfig(max_steps=7)
    with pytest.raises(InvalidInputError, match=r"unknown settings \['speed'\]"):
        AgentConfig.from_dict({**old, "speed": 1})


def test_a_results_file_of_format_2_still_reads(tmp_path):
    """A results/2 file's settings read, its config without the scheduling keys."""
    from fastsmartway.eval.results import ResultsFile

    path = tmp_path / "results.jsonl"
    config = {**AgentConfig().to_dict(), "tagging": "inline", "look_ahead": True,
              "structured_output": True}  # fmt: skip
    path.write_text(json.dumps({"format": "fastsmartway-results/2",
                                "settings": {"config": config}}) + "\n")  # fmt: skip
    settings, rows = ResultsFile(path).read()
    assert settings["config"] == AgentConfig().to_dict()
    assert rows == []


def test_every_phase_derives_keys_and_schema_from_its_one_field_list():
    """For every combination of mechanisms, a phase's schema properties are its reply keys, in
    order, and the action keys are the keys before the history."""
    for spec in PHASES.values():
        for fpbr in (True, False):
            for disambiguation in (True, False):
                rules = ReplyRules(spec.images, "ABE", fpbr, disambiguation)
                keys = spec.reply_keys(rules)
                schema = spec.schema(rules)["schema"]
                assert list(schema["properties"]) == list(keys)
                assert schema["required"] == list(keys)
                assert spec.action_keys(rules) + spec.history_keys == keys
    step = PHASES[next(p for p in PHASES if not PHASES[p].panorama)]
    assert step.fields == STEP_FIELDS
    assert "Prediction" not in step.reply_keys(ReplyRules(3, fpbr=False))
    options = step.schema(ReplyRules(3, "BE"))["schema"]["properties"]["Action Option"]["enum"]
    assert options == ["B", "E"]
    with pytest.raises(Exception, match="was not offered"):
        parse_step(replies.step("A", 2, 1.0), options="BE")


def test_one_name_per_describer_operation_takes_views_or_their_scan():
    """describe_frontal/describe_panorama/scan_obstacles give the same from views and from their
    scan; 0.2's scan-taking names still work, with a DeprecationWarning."""
    import fastsmartway.clearance as clearance
    import fastsmartway.describe as describe

    frontal = [make_view(y, 2.5) for y in (30.0, 0.0, -30.0)]
    panorama = [make_view(30.0 * i, 4.0) for i in range(12)]
    assert describe_frontal(scan_views(frontal)) == describe_frontal(frontal)
    assert describe_panorama(scan_views(panorama)) == describe_panorama(panorama)
    scanned = scan_obstacles(scan_views(frontal))
    assert scanned.distance_m.tolist() == scan_obstacles(frontal).distance_m.tolist()
    for module, old, new in ((describe, "frontal_description", describe_frontal),
                             (describe, "panorama_description", describe_panorama),
                             (clearance, "obstacles_of", scan_obstacles)):  # fmt: skip
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            assert getattr(module, old) is new
        assert [w.category for w in caught] == [DeprecationWarning]


def test_the_environment_and_its_optional_parts_are_declared():
    """The built-in simulator's environment keeps a dense path, the habitat one also a top-down
    view; the plane of the tests has neither; all are Environments."""
    import fake_env
    from fastsmartway.sim import ProceduralEnvironment, procedural_episodes

    procedural, plane = ProceduralEnvironment(), fake_env.PlaneEnvironment()
    procedural.reset(procedural_episodes(1)[0])
    assert isinstance(procedural, Environment)
    assert isinstance(plane, Environment)
    assert isinstance(procedural, DensePath)
    from fastsmartway.habitat.environment import HabitatEnvironment

    assert hasattr(HabitatEnvironment, "top_down_view")
    assert hasattr(HabitatEnvironment, "path")
    assert not isinstance(plane, DensePath)
    assert not isinstance(plane, TopDownViewer)
