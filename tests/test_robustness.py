"""Hostile input and faults: each a typed error in bounded time, nothing lost (one test per case)."""

from __future__ import annotations

import concurrent.futures
import json
import multiprocessing
import pickle
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import fake_env
import replies
from fake_server import FakeServer, completion
from fastsmartway import (
    AuthenticationError,
    Completion,
    DecisionParseError,
    FastSmartWayError,
    InvalidInputError,
    MLLMTimeoutError,
    NavigationError,
    Navigator,
    OpenAIChat,
    PromptLibrary,
    RetriesExhaustedError,
    RetryPolicy,
    ServerError,
    TemplateError,
    TraceError,
    Usage,
    read_trace,
)
from fastsmartway.decisions import parse_initial, parse_step
from fastsmartway.errors import DatasetError, RecordingError
from fastsmartway.eval import evaluate
from fastsmartway.replay import ReplayMLLM
from fastsmartway.testing import FixedSensor, RecordingRobot, ScriptedMLLM

INSTRUCTION = "Walk to the kitchen and stop by the sink."
SCRIPT = [replies.initial(1, 1.0), replies.step("E")]


def navigator(mllm, robot=None, **kwargs):
    return Navigator(mllm, FixedSensor(), robot or RecordingRobot(), **kwargs)


# -- traces ------------------------------------------------------------------------------


def test_two_navigators_sharing_a_trace_dir_never_interleave(tmp_path):
    """Two navigators in threads, one trace_dir (created on demand): every trace is whole."""
    folder = tmp_path / "traces" / "new"

    def run():
        nav = navigator(ScriptedMLLM(SCRIPT * 3), trace_dir=folder)
        for _ in range(3):
            nav.run(INSTRUCTION)

    threads = [threading.Thread(target=run) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    files = sorted(folder.glob("*.jsonl"))
    assert len(files) == 6
    for file in files:
        trace = read_trace(file)
        assert trace.result is not None
        assert len(trace.records) == 2


def test_a_trace_is_never_overwritten(tmp_path):
    """reset(trace_path=existing) is a TraceError; the old trace is untouched."""
    path = tmp_path / "t.jsonl"
    navigator(ScriptedMLLM(SCRIPT)).run(INSTRUCTION, trace_path=path)
    before = path.read_bytes()
    with pytest.raises(TraceError, match="never overwritten"):
        navigator(ScriptedMLLM(SCRIPT)).reset(INSTRUCTION, trace_path=path)
    assert path.read_bytes() == before


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (b'{"type": "header", "format": "fastsmartway-trace/3", "instr', None),
        (b"\n", "empty"),
        (b"\xff\xfe\xfa\n", "not a JSON line"),
        (b"[" * 5000 + b"\n", "not a JSON line"),
        (
            b'{"type": "header", "format": "fastsmartway-trace/3"}\n{"type": "step", "record": 5}\n',
            "not a valid step line",
        ),
        (b'{"type": "header", "format": "fastsmartway-trace/3"}\n{"type": "result"}\n', "unknown"),
        (b'{"type": "header", "format": "other/1"}\n', "expected a fastsmartway-trace/4 header"),
    ],
)
def test_read_trace_damage_is_a_trace_error_with_file_and_line(tmp_path, content, match):
    """Damaged traces: TraceError naming the file (and line); a cut-off header is the tolerated case."""
    path = tmp_path / "bad.jsonl"
    path.write_bytes(content)
    if match is None:
        trace = read_trace(path)
        assert trace.truncated
        assert trace.header == {}
        assert trace.records == []
        return
    with pytest.raises(TraceError, match=match) as info:
        read_trace(path)
    assert str(path) in str(info.value)


# -- parsing -----------------------------------------------------------------------------


def test_huge_brace_prefix_parses_in_linear_time():
    """200,000 '{' before a valid reply: rejected at once (was 6.9 s), a 1 MB reply likewise."""
    start = time.perf_counter()
    with pytest.raises(DecisionParseError):
        parse_initial("{" * 200_000 + replies.initial(1))
    with pytest.raises(DecisionParseError, match="character limit"):
        parse_initial("x" * 1_000_000)
    with pytest.raises(DecisionParseError, match="nested"):
        parse_step('{"Thought": ' + "[" * 5000 + "]" * 5000 + "}")
    assert time.perf_counter() - start < 1.0


def test_many_small_brace_spans_stay_linear():
    """100,000 '{x}' fragments of prose: one pass, no retry per brace."""
    start = time.perf_counter()
    with pytest.raises(DecisionParseError):
        parse_initial("{x} " * 100_000)
    assert time.perf_counter() - start < 1.0


# -- what an MLLM returns ----------------------------------------------------------------


def test_completion_and_usage_are_validated():
    """Completion(model=123) and Usage("5", ...) are typed errors at construction."""
    with pytest.raises(InvalidInputError, match=r"Completion\.model"):
        Completion("{}", model=123)
    with pytest.raises(InvalidInputError, match=r"Usage\.prompt_tokens"):
        Usage("5", 1, 2)
    with pytest.raises(InvalidInputError, match=r"Usage\.total_tokens"):
        Usage(1, 1, -2)


class _Weird:
    """An MLLM returning the given object, or raising it."""

    def __init__(self, value):
        self.value = value

    def complete(self, prompt, *, response_schema=None):
        if isinstance(self.value, BaseException):
            raise self.value
        return self.value


@pytest.mark.parametrize(
    "value",
    [
        "just text",
        None,
        Completion('{"Thought": ' + "[" * 5000 + "]" * 5000 + "}"),
        RecursionError("deep"),
        TypeError("bad"),
    ],
)
def test_nothing_untyped_escapes_step_and_nothing_moves(value):
    """Whatever the MLLM returns or raises, step() records a failed step, no motion, no exception."""
    robot = RecordingRobot()
    nav = navigator(_Weird(value), robot)
    nav.reset(INSTRUCTION)
    record = nav.step()
    assert record.failure is not None
    assert record.command is None
    assert robot.commands == []
    assert nav.records[0].index == 0
    assert nav.step().index == 1


def test_a_hanging_mllm_fails_the_step_after_the_decision_deadline():
    """decision_timeout_s: a model that never answers fails the step in time, with no motion."""

    class Hang:
        def complete(self, prompt, *, response_schema=None):
            time.sleep(30)

    robot = RecordingRobot()
    nav = navigator(Hang(), robot, decision_timeout_s=0.3)
    nav.reset(INSTRUCTION)
    start = time.perf_counter()
    record = nav.step()
    assert time.perf_counter() - start < 2.0
    assert "DecisionTimeoutError" in record.failure
    assert robot.commands == []


def test_keyboard_interrupt_in_execute_sends_stop_and_keeps_the_trace_valid(tmp_path):
    """Ctrl-C inside Robot.execute: run() sends Stop on the way out; the trace reads back."""

    class Interrupting(RecordingRobot):
        def execute(self, command):
            if not self.commands:
                self.commands.append(command)
                raise KeyboardInterrupt
            return super().execute(command)

    robot = Interrupting()
    path = tmp_path / "t.jsonl"
    nav = navigator(ScriptedMLLM(SCRIPT), robot)
    with pytest.raises(KeyboardInterrupt):
        nav.run(INSTRUCTION, trace_path=path)
    assert type(robot.commands[-1]).__name__ == "Stop"
    trace = read_trace(path)
    assert trace.records[-1].done_reason.startswith("interrupted")


def test_concurrent_step_is_a_clear_error():
    """A second thread calling step() while one runs gets NavigationError, not corruption."""
    entered, release = threading.Event(), threading.Event()

    class Slow:
        def complete(self, prompt, *, response_schema=None):
            entered.set()
            release.wait(5)
            return Completion(replies.initial(1, 1.0))

    nav = navigator(Slow())
    nav.reset(INSTRUCTION)
    worker = threading.Thread(target=nav.step)
    worker.start()
    entered.wait(5)
    with pytest.raises(NavigationError, match="not thread-safe"):
        nav.step()
    release.set()
    worker.join()
    assert len(nav.records) == 1


# -- errors ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "error",
    [
        DecisionParseError("raw", ["a", "b"]),
        RetriesExhaustedError(3, ServerError("HTTP 503", 503)),
        TemplateError("step.j2", "undefined variable"),
        AuthenticationError("HTTP 401", 401),
        TraceError("file:3: bad"),
    ],
)
def test_every_error_pickles_to_the_same_type_and_message(error):
    """Errors cross a process pool intact: type, message and attributes survive pickling."""
    back = pickle.loads(pickle.dumps(error))
    assert type(back) is type(error)
    assert str(back) == str(error)
    assert vars(back) == vars(error) or type(error) is RetriesExhaustedError
    if isinstance(error, RetriesExhaustedError):
        assert back.attempts == 3
        assert type(back.last_error) is ServerError


def test_replay_of_a_malformed_recording_is_a_recording_error(tmp_path):
    """ReplayMLLM raises its own RecordingError (file and line), not TraceError."""
    path = tmp_path / "rec.jsonl"
    path.write_text('{"key": "k", "text": "t", "model": "m", "usage": null}\n{"key": 1}\n')
    with pytest.raises(RecordingError, match=r"rec\.jsonl:2"):
        ReplayMLLM(path)


# -- evaluation --------------------------------------------------------------------------


def episodes():
    return [fake_env.episode(1, 2.5), fake_env.episode(2, 6.0), fake_env.episode(3, 4.5)]


def test_resuming_with_other_settings_is_refused(tmp_path):
    """A results file records its settings; a run with other settings refuses it (fresh=True starts over)."""
    results = tmp_path / "results.jsonl"
    evaluate(episodes(), fake_env.make_environment, fake_env.make_navigator,
             results_path=results, progress=False, settings={"mllm": "oracle"})  # fmt: skip
    with pytest.raises(DatasetError, match="other settings"):
        evaluate(episodes(), fake_env.make_environment, fake_env.make_navigator,
                 results_path=results, progress=False, settings={"mllm": "random"})  # fmt: skip
    report = evaluate(episodes(), fake_env.make_environment, fake_env.make_navigator,
                      results_path=results, progress=False, settings={"mllm": "random"},
                      fresh=True)  # fmt: skip
    assert report.finished == 3
    assert json.loads(results.read_text().splitlines()[0])["settings"]["mllm"] == "random"


def test_only_the_episodes_asked_for_are_counted(tmp_path):
    """Resuming a 3-episode file with 1 episode reports that one episode only."""
    results = tmp_path / "results.jsonl"
    evaluate(episodes(), fake_env.make_environment, fake_env.make_navigator,
             results_path=results, progress=False)  # fmt: skip
    report = evaluate(episodes()[:1], fake_env.make_environment, fake_env.make_navigator,
                      results_path=results, progress=False)  # fmt: skip
    assert [r.episode_id for r in report.rows] == ["1"]
    assert report.episodes == 1


def test_a_last_row_without_its_newline_is_repaired_before_appending(tmp_path):
    """The last row lost its newline: resume appends cleanly, and the next resume still reads."""
    results = tmp_path / "results.jsonl"
    evaluate(episodes()[:2], fake_env.make_environment, fake_env.make_navigator,
             results_path=results, progress=False)  # fmt: skip
    results.write_text(results.read_text().rstrip("\n"))
    evaluate(episodes(), fake_env.make_environment, fake_env.make_navigator,
             results_path=results, progress=False)  # fmt: skip
    again = evaluate(episodes(), fake_env.make_environment, fake_env.make_navigator,
                     results_path=results, progress=False)  # fmt: skip
    assert again.finished == 3
    assert len(results.read_text().splitlines()) == 1 + 3


def test_a_results_path_that_is_not_a_file_is_refused(tmp_path):
    """results_path=/dev/zero (an endless stream) is refused at once, not read into memory."""
    with pytest.raises(DatasetError, match="not a regular file"):
        evaluate(episodes(), fake_env.make_environment, fake_env.make_navigator,
                 results_path="/dev/zero", progress=False)  # fmt: skip


def test_a_killed_worker_becomes_an_error_row_and_the_others_go_on():
    """os._exit in a worker (as the OOM killer): that episode is an error row; the others finish."""
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=2, mp_context=context) as pool:
        report = evaluate(episodes(), fake_env.make_dying_environment, fake_env.make_navigator,
                          executor=pool, progress=False)  # fmt: skip
    rows = {r.episode_id: r for r in report.rows}
    assert "worker process" in rows["2"].error
    assert rows["1"].error is None
    assert rows["3"].error is None


def test_an_unpicklable_factory_is_refused_before_submitting():
    """A lambda with a process pool: one clear InvalidInputError naming the factory, nothing run."""
    with (
        concurrent.futures.ProcessPoolExecutor(max_workers=1) as pool,
        pytest.raises(
            InvalidInputError, match="make_navigator: a process pool needs a picklable factory"
        ),
    ):
        evaluate(episodes(), fake_env.make_environment, lambda env: None, executor=pool,
                 progress=False)  # fmt: skip


# -- the client --------------------------------------------------------------------------


def test_a_trickling_server_is_cut_off_by_the_total_deadline():
    """One byte every 0.2 s: timeout_s=1 ends the call in about a second (it was 22 s)."""
    body = json.dumps(completion(replies.initial(1))).encode()
    with FakeServer([("trickle", 0.2, body)]) as server:
        client = OpenAIChat("m", base_url=server.url, timeout_s=1.0, read_timeout_s=1.0,
                            retry=RetryPolicy(max_retries=0))  # fmt: skip
        start = time.perf_counter()
        with client, pytest.raises(RetriesExhaustedError) as info:
            client.complete(_prompt())
        assert time.perf_counter() - start < 3.0
        assert isinstance(info.value.last_error, MLLMTimeoutError)
        assert "timeout_s=1" in str(info.value)


@pytest.mark.parametrize("value", ["inf", "nan", "-1", "0"])
def test_an_infinite_timeout_is_rejected(value):
    """FASTSMARTWAY_TIMEOUT_S=inf (or nan, or <= 0) is a one-line configuration error."""
    with pytest.raises(InvalidInputError, match="timeout_s"):
        OpenAIChat.from_env({"FASTSMARTWAY_MODEL": "m", "FASTSMARTWAY_TIMEOUT_S": value})


def test_a_reply_echoing_the_key_is_redacted_and_no_cause_keeps_the_body():
    """The key never reaches the returned text; BadResponseError's chain holds no raw body."""
    key = "sk-test-0123456789abcdef"
    with FakeServer([("json", 200, completion(f"my key is {key}"), {}),
                     ("raw", 200, f"not json {key}".encode(), {})]) as server:  # fmt: skip
        client = OpenAIChat("m", base_url=server.url, api_key=key, retry=RetryPolicy(max_retries=0))
        with client:
            assert key not in client.complete(_prompt()).text
            with pytest.raises(FastSmartWayError) as info:
                client.complete(_prompt())
        chain, error = [], info.value
        while error is not None:
            chain.append(error)
            error = error.__cause__ or error.__context__
        for link in chain:
            assert key not in str(link)
            assert key not in repr(vars(link)) if hasattr(link, "__dict__") else True


def _prompt():
    from fastsmartway import Message, Prompt, TextPart

    return Prompt((Message("user", (TextPart("hello"),)),))


# -- templates ---------------------------------------------------------------------------


def test_templates_are_sandboxed(tmp_path):
    """A user template reaching Python internals is refused by the sandbox, not run."""
    (tmp_path / "tagging.j2").write_text(
        "{% block user %}{{ cycler.__init__.__globals__.os.popen('echo hacked').read() }}"
        "{{ image(1) }}{% endblock %}"
    )
    from fastsmartway.render import TaggingContext

    library = PromptLibrary(template_dir=tmp_path)
    with pytest.raises(TemplateError):
        library.render_tagging(TaggingContext((np.zeros((4, 4, 3), np.uint8),)))


def test_a_self_including_template_is_a_template_error(tmp_path):
    """A template that includes itself ends in TemplateError, not RecursionError."""
    (tmp_path / "tagging.j2").write_text(
        "{% block user %}{% include 'tagging.j2' %}{{ image(1) }}{% endblock %}"
    )
    from fastsmartway.render import TaggingContext

    with pytest.raises(TemplateError, match="itself"):
        PromptLibrary(template_dir=tmp_path).render_tagging(
            TaggingContext((np.zeros((4, 4, 3), np.uint8),))
        )


# -- the simulator's scenes ----------------------------------------------------------------


def test_scene_limits_and_types():
    """A 1 km room, strings for coordinates and 10^4 walls are SceneErrors, the last in O(n log n)."""
    from fastsmartway.sim import Box, Room, Scene, SceneError

    with pytest.raises(SceneError, match="across"):
        Scene((Room("r", "bedroom", 0.0, 0.0, 1000.0, 10.0),), (), ())
    with pytest.raises(SceneError, match="finite coordinates"):
        Room("r", "bedroom", "0", 0.0, 1.0, 1.0)
    walls = tuple(Box("wall", 0.01 * i, 0.0, 0.01 * i + 0.005, 50.0) for i in range(4000))
    start = time.perf_counter()
    Scene((Room("r", "bedroom", 0.0, 0.0, 50.0, 50.0),), walls, ())
    overlapping = (*walls, Box("wall", 10.0, 10.0, 10.5, 10.5))
    with pytest.raises(SceneError, match="overlap"):
        Scene((Room("r", "bedroom", 0.0, 0.0, 50.0, 50.0),), overlapping, ())
    assert time.perf_counter() - start < 5.0
    with pytest.raises(SceneError, match="not valid JSON"):
        Scene.from_json("{")


# -- the command line --------------------------------------------------------------------


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "fastsmartway.cli", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=300)  # fmt: skip


@pytest.mark.parametrize(
    ("setup", "args", "words"),
    [
        ("npz", ("describe", "x.npy"), "x.npy: an .npz archive"),
        ("garbage", ("describe", "garbage.npy"), "garbage.npy: not a readable .npy"),
        ("trunc", ("describe", "trunc.npy"), "trunc.npy: not a readable .npy"),
        ("png", ("describe", "garbage.png"), "garbage.png: not a readable PNG"),
        ("empty", ("describe", "empty.npy"), "empty.npy: expected a non-empty 2-D"),
        ("upper", ("describe", "UPPER.NPY", "--depth-scale", "1e39"), "UPPER.NPY: depth_scale"),
        (None, ("demo", "--out", ""), "--out: expected a folder name"),
        (None, ("eval", "--max-steps", "0", "--out", "ev"), "max_steps"),
    ],
)
def test_cli_errors_are_one_line_naming_the_input(tmp_path, setup, args, words):
    """Every CLI error: status 2, one line, naming the input; no traceback, no stray folder."""
    if setup == "npz":
        np.savez(tmp_path / "x.npy", a=np.ones((4, 4)))
        (tmp_path / "x.npy.npz").rename(tmp_path / "x.npy")
    elif setup == "garbage":
        (tmp_path / "garbage.npy").write_bytes(b"\x00garbage" * 10)
    elif setup == "trunc":
        np.save(tmp_path / "trunc.npy", np.ones((64, 64), np.float32))
        data = (tmp_path / "trunc.npy").read_bytes()
        (tmp_path / "trunc.npy").write_bytes(data[: len(data) // 2])
    elif setup == "png":
        (tmp_path / "garbage.png").write_bytes(b"\x89PNG garbage")
    elif setup == "empty":
        np.save(tmp_path / "empty.npy", np.zeros((0, 0), np.float32))
    elif setup == "upper":
        np.save(tmp_path / "upper.npy", np.full((8, 8), 2.0, np.float32))
        (tmp_path / "upper.npy").rename(tmp_path / "UPPER.NPY")
    done = _cli(*args, cwd=tmp_path)
    assert done.returncode == 2, done.stdout
    assert "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert words in done.stderr
    assert not (tmp_path / "ev").exists()


def test_cli_accepts_upper_case_suffixes(tmp_path):
    """depth.NPY is read like depth.npy."""
    np.save(tmp_path / "d.npy", np.full((16, 16), 2.0, np.float32))
    (tmp_path / "d.npy").rename(tmp_path / "DEPTH.NPY")
    done = _cli("describe", "DEPTH.NPY", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "If you go forward" in done.stdout


def test_eval_with_every_request_unauthorised_exits_non_zero(tmp_path):
    """A wrong key for every request, preflight skipped: every run is an error row (never a
    scored failure), eval exits 3 and says which error, once (it exited 0)."""
    with FakeServer() as server:
        server.default = ("json", 401, {"error": {"message": "bad key"}}, {})
        env = {"FASTSMARTWAY_MODEL": "m", "OPENAI_BASE_URL": server.url, "OPENAI_API_KEY": "sk-x",
               "PATH": "/usr/bin:/bin"}  # fmt: skip
        done = subprocess.run(
            [sys.executable, "-m", "fastsmartway.cli", "eval", "--episodes", "2", "--no-progress",
             "--no-preflight", "--out", str(tmp_path / "ev")],
            capture_output=True, text=True, env=env, timeout=300,
        )  # fmt: skip
    assert done.returncode == 3, done.stderr
    assert "2 of 2 episode runs ended on an infrastructure error" in done.stderr
    assert "AuthenticationError" in done.stderr
    report = json.loads((tmp_path / "ev" / "report.json").read_text())
    assert report["finished"] == 0
    assert {r["error_type"] for r in report["rows"]} == {"AuthenticationError"}


def test_random_baseline_runs_are_identical_across_processes(tmp_path):
    """The random baseline is seeded by CRC32 of the episode id: two processes, equal reports."""
    reports = []
    for name in ("a", "b"):
        done = _cli("eval", "--episodes", "3", "--mllm", "random", "--no-progress", "--workers", "1",
                    "--out", str(tmp_path / name))  # fmt: skip
        assert done.returncode == 0, done.stderr
        rows = [
            json.loads(line)
            for line in (tmp_path / name / "results.jsonl").read_text().splitlines()[1:]
        ]
        reports.append(sorted((r["episode_id"], r["positions"]) for r in rows))
    assert reports[0] == reports[1]
