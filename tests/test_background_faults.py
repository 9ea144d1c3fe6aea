"""A fault in each background task of the navigator (the early motion, the look-ahead, the tagger
inline and beside, a decision under its deadline) stops the robot and is recorded; the tagger
never holds a step past its deadline, never runs twice at once, and every billed tagging call is
counted (docs/failures.md, docs/latency.md)."""

from __future__ import annotations

import json
import threading
import time

import pytest

import replies
from fastsmartway import (
    AgentConfig,
    Completion,
    MLLMTagger,
    Move,
    Navigator,
    Stop,
    Usage,
)
from fastsmartway.testing import FixedSensor, RecordingRobot, ScriptedMLLM, make_view
from test_streaming import StreamingFake

FRONTAL = [make_view(y, 6.0) for y in (30.0, 0.0, -30.0)]
PANORAMA = [make_view(30.0 * i, 6.0) for i in range(12)]


class Views:
    """Twelve or three views; ``fail_at`` (1-based call) raises, ``garbage_at`` answers junk."""

    def __init__(self, fail_at=None, garbage_at=None):
        self.fail_at, self.garbage_at, self.calls = fail_at, garbage_at, 0

    def observe(self, yaws):
        self.calls += 1
        if self.calls == self.fail_at:
            raise OSError("the camera's USB link dropped")
        if self.calls == self.garbage_at:
            return ["not a view"] * len(yaws)
        return PANORAMA if len(yaws) == 12 else FRONTAL


class BlockingTagger:
    """Blocks ``delay_s`` per call; counts calls running at once; ``reply`` answers each."""

    def __init__(self, delay_s, reply=None):
        self.delay_s, self.reply = delay_s, reply
        self.lock = threading.Lock()
        self.running = self.max_running = self.calls = 0

    def tag(self, images):
        with self.lock:
            self.calls += 1
            self.running += 1
            self.max_running = max(self.max_running, self.running)
        try:
            time.sleep(self.delay_s)
            return self.reply(images) if self.reply else [["door"] for _ in images]
        finally:
            with self.lock:
                self.running -= 1


SCRIPT = [replies.initial(1, 1.0), replies.step("A", 2, 0.5), replies.step("A", 2, 0.5),
          replies.step("E")]  # fmt: skip


_BEFORE: set[threading.Thread] = set()


@pytest.fixture(scope="module", autouse=True)
def _compiled():
    """The kernels compiled first: the timed steps below must not include numba's compile
    (seconds on a fresh machine, whose disk cache is empty)."""
    from fastsmartway import warmup

    warmup()


@pytest.fixture(autouse=True)
def _threads_before():
    _BEFORE.clear()
    _BEFORE.update(threading.enumerate())


def _threads(prefix="fastsmartway"):
    """The navigator's threads started since the test began (another test's stragglers aside)."""
    return [t for t in threading.enumerate() if t.name.startswith(prefix) and t not in _BEFORE]


def _tagging_threads():
    return _threads("fastsmartway-tagging")


def _wait_threads_gone(seconds):
    deadline = time.monotonic() + seconds
    while _tagging_threads() and time.monotonic() < deadline:
        time.sleep(0.05)
    return _tagging_threads()


@pytest.mark.parametrize("tagging", ["inline", "beside"])
def test_a_blocking_tagger_never_holds_a_step_past_the_deadline(tagging):
    """A tagger that blocks 3 s under a 0.5 s deadline: each step returns within the deadline
    and slack, says it went on without tags; the tagger never runs twice at once; the episode
    takes far less than its taggings would."""
    tagger = BlockingTagger(3.0)
    config = AgentConfig(obstacle_memory_steps=0)
    nav = Navigator(ScriptedMLLM(SCRIPT), Views(), RecordingRobot(), tagger=tagger, config=config,
                    decision_timeout_s=0.5, join_timeout_s=0.1, tagging=tagging)  # fmt: skip
    nav.reset("Go to the door.")
    start = time.perf_counter()
    walls = []
    while not nav.done:
        t = time.perf_counter()
        record = nav.step()
        walls.append(time.perf_counter() - t)
    assert max(walls) < 0.5 + 0.6, walls
    assert time.perf_counter() - start < 3.0
    notes = [n for r in nav.records for n in r.notes]
    assert any("tagging abandoned: no tags within 0.5 s" in n for n in notes) or tagging == "beside"
    assert any("tagging skipped: the tagger is still busy" in n for n in notes)
    assert record.done_reason == "stop"
    assert tagger.max_running == 1
    assert _wait_threads_gone(4.0) == []
    assert tagger.max_running == 1


def test_a_tagger_answering_a_megabyte_of_names_is_cut_to_the_prompts_budget():
    """1 MB tag names: the prompt shows them cut (40 characters, 20 names an image), noted;
    the episode goes on instead of ending with a prompt error."""
    huge = ["x" * 1_000_000, *[f"thing{i}" for i in range(50)]]
    tagger = BlockingTagger(0.0, reply=lambda images: [list(huge) for _ in images])
    nav = Navigator(ScriptedMLLM(SCRIPT), Views(), RecordingRobot(), tagger=tagger,
                    config=AgentConfig(obstacle_memory_steps=0))  # fmt: skip
    result = nav.run("Go to the door.")
    assert result.done_reason == "stop"
    first = result.records[0]
    assert all(len(names) == 20 and len(names[0]) == 40 for names in first.tags)
    assert any("tags cut to the prompt's budget" in n for n in first.notes)
    assert first.prompt_chars < 100_000


class _Billed:
    """A model for MLLMTagger: tagging replies that do not parse, each billed 3,000 tokens."""

    def __init__(self, delay_s=0.0, text="no JSON here"):
        self.delay_s, self.text = delay_s, text
        self.calls = 0

    def complete(self, prompt, *, response_schema=None):
        self.calls += 1
        time.sleep(self.delay_s)
        return Completion(self.text, "m", Usage(2_900, 100, 3_000))


def test_an_unparseable_tagging_reply_is_still_counted():
    """The server billed 3,000 tokens for a reply that does not parse: the record counts them."""
    nav = Navigator(ScriptedMLLM(SCRIPT), Views(), RecordingRobot(), tagger=MLLMTagger(_Billed()),
                    config=AgentConfig(obstacle_memory_steps=0))  # fmt: skip
    result = nav.run("Go to the door.")
    first = result.records[0]
    assert first.tagging_calls == 1
    assert first.tagging_usage == Usage(2_900, 100, 3_000)
    assert any("tagging failed" in n for n in first.notes)
    assert first.tagging_usage_unknown == 0


def test_an_abandoned_tagging_call_is_counted_when_it_ends_or_counted_unknown():
    """A billed tagging call past its deadline: its 3,000 tokens land on the record of the step
    during which it ended; one still running when the episode ends is counted unknown."""
    tags = json.dumps({f"Image {i}": ["door"] for i in range(1, 13)})
    model = _Billed(delay_s=0.8, text=tags)
    slow = [replies.initial(1, 1.0), replies.step("A", 2, 0.5), replies.step("A", 2, 0.5),
            replies.step("A", 2, 0.5), replies.step("E")]  # fmt: skip

    class SlowDecisions(ScriptedMLLM):
        def complete(self, prompt, *, response_schema=None):
            time.sleep(0.3)
            return super().complete(prompt, response_schema=response_schema)

    nav = Navigator(SlowDecisions(slow), Views(), RecordingRobot(), tagger=MLLMTagger(model),
                    config=AgentConfig(obstacle_memory_steps=0), tagging_timeout_s=0.2,
                    join_timeout_s=0.05)  # fmt: skip
    result = nav.run("Go to the door.")
    known = sum(r.tagging_usage.total_tokens for r in result.records if r.tagging_usage)
    unknown = sum(r.tagging_usage_unknown for r in result.records)
    assert model.calls >= 2
    # every call billed is counted once: by its tokens, or as unknown
    assert known + 3_000 * unknown == 3_000 * model.calls
    assert any("abandoned tagging call ended" in n for r in result.records for n in r.notes)
    assert _wait_threads_gone(2.0) == []


@pytest.mark.parametrize("kind", ["raises", "garbage"])
def test_a_fault_of_the_early_motion_stops_the_robot_and_is_recorded(kind):
    """The motion thread's robot call raises or returns garbage: the episode ends recorded, the
    stream is abandoned, Stop is the last command."""

    class Faulty(RecordingRobot):
        def execute(self, command):
            if isinstance(command, Move) and len(self.moves) == 1:
                super().execute(command)
                if kind == "raises":
                    raise OSError("the base's motor driver faulted")
                return "moved, probably"
            return super().execute(command)

    robot = Faulty()
    script = [replies.initial(1, 1.0), replies.step("A", 2, 0.5), replies.step("E")]
    nav = Navigator(StreamingFake(script, delay_s=0.002), FixedSensor(FRONTAL), robot,
                    config=AgentConfig(obstacle_memory_steps=0))  # fmt: skip
    result = nav.run("Go.")
    assert result.done_reason.startswith("robot error")
    assert isinstance(robot.commands[-1], Stop)
    assert not _threads()


@pytest.mark.parametrize("kind", ["raises", "garbage"])
def test_a_fault_of_the_look_ahead_stops_the_robot_and_is_recorded(kind):
    """The look-ahead's sensor call (in its own thread) raises or answers junk: the next step
    ends the episode with a sensor error, the robot is stopped, no thread is left."""
    views = Views(**({"fail_at": 2} if kind == "raises" else {"garbage_at": 2}))
    robot = RecordingRobot()
    script = [replies.initial(1, 1.0), replies.step("A", 2, 0.5), replies.step("E")]
    nav = Navigator(StreamingFake(script, delay_s=0.002), views, robot,
                    config=AgentConfig(obstacle_memory_steps=0))  # fmt: skip
    result = nav.run("Go.")
    assert result.done_reason.startswith("sensor error")
    assert views.calls == 2  # the look-ahead of step 1 failed
    assert len(result.records) == 2
    assert any("the perception started ahead failed" in n for n in result.records[-1].notes)
    assert isinstance(robot.commands[-1], Stop)
    assert not _threads()


def test_a_decision_call_past_its_deadline_is_a_failed_step_and_its_thread_is_joined():
    """A model that hangs 0.6 s under a 0.2 s deadline: failed steps without motion, the
    episode ends after the failures allowed, Stop last, the call's thread joined at the end."""

    class Hanging(ScriptedMLLM):
        def complete(self, prompt, *, response_schema=None):
            time.sleep(0.6)
            return super().complete(prompt, response_schema=response_schema)

    robot = RecordingRobot()
    nav = Navigator(Hanging(SCRIPT), Views(), robot, decision_timeout_s=0.2,
                    config=AgentConfig(max_consecutive_failures=2))  # fmt: skip
    result = nav.run("Go.")
    assert all("DecisionTimeoutError" in (r.failure or "") for r in result.records)
    assert robot.moves == []
    assert isinstance(robot.commands[-1], Stop)
    time.sleep(0.7)
    assert not _threads()


def test_free_text_mode_never_acts_on_a_draft_object():
    """structured_output=False, a streamed reply with a malformed draft ("A", 2 m) and a valid
    final object ("E"): nothing is executed early; the full parser keeps the final object, the
    robot stops where it is (it drove 2 m before this fix)."""
    draft = json.loads(replies.step("A", 2, 2.0))
    text = json.dumps(draft)[:-1] + ", }" + "\nCorrection:\n" + replies.step("E", 2, 0.0)
    robot = RecordingRobot()
    nav = Navigator(StreamingFake([replies.initial(1, 0.5), text]), FixedSensor(FRONTAL), robot,
                    config=AgentConfig(obstacle_memory_steps=0), structured_output=False)  # fmt: skip
    nav.reset("Walk to the kitchen.")
    nav.step()
    record = nav.step()
    assert robot.commands[-1] == Stop()
    assert [m.forward_m for m in robot.moves] == [0.5]
    assert record.decision.action_option == "E"
    assert record.stream is not None
    assert record.stream.action_s is None


def test_an_early_motion_that_hangs_past_its_deadline_is_halted_and_recorded():
    """A robot whose Move blocks until asked to stop, motion_timeout_s 0.3: the step ends the
    episode as a robot error, the halt's stop request frees the call, Stop is last, no thread
    is left."""

    class Stuck(RecordingRobot):
        def __init__(self):
            super().__init__()
            self.stop = threading.Event()

        def request_stop(self):
            self.stop.set()

        def execute(self, command):
            if isinstance(command, Move):
                self.stop.wait(30.0)
            elif isinstance(command, Stop):
                self.stop.clear()
            return super().execute(command)

    robot = Stuck()
    script = [replies.initial(1, 1.0), replies.step("E")]
    nav = Navigator(StreamingFake(script, delay_s=0.001), FixedSensor(FRONTAL), robot,
                    config=AgentConfig(obstacle_memory_steps=0), motion_timeout_s=0.3)  # fmt: skip
    start = time.perf_counter()
    result = nav.run("Go.")
    assert time.perf_counter() - start < 3.0
    assert "the motion did not return within 0.3 s" in result.done_reason
    assert result.records[-1].ended_by == "infrastructure"
    assert isinstance(robot.commands[-1], Stop)
    assert any("returned" in n and "after the halt" in n for n in result.records[-1].notes)
    assert not _threads()


def test_a_look_ahead_that_hangs_past_its_deadline_ends_the_episode_recorded():
    """The look-ahead's capture blocks 1.5 s, perception_timeout_s 0.2: the next step ends the
    episode as a sensor error (TimeoutError), Stop last, and the capture is joined at the end."""

    class Slow(Views):
        def observe(self, yaws):
            if self.calls == 1:
                time.sleep(1.5)
            return super().observe(yaws)

    robot = RecordingRobot()
    script = [replies.initial(1, 1.0), replies.step("A", 2, 0.5), replies.step("E")]
    nav = Navigator(StreamingFake(script, delay_s=0.002), Slow(), robot,
                    config=AgentConfig(obstacle_memory_steps=0), perception_timeout_s=0.2,
                    join_timeout_s=2.0)  # fmt: skip
    result = nav.run("Go.")
    assert "the look-ahead gave no views within 0.2 s" in result.done_reason
    assert result.records[-1].error_type == "TimeoutError"
    assert isinstance(robot.commands[-1], Stop)
    assert not _threads()
