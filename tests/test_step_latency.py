"""Seconds per step (docs/latency.md): streaming from the command line, the tagger beside the
decision, and what a run will cost before it runs."""

from __future__ import annotations

import pytest

from fastsmartway import InvalidInputError, OpenAIChat


def test_streaming_is_chosen_by_flag_or_environment_and_robots_stream_by_default(monkeypatch):
    from fastsmartway.cli import make_parser as _parser
    from fastsmartway.cli.common import openai_kwargs as _openai_kwargs

    monkeypatch.delenv("FASTSMARTWAY_STREAM", raising=False)
    parse = _parser().parse_args
    assert "stream" not in _openai_kwargs(parse(["eval"]))
    assert _openai_kwargs(parse(["eval", "--stream"]))["stream"] is True
    assert _openai_kwargs(parse(["demo", "--no-stream"]))["stream"] is False
    assert _openai_kwargs(parse(["stretch", "Go."]))["stream"] is True  # a robot streams
    assert _openai_kwargs(parse(["stretch", "Go.", "--no-stream"]))["stream"] is False
    env = {"FASTSMARTWAY_MODEL": "m", "OPENAI_BASE_URL": "http://127.0.0.1:9/v1"}
    with OpenAIChat.from_env({**env, "FASTSMARTWAY_STREAM": "on"}) as chat:
        assert chat.streaming
    with OpenAIChat.from_env({**env, "FASTSMARTWAY_STREAM": "0"}) as chat:
        assert not chat.streaming
    with pytest.raises(InvalidInputError, match="FASTSMARTWAY_STREAM: expected 1/true/on"):
        OpenAIChat.from_env({**env, "FASTSMARTWAY_STREAM": "maybe"})
    monkeypatch.setenv("FASTSMARTWAY_STREAM", "0")  # the variable wins over the robot default
    assert "stream" not in _openai_kwargs(parse(["stretch", "Go."]))


def test_a_streamed_eval_records_it_in_its_settings(tmp_path, monkeypatch):
    import json

    from fake_server import FakeServer, navigation_reply
    from fastsmartway import cli

    with FakeServer() as server:
        server.responder = navigation_reply
        monkeypatch.setenv("OPENAI_BASE_URL", server.url)
        monkeypatch.setenv("OPENAI_API_KEY", "k")
        status = cli.main(["eval", "--episodes", "1", "--mllm", "openai", "--model", "m",
                           "--no-stream", "--no-progress", "--out", str(tmp_path)])  # fmt: skip
    assert status in (0, 1)
    header = json.loads((tmp_path / "results.jsonl").read_text().splitlines()[0])
    assert header["settings"]["stream"] is False


class _SlowTagger:
    """Tags each image "thing<call>" after ``delay_s``; ``fail`` raises instead."""

    def __init__(self, delay_s, fail=False):
        self.delay_s, self.fail, self.calls = delay_s, fail, 0

    def tag(self, images):
        import time

        time.sleep(self.delay_s)
        self.calls += 1
        if self.fail:
            raise RuntimeError("the tagger's server is down")
        return [[f"thing{self.calls}"] for _ in images]


class _SlowMLLM:
    """A scripted MLLM that takes ``delay_s`` per reply."""

    def __init__(self, script, delay_s):
        from fastsmartway.testing import ScriptedMLLM

        self.inner, self.delay_s = ScriptedMLLM(script), delay_s

    @property
    def prompts(self):
        return self.inner.prompts

    def complete(self, prompt, *, response_schema=None):
        import time

        time.sleep(self.delay_s)
        return self.inner.complete(prompt, response_schema=response_schema)


def _sensor():
    from fastsmartway.testing import make_view

    views = {12: [make_view(30.0 * i, 6.0) for i in range(12)],
             3: [make_view(y, 6.0) for y in (30.0, 0.0, -30.0)]}  # fmt: skip

    class Sensor:
        def observe(self, yaws):
            return views[len(yaws)]

    return Sensor()


def _script():
    import replies

    return [replies.initial(1, 1.0), replies.step("A", 2, 0.5), replies.step("A", 2, 0.5),
            replies.step("E")]  # fmt: skip


def test_tags_beside_the_decision_overlap_it_and_feed_the_next_step():
    import time

    from fastsmartway import AgentConfig, Navigator
    from fastsmartway.testing import RecordingRobot

    mllm = _SlowMLLM(_script(), 0.3)
    config = AgentConfig(obstacle_memory_steps=0)
    nav = Navigator(mllm, _sensor(), RecordingRobot(), tagger=_SlowTagger(0.3), config=config,
                    tagging="beside")  # fmt: skip
    nav.reset("Go to the door.")
    walls = []
    while not nav.done:
        start = time.perf_counter()
        nav.step()
        walls.append(time.perf_counter() - start)
    _assert_no_workers()  # the episode ended with the stop, not yet closed: its worker ended
    nav.close()
    prompts = ["".join(m.text for m in p) for p in mllm.prompts]
    # step 1 (the first frontal step) sees the panorama's tags as observed objects, not its own
    assert "thing1" in prompts[1]
    assert "thing2" not in prompts[1]
    assert "thing2" in prompts[2]
    assert "thing3" not in prompts[2]
    assert nav.records[1].tags == [["thing2"]] * 3  # recorded with the step that was tagged
    # a decision of 0.3 s beside a tagging of 0.3 s: the step takes about 0.3 s, not 0.6 s
    assert max(walls[:-1]) < 0.55


def test_a_failed_tagging_beside_the_decision_is_recorded_and_the_episode_goes_on():
    from fastsmartway import AgentConfig, Navigator
    from fastsmartway.testing import RecordingRobot, ScriptedMLLM

    config = AgentConfig(obstacle_memory_steps=0)
    nav = Navigator(ScriptedMLLM(_script()), _sensor(), RecordingRobot(),
                    tagger=_SlowTagger(0.0, fail=True), config=config, tagging="beside")  # fmt: skip
    result = nav.run("Go to the door.")
    assert result.stop_called
    assert any("tagging failed" in n and "server is down" in n for n in result.records[0].notes)
    assert all(r.decision is not None for r in result.records)


def test_the_last_steps_tagging_is_waited_for_within_the_join_bound_and_never_overlapped():
    """When the episode ends, its running tagging call is joined at most join_timeout_s; one
    still running then is recorded (its tokens unknown) and keeps the next episode's first
    tagging from starting beside it; once it ends, its thread is gone."""
    import threading
    import time

    import replies
    from fastsmartway import AgentConfig, Navigator
    from fastsmartway.testing import RecordingRobot, ScriptedMLLM

    config = AgentConfig(obstacle_memory_steps=0)
    tagger = _OverlapTagger(0.0)
    script = [replies.initial(1, 1.0), replies.step("E")] * 2
    nav = Navigator(ScriptedMLLM(script), _sensor(), RecordingRobot(), tagger=tagger,
                    config=config, join_timeout_s=0.2, tagging="beside")  # fmt: skip
    nav.reset("Go.")
    nav.step()
    tagger.delay_s = 1.5
    start = time.perf_counter()
    record = nav.step()  # Stop: the episode ends; its views' tags would feed nothing
    assert time.perf_counter() - start < 0.2 + 0.5
    assert any("tagging abandoned" in n for n in record.notes)
    assert any("fastsmartway-tagging" in n and "still running" in n for n in record.notes)
    nav.reset("Go again.")
    first = nav.step()  # the abandoned call still runs: this step's tagging is skipped
    assert any("tagging skipped" in n for n in first.notes)
    assert tagger.max_running == 1
    nav.close()
    time.sleep(1.6)
    assert not [t for t in threading.enumerate() if t.name.startswith("fastsmartway-tagging")]
    assert tagger.max_running == 1


class _OverlapTagger(_SlowTagger):
    """A slow tagger that counts how many of its calls ever ran at once."""

    def __init__(self, delay_s):
        import threading

        super().__init__(delay_s)
        self.running = self.max_running = 0
        self.lock = threading.Lock()

    def tag(self, images):
        with self.lock:
            self.running += 1
            self.max_running = max(self.max_running, self.running)
        try:
            return super().tag(images)
        finally:
            with self.lock:
                self.running -= 1


def test_cacheable_tokens_follow_the_1024_and_128_rule():
    from fastsmartway.eval.estimate import cacheable_tokens

    assert [cacheable_tokens(n) for n in (0, 1023, 1024, 1151, 1152, 2000)] == [
        0, 0, 1024, 1024, 1152, 1920,
    ]  # fmt: skip


def test_the_estimate_counts_every_prompt_and_prices_it():
    """Two procedural episodes walked by the oracle: tokens per step within the prompt's known
    size, the lean profile cheaper per step, caching cheaper than none, the tagger's call added,
    and the per-run figure the per-episode one times episodes and runs."""
    from fastsmartway.eval.costs import PRICES
    from fastsmartway.eval.estimate import estimate_run

    price = PRICES["gpt-4o"]
    paper, lean = estimate_run(price, episodes=10, runs=2, sample_episodes=2,
                               order="cache_friendly", mllm_tagger=True)  # fmt: skip
    assert 1400 < paper.step_input_median < 2000
    assert lean.usd_per_step < paper.usd_per_step
    assert paper.usd_per_step_cached < paper.usd_per_step
    assert paper.cached_per_step >= 0.5 * 1024  # the steps after the first share >= 1024
    assert paper.tagging_per_step > 255  # three images and the tagging text
    assert paper.usd_per_run[1] == pytest.approx(paper.usd_per_episode[1] * 20)
    (untagged,) = estimate_run(price, episodes=10, sample_episodes=2, order="paper",
                               profiles=("paper",))  # fmt: skip
    assert untagged.tagging_per_step == 0
    assert untagged.cached_per_step < paper.cached_per_step  # the paper order shares less


def test_eval_estimate_prints_the_table_and_asks_no_model(capsys, monkeypatch):
    from fastsmartway import cli

    monkeypatch.setenv("OPENAI_BASE_URL", "http://127.0.0.1:9/v1")  # nothing listens there
    assert cli.main(["eval", "--estimate", "--episodes", "100", "--order", "cache_friendly",
                     "--tagger", "mllm", "--model", "gpt-4o"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert "Estimated cost with gpt-4o" in out
    assert "| paper |" in out
    assert "| lean |" in out
    assert cli.main(["eval", "--estimate", "--model", "no-such-model"]) == 2
    assert "no price for 'no-such-model'" in capsys.readouterr().err


def test_eval_estimate_prices_the_episodes_eval_would_run(capsys):
    """Without --episodes, the estimate is of the run `eval` makes without it (20 episodes)."""
    from fastsmartway import cli
    from fastsmartway.cli.evaluate import PROCEDURAL_EPISODES

    assert cli.main(["eval", "--estimate", "--model", "gpt-4o"]) == 0
    assert f"({PROCEDURAL_EPISODES} episodes x 1 run(s);" in capsys.readouterr().out
    assert PROCEDURAL_EPISODES == 20


class _TimedSensor:
    """Frontal and panorama views after ``capture_s``; ``fail_at`` (1-based observe calls)
    raises; records when each observation started."""

    def __init__(self, capture_s, fail_at=()):
        from fastsmartway.testing import make_view

        self.capture_s, self.fail_at, self.started = capture_s, set(fail_at), []
        self.views = {12: [make_view(30.0 * i, 6.0) for i in range(12)],
                      3: [make_view(y, 6.0) for y in (30.0, 0.0, -30.0)]}  # fmt: skip

    def observe(self, yaws):
        import time

        self.started.append(time.perf_counter())
        time.sleep(self.capture_s)
        if len(self.started) in self.fail_at:
            raise RuntimeError("the camera stopped streaming")
        return self.views[len(yaws)]


class _TimedRobot:
    def __init__(self, motion_s):
        from fastsmartway.testing import RecordingRobot

        self.inner, self.motion_s = RecordingRobot(), motion_s

    @property
    def commands(self):
        return self.inner.commands

    def execute(self, command):
        import time

        if command.__class__.__name__ == "Move":
            time.sleep(self.motion_s)
        return self.inner.execute(command)


def _streaming_run(look_ahead, sensor, robot):
    import time

    from fastsmartway import AgentConfig, Navigator
    from test_streaming import StreamingFake

    # ~0.4 s of stream after the action keys (the history), 0.1 s of motion, 0.2 s of capture
    mllm = StreamingFake(_script(), delay_s=0.01)
    config = AgentConfig(obstacle_memory_steps=0)
    nav = Navigator(mllm, sensor, robot, config=config, look_ahead=look_ahead)
    start = time.perf_counter()
    result = nav.run("Go to the door.")
    nav.close()
    return result, time.perf_counter() - start


def test_perception_starts_when_the_early_motion_ends_not_when_the_stream_does():
    ahead, ahead_s = _streaming_run(True, _TimedSensor(0.2), _TimedRobot(0.1))
    plain, plain_s = _streaming_run(False, _TimedSensor(0.2), _TimedRobot(0.1))
    assert ahead.stop_called
    assert plain.stop_called
    looked = [r for r in ahead.records if any("during its stream" in n for n in r.notes)]
    assert [r.index for r in looked] == [1, 2, 3]  # each step after an early-acted motion
    # ... and the decisions are the same either way
    assert [r.command for r in ahead.records] == [r.command for r in plain.records]
    assert ahead_s < plain_s - 0.3  # three captures of 0.2 s hidden behind the streams
    _assert_no_workers()


def _assert_no_workers():
    """No tagging or perception worker outlives the episode (they end once idle)."""
    import threading
    import time

    for _ in range(50):
        alive = [t.name for t in threading.enumerate()
                 if t.name.startswith(("fastsmartway-tagging", "fastsmartway-perception"))]  # fmt: skip
        if not alive:
            return
        time.sleep(0.05)
    raise AssertionError(f"worker threads outlived the episode: {alive}")


def test_a_camera_fault_during_the_look_ahead_ends_the_episode_with_the_robot_stopped():
    from fastsmartway import Stop

    sensor, robot = _TimedSensor(0.0, fail_at=(3,)), _TimedRobot(0.0)  # the first look-ahead
    result, _ = _streaming_run(True, sensor, robot)
    last = result.records[-1]
    assert "camera stopped streaming" in (result.done_reason or "")
    assert last.error_type == "RuntimeError"
    assert isinstance(robot.commands[-1], Stop)
    assert not result.stop_called
    _assert_no_workers()


def test_a_motion_fault_of_the_early_action_starts_no_look_ahead():
    from fastsmartway import Stop
    from fastsmartway.testing import RecordingRobot

    class Failing(_TimedRobot):
        def __init__(self):
            self.inner, self.motion_s = RecordingRobot(fail_at=(1,)), 0.0

    sensor, robot = _TimedSensor(0.0), Failing()
    result, _ = _streaming_run(True, sensor, robot)
    assert len(sensor.started) == 1  # the panorama only: its motion failed, nothing looked ahead
    assert isinstance(robot.commands[-1], Stop)
    assert "robot" in (result.done_reason or "")
