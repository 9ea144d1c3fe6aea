"""Streaming: SSE in the client, the incremental reply reader, and acting before the reply ends."""

from __future__ import annotations

import json
import time

import pytest
from hypothesis import given, settings, strategies as st

import replies
from fake_server import FakeServer, completion, sse_events
from fastsmartway import (
    AgentConfig,
    BadResponseError,
    Completion,
    DecisionParseError,
    Message,
    MLLMConnectionError,
    Move,
    Navigator,
    OpenAIChat,
    Prompt,
    RetriesExhaustedError,
    RetryPolicy,
    ServerError,
    TextPart,
    Usage,
)
from fastsmartway.decisions import parse_initial, parse_step
from fastsmartway.phases import ReplyRules
from fastsmartway.reader import ReplyReader
from fastsmartway.testing import FixedSensor, RecordingRobot, make_view

PROMPT = Prompt((Message("user", (TextPart("hello"),)),))


def client(server, **kwargs):
    return OpenAIChat("m", base_url=server.url, retry=RetryPolicy(max_retries=2, base_delay_s=0.0),
                      sleep=lambda s: None, **kwargs)  # fmt: skip


# -- the client ----------------------------------------------------------------------------


def test_stream_yields_deltas_then_the_whole_completion_with_usage():
    """SSE chunks arrive as deltas; the final chunk's usage (with cached tokens) is kept."""
    text = replies.step("A", 2, 1.0)
    with FakeServer([("sse", sse_events(text, cached=64), 0.0)]) as server, client(server) as c:
        stream = c.stream(PROMPT)
        deltas = list(stream)
        body = server.requests[0]["body"]
    assert "".join(deltas) == text
    assert len(deltas) > 3
    assert stream.completion.text == text
    assert stream.completion.usage == Usage(100, 20, 120, 64)
    assert stream.completion.finish_reason == "stop"
    assert body["stream"] is True
    assert body["stream_options"] == {"include_usage": True}


def test_stream_true_makes_complete_read_sse():
    """OpenAIChat(stream=True).complete() reads the reply as server-sent events."""
    text = replies.initial(1)
    with FakeServer([("sse", sse_events(text), 0.0)]) as server, client(server, stream=True) as c:
        result = c.complete(PROMPT)
    assert result.text == text
    assert result.usage.total_tokens == 120


def test_errors_before_the_first_byte_are_retried():
    """A 503 at the start of a stream is retried like any request; then the stream flows."""
    text = replies.initial(1)
    with FakeServer([("json", 503, {"error": {"message": "busy"}}, {}),
                     ("sse", sse_events(text), 0.0)]) as server, client(server) as c:  # fmt: skip
        assert "".join(c.stream(PROMPT)) == text
        assert len(server.requests) == 2


def test_a_stream_cut_mid_way_is_a_typed_error_and_not_retried():
    """The connection drops after some deltas: MLLMConnectionError from the iteration, one request."""
    events = sse_events(replies.step("A", 2, 1.0), pieces=10)
    with FakeServer([("sse", events, 0.0, 5)]) as server, client(server) as c:
        stream = c.stream(PROMPT)
        got = []
        iterator = iter(stream)
        got.append(next(iterator))
        with pytest.raises(MLLMConnectionError, match=r"cut off|ended without finishing"):
            got.extend(iterator)
        assert got
        assert len(server.requests) == 1


def test_an_error_event_mid_stream_is_a_server_error():
    """A `data: {"error": ...}` event: ServerError naming it, not retried."""
    events = [
        *sse_events("partial", pieces=2, done=False)[:2],
        json.dumps({"error": {"message": "overloaded"}}),
    ]
    with FakeServer([("sse", events, 0.0)]) as server, client(server) as c:
        with pytest.raises(ServerError, match="overloaded"):
            list(c.stream(PROMPT))
        assert len(server.requests) == 1


def test_a_stream_cut_at_max_tokens_is_a_bad_response():
    """finish_reason 'length' in the stream: BadResponseError, as for a whole reply."""
    events = sse_events('{"Thought": "cut', pieces=2)
    events = [e.replace('"finish_reason": "stop"', '"finish_reason": "length"') for e in events]
    with (
        FakeServer([("sse", events, 0.0)]) as server,
        client(server) as c,
        pytest.raises(BadResponseError, match="max_tokens"),
    ):
        list(c.stream(PROMPT))


def test_401_on_a_stream_is_not_retried():
    """A wrong key fails the stream at once (AuthenticationError), before any delta."""
    with (
        FakeServer([("json", 401, {"error": {"message": "bad key"}}, {})]) as server,
        client(server) as c,
    ):
        with pytest.raises(Exception, match="HTTP 401"):
            c.stream(PROMPT)
        assert len(server.requests) == 1


def test_a_server_without_sse_retries_are_exhausted_honestly():
    """Five 503s on a stream: RetriesExhaustedError with the last ServerError."""
    with FakeServer() as server:
        server.default = ("json", 503, {"error": {"message": "down"}}, {})
        with client(server) as c, pytest.raises(RetriesExhaustedError):
            c.stream(PROMPT)


# -- the incremental reader -----------------------------------------------------------------

CORPUS = [
    ("step", replies.step("A", 2, 1.0)),
    ("step", replies.step("B", 1, 2.5, 30)),
    ("step", replies.step("E")),
    ("step", "Sure! ```json\n" + replies.step("C", 3, 1.0, 45) + "\n``` Hope that helps."),
    ("step", replies.step("A", 2, 1.0)[:-1] + ', "Extra": 1}'),
    ("step", replies.step("A", 2, 1.0) + " trailing {garbage"),
    ("step", replies.step("A", 2, 1.0)[:120]),
    ("step", '{"Thought": "x", "Thought": "y"}'),
    ("step", replies.step("B", 1, 1.0, None)),
    ("initial", replies.initial(4, 2.0)),
    ("initial", replies.initial(13, 2.0)),
]


def _full(phase, text):
    parse = parse_step if phase == "step" else parse_initial
    try:
        return parse(text)
    except DecisionParseError as err:
        return err.problems


def _read(phase, text, cuts):
    reader = ReplyReader(phase)
    pairs = []
    last = 0
    for cut in [*cuts, len(text)]:
        pairs += reader.feed(text[last:cut])
        last = cut
    try:
        result = reader.finish()
    except DecisionParseError as err:
        result = err.problems
    return reader, pairs, result


@pytest.mark.parametrize(("phase", "text"), CORPUS)
def test_reader_agrees_with_the_full_parser_at_every_split_point(phase, text):
    """Fed in two pieces split anywhere, the reader accepts and rejects as the parser, same values;
    the keys it reports at the split are exactly the top-level keys complete in the prefix."""
    want = _full(phase, text)
    _, all_pairs, _ = _read(phase, text, [])
    order = [key for key, _ in all_pairs]
    for cut in range(len(text) + 1):
        prefix = ReplyReader(phase)
        reported = [key for key, _ in prefix.feed(text[:cut])]
        assert reported == order[: len(reported)]  # in order, never a key out of turn
        _, pairs, result = _read(phase, text, [cut])
        assert result == want
        assert [key for key, _ in pairs] == order
        if not isinstance(want, tuple):
            data = json.loads(json.dumps(want.to_json_dict()))
            for key, value in pairs:
                assert data[key] == value


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(CORPUS), st.lists(st.integers(0, 500), max_size=12))
def test_reader_agrees_on_random_chunkings(case, cuts):
    """Any chunking of a reply gives the same outcome as the full parser."""
    phase, text = case
    _, _, result = _read(phase, text, sorted(min(c, len(text)) for c in cuts))
    assert result == _full(phase, text)


def test_action_is_known_before_the_history():
    """The step's decision is whole once Confuse arrives, well before the reply ends."""
    text = replies.step("B", 1, 2.0, 30)
    reader = ReplyReader("step")
    fed = 0
    for char in text:
        reader.feed(char)
        fed += 1
        if reader.action_complete:
            break
    decision = reader.action()
    assert decision.action_option == "B"
    assert decision.degree == 30
    assert fed < len(text) * 0.65
    assert "Updated History" not in reader.values


def test_invalid_action_keys_raise_as_the_parser_does():
    """An unoffered option in the early keys: the same problems as the full parser's."""
    text = replies.step("A", 2, 1.0)
    reader = ReplyReader("step", ReplyRules(3, "BCE"))
    reader.feed(text)
    with pytest.raises(DecisionParseError) as early:
        reader.action()
    with pytest.raises(DecisionParseError) as full:
        parse_step(text, options="BCE")
    assert early.value.problems == full.value.problems


# -- acting before the reply ends -------------------------------------------------------------


class StreamingFake:
    """A StreamingMLLM whose replies arrive character by character, ``delay_s`` apart."""

    def __init__(self, texts, delay_s=0.0, fail_after=None):
        self.texts = list(texts)
        self.delay_s = delay_s
        self.fail_after = fail_after
        self.completes = 0

    def complete(self, prompt, *, response_schema=None):
        self.completes += 1
        return Completion(self.texts.pop(0))

    def stream(self, prompt, *, response_schema=None):
        return _Stream(self.texts.pop(0), self.delay_s, self.fail_after)


class _Stream:
    def __init__(self, text, delay_s, fail_after):
        self.text, self.delay_s, self.fail_after = text, delay_s, fail_after
        self._done = None

    def __iter__(self):
        for i in range(0, len(self.text), 8):
            if self.fail_after is not None and i >= self.fail_after:
                raise MLLMConnectionError("the stream was cut off")
            time.sleep(self.delay_s)
            yield self.text[i : i + 8]
        self._done = Completion(self.text, "fake", Usage(10, 5, 15))

    @property
    def completion(self):
        if self._done is None:
            raise RuntimeError("not finished")
        return self._done

    def close(self):
        pass


class SlowRobot(RecordingRobot):
    """Records when each motion started and ended."""

    def __init__(self, seconds):
        super().__init__()
        self.seconds = seconds
        self.started = []

    def execute(self, command):
        self.started.append(time.perf_counter())
        time.sleep(self.seconds if isinstance(command, Move) else 0.0)
        return super().execute(command)


def _navigator(mllm, robot, **kwargs):
    sensor = FixedSensor([make_view(y, 4.0) for y in (30.0, 0.0, -30.0)])
    return Navigator(mllm, sensor, robot, config=AgentConfig(obstacle_memory_steps=0), **kwargs)


def test_motion_starts_before_the_reply_ends_and_the_history_arrives_after():
    """The robot starts moving on the action keys; the stream finishes meanwhile; the history is kept."""
    script = [replies.initial(1, 1.0), replies.step("B", 1, 1.0, 20), replies.step("E")]
    robot = SlowRobot(0.3)
    nav = _navigator(StreamingFake(script, delay_s=0.004), robot)
    result = nav.run("Walk to the kitchen.")
    step = result.records[1]
    assert step.stream.action_s is not None
    assert step.stream.action_s < step.stream.complete_s
    assert step.stream.first_token_s <= step.stream.action_s
    assert step.command == Move(20.0, 1.0)
    assert step.decision.action_option == "B"
    assert nav.state.history is not None or result.records[-1].done_reason == "stop"
    assert robot.commands[1] == Move(20.0, 1.0)


def test_an_invalid_remainder_keeps_the_motion_and_the_old_history():
    """The reply breaks after its action keys: the motion stands, the history carries over, a note says so."""
    broken = replies.step("A", 2, 1.0)
    broken = (
        broken[: broken.index('"Updated History"')]
        + '"Updated History": {"Trajectory Summary": 5}}'
    )
    script = [replies.initial(1, 1.0), broken, replies.step("E")]
    robot = RecordingRobot()
    nav = _navigator(StreamingFake(script), robot)
    nav.reset("Walk to the kitchen.")
    nav.step()
    history = nav.state.history
    record = nav.step()
    assert record.command == Move(0.0, 1.0)
    assert robot.commands[-1] == Move(0.0, 1.0)
    assert any("remainder is unusable" in note for note in record.notes)
    assert nav.state.history == history
    assert record.decision is None


def test_a_stream_cut_before_the_action_is_a_failed_step_without_motion():
    """The stream dies before the action keys: a failed step, no motion, no retry after the first byte."""
    script = [replies.initial(1, 1.0), replies.step("A", 2, 1.0)]
    mllm = StreamingFake(script, fail_after=16)
    robot = RecordingRobot()
    nav = _navigator(mllm, robot)
    nav.reset("Walk to the kitchen.")
    record = nav.step()
    assert record.failure is not None
    assert "MLLMConnectionError" in record.failure
    assert robot.commands == []


def test_invalid_action_keys_fall_back_to_the_whole_reply_and_reask():
    """Early keys that do not validate: no early motion; the whole reply is parsed and re-asked."""
    bad = replies.step("A", 9, 1.0)  # image 9 of 3
    script = [replies.initial(1, 1.0), bad, replies.step("A", 2, 1.0)]
    mllm = StreamingFake(script)
    robot = RecordingRobot()
    nav = _navigator(mllm, robot)
    nav.reset("Walk to the kitchen.")
    nav.step()
    record = nav.step()
    assert record.stream.action_s is None
    assert len(record.replies) == 2
    assert record.problems
    assert record.command == Move(0.0, 1.0)
    assert mllm.completes == 1  # the re-ask


def test_early_action_can_be_switched_off():
    """Navigator(early_action=False) never streams."""
    script = [replies.initial(1, 1.0), replies.step("E")]
    mllm = StreamingFake(script)
    nav = _navigator(mllm, RecordingRobot(), early_action=False)
    result = nav.run("Walk to the kitchen.")
    assert all(r.stream is None for r in result.records)
    assert mllm.completes == 2


def test_the_motion_overlaps_the_rest_of_the_stream():
    """With a slow robot and a slow stream, the step takes less than motion + whole stream."""
    script = [replies.initial(1, 1.0), replies.step("A", 2, 1.0), replies.step("E")]
    robot = SlowRobot(0.25)
    nav = _navigator(StreamingFake(script, delay_s=0.005), robot)
    nav.reset("Walk to the kitchen.")
    nav.step()
    start = time.perf_counter()
    record = nav.step()
    took = time.perf_counter() - start
    stream_s = record.stream.complete_s
    assert record.stream.action_s < stream_s
    # one after the other it would take the stream plus the 0.25 s motion
    assert took < stream_s + 0.25 - 0.05


# -- a cacheable prompt prefix, a leaner reply -------------------------------------------------


def _text_prefix(prompt):
    """The text before the first image: what a server's prefix cache can reuse."""
    text = ""
    for message in prompt.messages:
        for part in message.parts:
            if not isinstance(part, TextPart):
                return text
            text += part.text
    return text


def test_cache_friendly_order_shares_the_fixed_blocks_across_steps():
    """order='cache_friendly': two steps of an episode share every fixed block before 'Step N.'."""
    import prompt_fixtures as fx
    from fastsmartway import PromptLibrary

    library = PromptLibrary(order="cache_friendly")
    a = library.render_step(fx.step_context(**fx.ABLATIONS["both"]))
    later = fx.step_context(**fx.ABLATIONS["both"])
    import dataclasses

    b = library.render_step(dataclasses.replace(later, step_index=7, previous_thought="Other."))
    pa, pb = _text_prefix(a), _text_prefix(b)
    shared = 0
    while shared < min(len(pa), len(pb)) and pa[shared] == pb[shared]:
        shared += 1
    common = pa[:shared]
    assert "Action options:" in common
    assert "Decide as follows:" in common
    assert "Step 3" not in common  # everything that changes per step comes after the shared part
    assert len(common) > len(pa) * 0.5
    paper = PromptLibrary().render_step(fx.step_context(**fx.ABLATIONS["both"]))
    whole = "".join(m.text for m in paper.messages)
    assert whole.index("Step 3.") < whole.index(
        "Action options:"
    )  # the paper's order stays default
    assert "Action options:" not in _text_prefix(paper)
    assert sorted(m.text for m in paper.messages) != sorted(m.text for m in a.messages)
    assert a.phase == paper.phase == "step"


def test_lean_profile_prompts_parses_and_merges():
    """profile='lean': the prompt asks for changed subgoals only; an empty list parses; the agent
    merges the changes into the carried progress."""
    import dataclasses

    import prompt_fixtures as fx
    from fastsmartway import PromptLibrary
    from fastsmartway.agent import merge_progress
    from fastsmartway.decisions import Subgoal, UpdatedHistory

    lean = PromptLibrary().render_step(
        dataclasses.replace(fx.step_context(**fx.ABLATIONS["both"]), profile="lean")
    )
    text = "".join(m.text for m in lean.messages)
    assert "only the subgoals whose status changed" in text
    reply = json.loads(replies.step("A", 2, 1.0))
    reply["Updated History"]["Instruction Progress"] = []
    with pytest.raises(DecisionParseError, match="at least one subgoal"):
        parse_step(json.dumps(reply))
    assert parse_step(json.dumps(reply), lean=True).updated_history.instruction_progress == ()
    before = UpdatedHistory(
        trajectory_summary="s",
        instruction_progress=(Subgoal(subgoal="Go past the pool", status="In Progress"),
                              Subgoal(subgoal="Stop at the bar", status="Not Started")),
    )  # fmt: skip
    change = UpdatedHistory(
        trajectory_summary="t",
        instruction_progress=(Subgoal(subgoal="go past the pool", status="Completed"),),
    )
    merged = merge_progress(before, change)
    assert [(g.subgoal, g.status) for g in merged.instruction_progress] == [
        ("go past the pool", "Completed"),
        ("Stop at the bar", "Not Started"),
    ]
    assert merged.trajectory_summary == "t"


def test_cached_tokens_reach_the_step_record():
    """prompt_tokens_details.cached_tokens flows from the server into StepRecord.usage."""
    body = completion(replies.initial(1), usage=(2000, 60, 2060))
    body["usage"]["prompt_tokens_details"] = {"cached_tokens": 1024}
    with (
        FakeServer(
            [("json", 200, body, {}), ("json", 200, completion(replies.step("E")), {})]
        ) as server,
        client(server) as c,
    ):
        result = Navigator(c, FixedSensor(), RecordingRobot()).run("Walk to the kitchen.")
    assert result.records[0].usage.cached_tokens == 1024
    assert result.usage.cached_tokens == 1024
