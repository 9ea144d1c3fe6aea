"""One phase table: the lean reply profile on every path (regressions), one spelling of each
phase, and the table's rules read by every module that treats phases differently."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

import replies
from fastsmartway import (
    AgentConfig,
    DisambiguationDecision,
    InitialDecision,
    InvalidInputError,
    Navigator,
    Phase,
    StepDecision,
    read_trace,
)
from fastsmartway.phases import PHASES, phase_named, spec_of
from fastsmartway.records import StepRecord
from fastsmartway.testing import FixedSensor, RecordingRobot, ScriptedMLLM, make_view
from test_streaming import StreamingFake

LEAN = AgentConfig(reply_profile="lean", obstacle_memory_steps=0)


def lean_step(option: str = "A", progress: list | None = None) -> str:
    """A step reply that follows the lean prompt: Instruction Progress lists only the subgoals
    whose status changed, here none."""
    reply = json.loads(replies.step(option, 2, 1.0))
    reply["Updated History"]["Instruction Progress"] = [] if progress is None else progress
    return json.dumps(reply)


def sensor():
    return FixedSensor([make_view(y, 4.0) for y in (30.0, 0.0, -30.0)])


def test_lean_replies_without_streaming_are_accepted_and_merged():
    """The default (non-streaming) path: an empty lean progress is a valid step, not three
    re-asks and a failed step; the carried subgoals stay as they were."""
    mllm = ScriptedMLLM([replies.initial(1, 1.0), lean_step("A"), lean_step("E")])
    result = Navigator(mllm, sensor(), RecordingRobot(), config=LEAN).run("Walk to the kitchen.")
    assert [r.failure for r in result.records] == [None, None, None]
    assert [len(r.replies) for r in result.records] == [1, 1, 1]  # no re-ask
    assert result.done_reason == "stop"
    initial = result.records[0].decision
    assert isinstance(initial, InitialDecision)
    # the initial panorama's subgoals carry through steps that changed none
    last = result.records[-1]
    assert isinstance(last.decision, StepDecision)
    assert last.decision.updated_history.instruction_progress == ()


def test_lean_merge_applies_on_the_non_streaming_path():
    """A lean step that changes one subgoal's status merges it into the carried list."""
    changed = [{"Subgoal": "Walk into the kitchen", "Status": "Completed"}]
    mllm = ScriptedMLLM([replies.initial(1, 1.0), lean_step("A", changed)])
    nav = Navigator(mllm, sensor(), RecordingRobot(), config=LEAN)
    nav.reset("Walk to the kitchen.")
    nav.step()
    nav.step()
    progress = [(g.subgoal, g.status) for g in nav.state.history.instruction_progress]
    assert progress == [("Walk into the kitchen", "Completed"), ("Stop by the sink", "Not Started")]


def test_lean_replies_with_streaming_act_early_and_merge():
    """The streaming path (early action) accepts the same lean replies."""
    fake = StreamingFake([replies.initial(1, 1.0), lean_step("A"), lean_step("E")])
    result = Navigator(fake, sensor(), RecordingRobot(), config=LEAN).run("Walk to the kitchen.")
    assert [r.failure for r in result.records] == [None, None, None]
    assert all(r.stream is not None and r.stream.action_s is not None for r in result.records)
    assert fake.completes == 0
    assert result.done_reason == "stop"


def test_a_lean_trace_reads_back(tmp_path):
    """A StepRecord holding a lean decision (empty progress) validates when read back, so
    read_trace and replay work on lean traces."""
    path = tmp_path / "lean.jsonl"
    mllm = ScriptedMLLM([replies.initial(1, 1.0), lean_step("A"), lean_step("E")])
    result = Navigator(mllm, sensor(), RecordingRobot(), config=LEAN).run("Walk.", trace_path=path)
    trace = read_trace(path)
    assert [r.comparable() for r in trace.records] == [r.comparable() for r in result.records]
    assert trace.records[1].decision.updated_history.instruction_progress == ()


def test_traces_of_format_2_read_with_the_old_spelling(tmp_path):
    """Format /2 spelled the phase "disambiguate": read back as the one spelling."""
    record = {
        "index": 0,
        "phase": "disambiguate",
        "yaws_deg": [0.0],
        "decision": json.loads(replies.disambiguation(1)),
    }
    path = tmp_path / "old.jsonl"
    path.write_text(
        json.dumps({"type": "header", "format": "fastsmartway-trace/2"}) + "\n"
        + json.dumps({"type": "step", "record": record}) + "\n"
    )  # fmt: skip
    (read,) = read_trace(path).records
    assert read.phase == "disambiguation"
    assert isinstance(read.decision, DisambiguationDecision)
    assert StepRecord.model_validate({**record, "phase": "disambiguation"}) == read


def run_cli(*args: str) -> str:
    done = subprocess.run(
        [sys.executable, "-m", "fastsmartway.cli", *args], capture_output=True, text=True,
        timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_prompt_command_honours_the_reply_and_motion_profiles():
    """`fastsmartway prompt --reply lean` renders the lean step prompt, `--profile paper` the
    prompt without the clamping promise; the default is neither."""
    default = run_cli("prompt", "--phase", "step")
    lean = run_cli("prompt", "--phase", "step", "--reply", "lean")
    paper = run_cli("prompt", "--phase", "step", "--profile", "paper")
    assert "only the subgoals whose status changed" in lean
    assert "only the subgoals whose status changed" not in default
    assert "never drives further than is safe" in default
    assert "never drives further than is safe" not in paper
    assert len({default, lean, paper}) == 3


def test_one_spelling_per_phase():
    """Prompts, records and the table use the Phase value; the table covers every decision
    phase and each decision type belongs to exactly one phase."""
    assert set(PHASES) == {Phase.INITIAL, Phase.STEP, Phase.DISAMBIGUATION}
    assert {spec.name for spec in PHASES.values()} == {"initial", "step", "disambiguation"}
    for phase, spec in PHASES.items():
        assert spec.phase is phase
        assert phase_named(spec.name) is phase
    with pytest.raises(InvalidInputError, match="phase"):
        phase_named("disambiguate")  # only an old trace may use the old spelling
    assert phase_named("disambiguate", legacy=True) is Phase.DISAMBIGUATION
    with pytest.raises(InvalidInputError):
        phase_named("done")
    decision = StepDecision.model_validate_json(replies.step("E"), by_alias=True)
    assert spec_of(decision) is PHASES[Phase.STEP]


def test_only_the_step_phase_honours_the_reply_profile():
    """The lean profile is a step-reply profile: panorama replies are judged as always."""
    assert LEAN.reply_rules(Phase.STEP, 3).lean is True
    assert LEAN.reply_rules(Phase.INITIAL, 12).lean is False
    assert LEAN.reply_rules(Phase.DISAMBIGUATION, 12).lean is False
    assert AgentConfig().reply_rules(Phase.STEP, 3).lean is False
