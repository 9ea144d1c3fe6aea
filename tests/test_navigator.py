"""The Navigator shell end to end with fakes: ablations, disambiguation, safety, failures, traces, replay."""

from __future__ import annotations

import dataclasses
import json

import pytest

import replies
from fastsmartway import (
    AgentConfig,
    Completion,
    MLLMError,
    MotionResult,
    Move,
    NavigationError,
    Navigator,
    StepRecord,
    Stop,
    Usage,
    read_trace,
)
from fastsmartway.errors import ReplayMissError
from fastsmartway.replay import RecordingMLLM, ReplayMLLM
from fastsmartway.testing import (
    FailingTagger,
    FixedSensor,
    FixedTagger,
    RecordingRobot,
    ScriptedMLLM,
    check_mllm,
    check_robot,
    check_sensor,
    check_tagger,
    make_view,
)

ABLATIONS = {
    "neither": AgentConfig(fpbr=False, disambiguation=False),
    "disambiguation_only": AgentConfig(fpbr=False, disambiguation=True),
    "both": AgentConfig(),
}
INSTRUCTION = "Walk into the kitchen area. Walk by the sink and oven. Stop by the sink."


class Clock:
    """A fake clock: every reading is 0.5 s after the previous one."""

    def __init__(self):
        self.now = 0.0

    def __call__(self):
        self.now += 0.5
        return self.now


def navigator(
    script, *, sensor=None, robot=None, tagger=None, config=None, mllm=None, memory=False
):
    """A navigator over fakes. The fakes' views do not change when the robot moves, so the
    obstacle memory (which moves remembered points with the robot) is off unless asked for."""
    config = AgentConfig() if config is None else config
    if not memory:
        config = dataclasses.replace(config, obstacle_memory_steps=0)
    return Navigator(
        mllm if mllm is not None else ScriptedMLLM(script),
        sensor if sensor is not None else FixedSensor(),
        robot if robot is not None else RecordingRobot(),
        tagger=tagger,
        config=config,
        clock=Clock(),
    )


def changing_sensor():
    """Frontal views whose wall distance changes every call, so no two steps repeat."""

    class Changing(FixedSensor):
        def observe(self, yaws_deg):
            self.calls.append(list(yaws_deg))
            d = 2.0 + 0.5 * len(self.calls)
            return [make_view(y, d, seed=len(self.calls)) for y in yaws_deg]

    return Changing()


@pytest.mark.parametrize("ablation", list(ABLATIONS))
def test_scripted_episode_for_each_ablation(ablation):
    """Initial, two frontal steps and a stop, under each of the paper's settings."""
    config = ABLATIONS[ablation]
    flags = {"fpbr": config.fpbr, "disambiguation": config.disambiguation}
    mllm = ScriptedMLLM(
        [
            replies.initial(4, 2.0),
            replies.step("A", 2, 1.0, **flags),
            replies.step("B", 1, 1.0, 30, **flags),
            replies.step("E", 2, 0.0, **flags),
        ]
    )
    robot = RecordingRobot()
    sensor = changing_sensor()
    result = navigator([], mllm=mllm, sensor=sensor, robot=robot, config=config).run(INSTRUCTION)
    assert result.stop_called
    assert result.done_reason == "stop"
    assert [r.phase for r in result.records] == ["initial", "step", "step", "step"]
    assert [len(c) for c in sensor.calls] == [12, 3, 3, 3]
    assert robot.commands[0] == Move(90.0, 2.0)
    assert robot.commands[1] == Move(0.0, 1.0)
    assert robot.commands[2] == Move(30.0, 1.0)
    assert isinstance(robot.commands[3], Stop)
    step_prompt = mllm.prompts[1].dump()
    assert ("Prediction" in step_prompt) is config.fpbr
    assert ('"Confuse"' in step_prompt) is config.disambiguation
    schema = mllm.schemas[1]["schema"]["properties"]
    assert ("Prediction" in schema) is config.fpbr
    assert ("Confuse" in schema) is config.disambiguation
    assert "Previous Thought: Keep going toward the kitchen." in mllm.prompts[2].dump()
    assert result.decisions == 4
    assert result.usage.total_tokens == 4 * 120


def test_disambiguation_round_trip():
    """Confuse=true: no motion, a 12-view panorama next, its decision re-orients, then frontal again."""
    mllm = ScriptedMLLM(
        [
            replies.initial(1, 1.0),
            replies.step("A", 2, 1.0, confuse=True),
            replies.disambiguation(3, 1.5),
            replies.step("E", 2, 0.0),
        ]
    )
    sensor, robot = changing_sensor(), RecordingRobot()
    result = navigator([], mllm=mllm, sensor=sensor, robot=robot).run(INSTRUCTION)
    assert [r.phase for r in result.records] == ["initial", "step", "disambiguation", "step"]
    assert [len(c) for c in sensor.calls] == [12, 3, 12, 3]
    assert result.records[1].command is None
    assert any("confused" in note for note in result.records[1].notes)
    assert robot.commands[1] == Move(60.0, 1.5)
    disambiguation_prompt = mllm.prompts[2].dump()
    assert "Left the hallway toward the kitchen." in disambiguation_prompt
    assert "Identify the completed steps" in disambiguation_prompt
    assert result.stop_called


def test_anti_stuck_turns_right_when_the_sentences_repeat():
    """Identical frontal views on consecutive steps add the -15 degree turn on the second."""
    mllm = ScriptedMLLM(
        [
            replies.initial(1, 1.0),
            replies.step("A", 2, 1.0),
            replies.step("A", 2, 1.0),
            replies.step("E"),
        ]
    )
    robot = RecordingRobot()
    result = navigator([], mllm=mllm, robot=robot).run(INSTRUCTION)
    assert robot.commands[1] == Move(0.0, 1.0)
    assert robot.commands[2].turn_deg == -15.0
    assert any("anti-stuck" in note for note in result.records[2].notes)


def test_safety_clamp_against_a_wall_one_metre_ahead():
    """The model asks for 3 m toward a wall 1 m away: the robot is sent 1 - 0.18 - 0.25 m and the clamp is recorded."""
    sensor = FixedSensor([make_view(y, 1.0) for y in (30.0, 0.0, -30.0)])
    robot = RecordingRobot()
    mllm = ScriptedMLLM([replies.initial(1, 0.5), replies.step("A", 2, 3.0), replies.step("E")])
    result = navigator([], mllm=mllm, sensor=sensor, robot=robot).run(INSTRUCTION)
    move = robot.commands[1]
    assert move.turn_deg == 0.0
    assert move.forward_m == pytest.approx(1.0 - 0.18 - 0.25, abs=1e-3)
    clamp = result.records[1].clamps[-1]
    assert "corridor clearance" in clamp.reason
    assert clamp.requested_m == 3.0
    assert clamp.allowed_m == pytest.approx(1.0 - 0.18 - 0.25, abs=1e-3)
    assert clamp.limit_distance_m == pytest.approx(1.0, abs=1e-3)
    assert abs(clamp.limit_azimuth_deg) < 1.0


def test_reask_recovers_from_a_bad_reply():
    """An unparseable reply is fed back with its problems; the second reply is used."""
    mllm = ScriptedMLLM(
        [replies.initial(1), "I would go forward.", replies.step("A", 2, 1.0), replies.step("E")]
    )
    result = navigator([], mllm=mllm).run(INSTRUCTION)
    record = result.records[1]
    assert record.replies == ["I would go forward.", replies.step("A", 2, 1.0)]
    assert record.problems == [["reply: no JSON object found; answer with one JSON object"]]
    assert record.decision.action_option == "A"
    second = mllm.prompts[2]
    assert second.messages[-2].role == "assistant"
    assert "no JSON object found" in second.messages[-1].text
    assert len(mllm.prompts[1]) == 2  # the first prompt object was not changed by the re-ask


def test_reask_exhaustion_is_a_recorded_failure_and_three_end_the_episode():
    """Three unusable replies (1 + 2 re-asks) fail the step without motion; three failed steps end it."""
    mllm = ScriptedMLLM([replies.initial(1)] + ["nope"] * 9)
    robot = RecordingRobot()
    result = navigator([], mllm=mllm, robot=robot).run(INSTRUCTION)
    failed = result.records[1:]
    assert len(failed) == 3
    assert all(len(r.replies) == 3 and r.command is None for r in failed)
    assert failed[0].failure.startswith("parse: no usable reply after 3 attempts")
    assert result.done_reason.startswith("3 consecutive failed steps; last: parse")
    assert not result.stop_called
    assert robot.moves == [Move(0.0, 2.0)]


def test_mllm_exceptions_are_recorded_failures():
    """An exception from the MLLM fails the step (no motion); the next step tries again."""
    mllm = ScriptedMLLM([replies.initial(1), TimeoutError("read timed out"), replies.step("E")])
    result = navigator([], mllm=mllm).run(INSTRUCTION)
    assert result.records[1].failure == "mllm: TimeoutError: read timed out"
    assert result.records[1].command is None
    assert result.stop_called


def test_tagger_exceptions_are_recorded_and_the_step_goes_on():
    """A failing tagger leaves the tags empty, says so in the notes, and the decision is still made."""
    mllm = ScriptedMLLM([replies.initial(1), replies.step("E")])
    result = navigator([], mllm=mllm, tagger=FailingTagger()).run(INSTRUCTION)
    assert all(r.tags == [[] for _ in r.yaws_deg] for r in result.records)
    assert all(any("tagging failed" in n for n in r.notes) for r in result.records)
    assert result.stop_called


def test_tags_reach_the_prompt_and_the_observed_objects():
    """Tagger names appear per image and in the carried 'observed objects'."""
    mllm = ScriptedMLLM([replies.initial(1), replies.step("E")])
    navigator([], mllm=mllm, tagger=FixedTagger(["sink", "oven"])).run(INSTRUCTION)
    text = mllm.prompts[1].dump()
    assert "Objects in Image 2: sink, oven" in text
    assert "Observed objects so far: sink, oven" in text


def test_robot_collision_is_recorded():
    """A collision reported by the robot is in the record's motion and notes; the episode goes on."""
    robot = RecordingRobot(collide_at={2})
    mllm = ScriptedMLLM([replies.initial(1), replies.step("A", 2, 1.0), replies.step("E")])
    result = navigator([], mllm=mllm, robot=robot, sensor=changing_sensor()).run(INSTRUCTION)
    assert result.records[1].motion == MotionResult(0.0, 0.5, collided=True)
    assert "the robot reported a collision" in result.records[1].notes
    assert result.records[1].pose.x == pytest.approx(2.5)
    assert result.stop_called


def test_robot_failure_ends_the_episode_and_sends_stop():
    """An exception from the robot ends the episode with the reason recorded, and Stop is sent."""
    robot = RecordingRobot(fail_at={2})
    mllm = ScriptedMLLM([replies.initial(1), replies.step("A", 2, 1.0), replies.step("E")])
    result = navigator([], mllm=mllm, robot=robot).run(INSTRUCTION)
    assert (
        result.done_reason == "robot error: RuntimeError: RecordingRobot: told to fail at command 2"
    )
    assert isinstance(robot.commands[-1], Stop)
    assert len(result.records) == 2
    assert result.records[-1].done_reason == result.done_reason


def test_sensor_failure_ends_the_episode_and_sends_stop():
    """An exception from the sensor ends the episode, recorded, and Stop is sent."""
    robot = RecordingRobot()
    mllm = ScriptedMLLM([replies.initial(1), replies.step("E")])
    result = navigator([], mllm=mllm, robot=robot, sensor=FixedSensor(fail_at_call=2)).run(
        INSTRUCTION
    )
    assert result.done_reason.startswith("sensor error: RuntimeError")
    assert isinstance(robot.commands[-1], Stop)


def test_sensor_returning_wrong_yaws_ends_the_episode():
    """Views at yaws other than requested are a sensor error."""

    class Wrong(FixedSensor):
        def observe(self, yaws_deg):
            return [make_view(0.0) for _ in yaws_deg]

    result = navigator([replies.initial(1)], sensor=Wrong()).run(INSTRUCTION)
    assert "asked for views at yaws" in result.done_reason


def test_max_steps_ends_without_stop():
    """After max_steps decisions the episode is over without a stop call."""
    mllm = ScriptedMLLM([replies.initial(1)] + [replies.step("D")] * 10)
    result = navigator([], mllm=mllm, config=AgentConfig(max_steps=4)).run(INSTRUCTION)
    assert result.decisions == 4
    assert result.done_reason == "max_steps (4) reached without a stop"
    assert not result.stop_called


def test_step_before_reset_and_after_done_are_errors():
    """step() needs reset(); after the end it refuses until the next reset()."""
    nav = navigator([replies.initial(1), replies.step("E")])
    with pytest.raises(NavigationError, match="reset"):
        nav.step()
    nav.run(INSTRUCTION)
    with pytest.raises(NavigationError, match="done"):
        nav.step()


def test_timings_cover_every_stage():
    """Each record has per-stage seconds from the injected clock, and the episode has their means."""
    result = navigator([replies.initial(1), replies.step("E")]).run(INSTRUCTION)
    for record in result.records:
        t = record.timings
        for stage in (
            "perception",
            "describe",
            "tagging",
            "prompt",
            "inference",
            "parse",
            "actuation",
        ):
            assert getattr(t, stage) == 0.5, stage
        assert t.total > 3.5
    assert result.mean_timings.inference == 0.5
    assert result.mean_timings.perception == 0.5


def test_trace_round_trip(tmp_path):
    """A run streams a JSONL trace whose header, records and result read back equal."""
    path = tmp_path / "episode.jsonl"
    nav = navigator(
        [replies.initial(1), replies.step("A", 2, 1.0), replies.step("E")], sensor=changing_sensor()
    )
    result = nav.run(INSTRUCTION, trace_path=path)
    trace = read_trace(path)
    assert trace.header["instruction"] == INSTRUCTION
    assert trace.header["config"]["max_steps"] == 20
    assert trace.header["package_version"]
    assert trace.records == result.records
    assert trace.result == result
    assert not trace.truncated
    lines = path.read_text().splitlines()
    assert [json.loads(line)["type"] for line in lines] == [
        "header",
        "step",
        "step",
        "step",
        "result",
    ]


def test_truncated_trace_reports_the_last_complete_step(tmp_path):
    """A trace cut in the middle of a line reads back up to the last complete step."""
    path = tmp_path / "episode.jsonl"
    nav = navigator(
        [replies.initial(1), replies.step("A", 2, 1.0), replies.step("E")], sensor=changing_sensor()
    )
    result = nav.run(INSTRUCTION, trace_path=path)
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:3]) + lines[3][: len(lines[3]) // 2])
    trace = read_trace(path)
    assert trace.truncated
    assert trace.result is None
    assert trace.last_step == result.records[1]


def test_trace_written_step_by_step(tmp_path):
    """The trace holds each step as soon as step() returns (flushed), before the episode ends."""
    path = tmp_path / "live.jsonl"
    with navigator([replies.initial(1), replies.step("A", 2, 1.0), replies.step("E")]) as nav:
        nav.reset(INSTRUCTION, trace_path=path)
        nav.step()
        assert len(read_trace(path).records) == 1
        nav.step()
        assert len(read_trace(path).records) == 2
    assert read_trace(path).result is None


def test_replay_reproduces_the_records(tmp_path):
    """An episode recorded with RecordingMLLM and replayed with ReplayMLLM gives the same records."""
    recording = tmp_path / "calls.jsonl"
    script = [replies.initial(4), "bad reply", replies.step("B", 1, 1.0, 30), replies.step("E")]
    live = navigator(
        [], mllm=RecordingMLLM(ScriptedMLLM(script), recording), sensor=changing_sensor()
    ).run(INSTRUCTION)
    replayed = navigator([], mllm=ReplayMLLM(recording), sensor=changing_sensor()).run(INSTRUCTION)
    assert [r.comparable() for r in replayed.records] == [r.comparable() for r in live.records]
    stored = recording.read_text()
    assert "bad reply" in stored  # replies are recorded...
    assert "Walk into the kitchen area" not in stored  # ...prompts only as fingerprints


def test_replay_of_an_unknown_prompt_is_a_clear_error(tmp_path):
    """A prompt that was never recorded raises ReplayMissError (recorded by the navigator as an MLLM failure)."""
    recording = tmp_path / "calls.jsonl"
    navigator(
        [], mllm=RecordingMLLM(ScriptedMLLM([replies.initial(1), replies.step("E")]), recording)
    ).run(INSTRUCTION)
    replay = ReplayMLLM(recording)
    other = navigator([], mllm=replay).run("A different instruction.")
    assert other.records[0].failure.startswith("mllm: ReplayMissError")
    with pytest.raises(ReplayMissError):
        replay.complete(_any_prompt())


def _any_prompt():
    from fastsmartway import Message, Prompt, TextPart

    return Prompt((Message("user", (TextPart("hello"),)),))


def test_usage_flows_into_records():
    """Token usage reported by the MLLM is summed over attempts into the step record."""
    mllm = ScriptedMLLM(
        [
            Completion(replies.initial(1), "m", Usage(1000, 50, 1050)),
            "oops",
            Completion(replies.step("E"), "m", Usage(900, 40, 940)),
        ]
    )
    result = navigator([], mllm=mllm).run(INSTRUCTION)
    assert result.records[0].usage.total_tokens == 1050
    assert result.records[1].usage.total_tokens == 120 + 940
    assert result.usage.total_tokens == 1050 + 1060
    assert result.records[0].model == "m"


def test_step_record_is_json_serialisable():
    """A StepRecord dumps to JSON and loads back equal."""
    result = navigator([replies.initial(1), replies.step("E")]).run(INSTRUCTION)
    for record in result.records:
        assert StepRecord.model_validate_json(record.model_dump_json()) == record


def test_fakes_pass_the_contract_checks():
    """The package's fakes implement their protocols (the checks a real adapter runs against itself)."""
    check_mllm(ScriptedMLLM(["{}", "{}"]))
    check_sensor(FixedSensor())
    check_robot(RecordingRobot())
    check_tagger(FixedTagger(["door"]))


def test_contract_checks_catch_broken_adapters():
    """An adapter that returns the wrong thing fails its contract check."""
    from fastsmartway.testing import ContractError

    class BadSensor:
        def observe(self, yaws_deg):
            return [make_view(0.0)]

    class BadRobot:
        def execute(self, command):
            return {"moved": 1.0}

    class BadMLLM:
        def complete(self, prompt, *, response_schema=None):
            return "text"

    for check, adapter in (
        (check_sensor, BadSensor()),
        (check_robot, BadRobot()),
        (check_mllm, BadMLLM()),
    ):
        with pytest.raises(ContractError):
            check(adapter)
    with pytest.raises(MLLMError, match="script"):
        ScriptedMLLM([]).complete(_any_prompt())


def test_obstacle_memory_moves_with_the_robot():
    """A wall seen 2 m ahead, then 1 m driven: the next step's clamp remembers it 1 m ahead, even
    though the (fake) views still show it at 2 m."""
    sensor = FixedSensor([make_view(y, 2.0) for y in (30.0, 0.0, -30.0)])
    robot = RecordingRobot()
    script = [replies.initial(1, 0.0), replies.step("A", 2, 1.0), replies.step("A", 2, 3.0)]
    nav = navigator(script, sensor=sensor, robot=robot, memory=True)
    nav.reset(INSTRUCTION)
    for _ in range(3):
        nav.step()
    first, second = robot.commands[1], robot.commands[2]
    assert first.forward_m == pytest.approx(1.0)
    # without the memory the views' wall at 2 m would allow 2 - 0.18 - 0.25 = 1.57 m
    assert 1.0 - 0.18 - 0.25 - 0.01 <= second.forward_m <= 0.65
    assert nav.records[2].clamps[-1].limit_distance_m < 1.1
