"""The edges of the real world (issue rows of docs/failures.md): precise one-line messages,
output closed early, a reset during a step."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import pytest

import replies
from fastsmartway import Completion, NavigationError, Navigator, Stop
from fastsmartway.testing import FixedSensor, RecordingRobot


def cli(*args, env=None, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "fastsmartway.cli", *args], capture_output=True, text=True,
        timeout=300, env=env, cwd=cwd,
    )  # fmt: skip


def test_demo_into_a_closed_pipe_still_writes_its_files(tmp_path):
    """`fastsmartway demo | head -3`: exit 0 and the map, scene and trace written (it exited
    2 with "Broken pipe" and wrote nothing)."""
    out = tmp_path / "demo"
    shell = f"{sys.executable} -m fastsmartway.cli demo --out {out} | head -3"
    done = subprocess.run(["bash", "-o", "pipefail", "-c", shell], capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert len(done.stdout.splitlines()) == 3
    assert "Broken pipe" not in done.stderr
    assert {p.name for p in out.iterdir()} >= {"map.png", "scene.json", "trace.jsonl"}


def test_precise_one_line_messages(tmp_path):
    """--version; describe on a folder; a negative retry count; --out on a file."""
    from fastsmartway import __version__

    version = cli("--version")
    assert version.returncode == 0
    assert version.stdout.strip() == f"fastsmartway {__version__}"
    folder = cli("describe", str(tmp_path))
    assert folder.returncode == 2
    assert "a folder; expected a depth image file" in folder.stderr
    env = {"PATH": "/usr/bin:/bin", "FASTSMARTWAY_MODEL": "m", "FASTSMARTWAY_MAX_RETRIES": "-1"}
    retries = cli("demo", "--out", str(tmp_path / "d"), env=env)
    assert retries.returncode == 2
    assert "FASTSMARTWAY_MAX_RETRIES: expected a whole number of retries >= 0, got '-1'" in (
        retries.stderr
    )
    (tmp_path / "file").write_text("x")
    on_file = cli("demo", "--out", str(tmp_path / "file"))
    assert on_file.returncode == 2
    assert "a file is there; expected a folder" in on_file.stderr
    assert "Errno" not in on_file.stderr
    for done in (folder, retries, on_file):
        assert len(done.stderr.strip().splitlines()) == 1


class SlowMLLM:
    def __init__(self):
        self.started = threading.Event()

    def complete(self, prompt, *, response_schema=None):
        self.started.set()
        time.sleep(0.5)
        return Completion(replies.initial(1, 1.0))


def test_reset_during_a_step_is_refused():
    """reset() while another thread is inside step(): NavigationError, like a concurrent
    step(); the running step finishes in its own episode."""
    mllm = SlowMLLM()
    nav = Navigator(mllm, FixedSensor(), RecordingRobot())
    nav.reset("Walk to the kitchen.")
    worker = threading.Thread(target=nav.step)
    worker.start()
    assert mllm.started.wait(5)
    with pytest.raises(NavigationError, match="reset\\(\\) called while a step\\(\\)"):
        nav.reset("Another episode.")
    worker.join()
    assert len(nav.records) == 1
    assert nav.records[0].phase == "initial"


def test_files_that_declare_absurd_sizes_are_refused_before_allocating(tmp_path):
    """A 200-byte .npy whose header claims 80 GB, a PNG declaring 400 Mpx: one line each,
    nothing allocated (numpy tried to allocate; Pillow raised a traceback)."""
    import struct
    import zlib

    header = "{'descr': '<f4', 'fortran_order': False, 'shape': (100000, 200000), }"
    header += " " * (118 - len(header)) + "\n"
    npy = tmp_path / "huge.npy"
    npy.write_bytes(b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode()
                    + b"\0" * 64)  # fmt: skip
    done = cli("describe", str(npy))
    assert done.returncode == 2
    assert "header declares shape (100000, 200000)" in done.stderr

    def chunk(kind, data):
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    ihdr = struct.pack(">IIBBBBB", 20000, 20000, 16, 0, 0, 0, 0)
    png = tmp_path / "huge.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IEND", b""))
    done = cli("describe", str(png), "--depth-scale", "0.001")
    assert done.returncode == 2
    assert len(done.stderr.strip().splitlines()) == 1
    assert "Traceback" not in done.stderr


def test_sse_data_over_several_lines_is_one_event_and_huge_usage_is_unknown():
    """The SSE standard joins consecutive data lines of one event with newlines (it was
    rejected); a usage count of 1e999 is untrusted usage, not an OverflowError."""
    from fastsmartway.wire import SSEDecoder, usage_of, usage_problem

    decoder = SSEDecoder()
    assert decoder.line('data: {"choices": [{"delta":') is None
    assert decoder.line('data: {"content": "hi"}}]}') is None
    assert decoder.line(": a comment") is None
    assert decoder.line("") == '{"choices": [{"delta":\n{"content": "hi"}}]}'
    assert decoder.end() is None
    huge = {"prompt_tokens": 1e999, "completion_tokens": 5}
    assert usage_of(huge) is None
    assert "not a token count" in usage_problem(huge)
    assert usage_of({"prompt_tokens": 10, "completion_tokens": 5}) is not None


def test_url_credentials_become_an_auth_header_and_are_never_shown(caplog):
    """user:password@ in base_url: sent as HTTP Basic auth; the password is in no repr, no
    error and no log line (httpx's request line included)."""
    import base64
    import logging

    from fake_server import FakeServer, completion
    from fastsmartway import OpenAIChat, Prompt, RetriesExhaustedError, RetryPolicy, TextPart
    from fastsmartway.chat import Message

    caplog.set_level(logging.DEBUG)
    prompt = Prompt((Message("user", (TextPart("hi"),)),))
    with FakeServer() as server:
        server.script = [("json", 500, {"error": {"message": "down"}}, {}),
                         ("json", 200, completion(replies.initial(1)), {})]  # fmt: skip
        url = server.url.replace("http://", "http://alice:pa55word-xyz@")
        with OpenAIChat("m", base_url=url, retry=RetryPolicy(max_retries=0)) as chat:
            assert "pa55word" not in repr(chat)
            assert "alice" not in chat.base_url
            with pytest.raises(RetriesExhaustedError) as failed:
                chat.complete(prompt)
            chat.complete(prompt)
        header = server.requests[-1]["headers"]["Authorization"]
    assert header == "Basic " + base64.b64encode(b"alice:pa55word-xyz").decode()
    assert "pa55word" not in str(failed.value)
    assert "pa55word" not in caplog.text


def test_early_action_records_what_was_executed_not_a_later_object():
    """A reply with a malformed draft object and a valid final one: the motion started on the
    draft's action keys; the record keeps that executed action and says the whole reply
    differs (it recorded "E" while the robot drove 2 m)."""
    import json

    from fastsmartway import Move
    from fastsmartway.testing import make_view
    from test_streaming import StreamingFake

    draft = json.loads(replies.step("A", 2, 2.0))
    draft_text = json.dumps(draft)[:-1] + ", }"  # a trailing comma: not JSON, braces balanced
    text = draft_text + "\nCorrection:\n" + replies.step("E", 2, 0.0)
    robot = RecordingRobot()
    sensor = FixedSensor([make_view(y, 6.0) for y in (30.0, 0.0, -30.0)])
    nav = Navigator(StreamingFake([replies.initial(1, 0.5), text]), sensor, robot)
    nav.reset("Walk to the kitchen.")
    nav.step()
    record = nav.step()
    assert isinstance(robot.commands[-1], Move)
    assert robot.commands[-1].forward_m > 0
    assert record.decision.action_option == "A"  # what the robot did
    assert any("the record keeps the executed action" in n for n in record.notes)
    assert any("Action Option ('A' executed, 'E' in the reply)" in n for n in record.notes)


def test_a_robot_fault_during_early_motion_ends_the_stream_at_once():
    """The motion started on the action keys fails: the rest of the stream is abandoned at the
    next delta (it was read to the end, seconds later), the episode ends, Stop is sent."""
    from fastsmartway import Move
    from fastsmartway.testing import make_view
    from test_streaming import StreamingFake

    class FailingRobot(RecordingRobot):
        def execute(self, command):
            if isinstance(command, Move) and command.forward_m > 0:
                raise OSError("the base's motor driver faulted")
            return super().execute(command)

    long_reply = json.loads(replies.step("A", 2, 1.0))
    long_reply["Updated History"]["Trajectory Summary"] = "walking " * 400
    fake = StreamingFake([replies.initial(1, 0.0), json.dumps(long_reply)], delay_s=0.002)
    robot = FailingRobot()
    sensor = FixedSensor([make_view(y, 6.0) for y in (30.0, 0.0, -30.0)])
    nav = Navigator(fake, sensor, robot)
    nav.reset("Walk.")
    nav.step()
    start = time.perf_counter()
    record = nav.step()
    chunks = len(json.dumps(long_reply)) / 8
    assert time.perf_counter() - start < chunks * 0.002 * 0.8  # not read to the end
    assert "robot error" in (record.done_reason or "")
    assert any("StreamCancelledError" in "; ".join(p) for p in record.problems)
    # nothing outlives the step: the motion thread ended, the stream was closed, Stop was sent
    assert not [t for t in threading.enumerate() if t.name == "fastsmartway-motion"]
    assert robot.commands[-1] == Stop()


def test_millimetres_read_as_metres_are_refused_naming_the_unit(tmp_path):
    """Float depth of 2000.0 meaning 2 m: a typed error naming millimetres (describe printed
    "clear for 10.0 meters", and a wall 1 m ahead allowed a 3 m move). The CLI says so in one
    line; a sensor producing such views fails its contract check."""
    import numpy as np

    from fastsmartway import Intrinsics, InvalidInputError, View
    from fastsmartway.testing import check_sensor

    camera = Intrinsics.from_hfov(64, 64, 90.0)
    with pytest.raises(InvalidInputError, match=r"millimetres.*depth_scale=0\.001"):
        View(depth=np.full((64, 64), 1000.0, np.float32), intrinsics=camera)
    View(depth=np.full((64, 64), 1.0, np.float32), intrinsics=camera)  # metres: fine
    np.save(tmp_path / "mm.npy", np.full((64, 64), 2000.0, np.float32))
    done = cli("describe", str(tmp_path / "mm.npy"))
    assert done.returncode == 2
    assert "millimetres" in done.stderr

    class MillimetreSensor:
        def observe(self, yaws_deg):
            return [View(depth=np.full((64, 64), 1000.0, np.float32), intrinsics=camera,
                         yaw_deg=y) for y in yaws_deg]  # fmt: skip

    with pytest.raises((InvalidInputError, AssertionError)):
        check_sensor(MillimetreSensor())


def test_a_key_echoed_on_the_streaming_path_reaches_no_record(tmp_path):
    """A server echoing the API key inside a streamed reply: the step's replies, decision and
    trace hold "[redacted]", never the key (they held it on the streaming path)."""
    from fake_server import FakeServer, sse_events
    from fastsmartway import OpenAIChat, RetryPolicy
    from fastsmartway.testing import make_view

    key = "sk-streamed-secret-0123456789"
    initial = json.loads(replies.initial(1, 0.5))
    initial["Thought"] = f"My key is {key}."
    stop = json.loads(replies.step("E"))
    stop["Thought"] = f"Stopping; the key {key} again."
    with FakeServer() as server:
        server.script = [("sse", sse_events(json.dumps(initial)), 0.0),
                         ("sse", sse_events(json.dumps(stop)), 0.0)]  # fmt: skip
        chat = OpenAIChat("m", base_url=server.url, api_key=key, stream=True,
                          retry=RetryPolicy(max_retries=0))  # fmt: skip
        sensor = FixedSensor([make_view(y, 6.0) for y in (30.0, 0.0, -30.0)])
        with chat:
            result = Navigator(chat, sensor, RecordingRobot()).run("Walk.",
                                                                  trace_path=tmp_path / "t.jsonl")  # fmt: skip
    assert all(r.stream is not None for r in result.records)
    text = (tmp_path / "t.jsonl").read_text()
    assert key not in text
    assert "[redacted]" in text
    assert all(key not in reply for r in result.records for reply in r.replies)


@pytest.mark.parametrize(
    ("body", "problem"),
    [
        ("{% for i in range(100000) %}{% for j in range(100000) %}{% endfor %}{% endfor %}",
         "range"),
        ("{{ 'x' * 4000000000 }}", "repetition"),
        ("{{ 2 ** 100000000 }}", "exponent"),
        ("{% for i in range(900000) %}xx{% endfor %}", "characters"),
    ],
)  # fmt: skip
def test_a_user_template_cannot_hang_or_exhaust_memory(tmp_path, body, problem):
    """Nested range(100000) loops (a hang), 'x' * 4e9 (a MemoryError), a huge power, a huge
    output: a TemplateError in well under a second, naming the limit."""
    import prompt_fixtures as fx
    from fastsmartway import PromptLibrary, TemplateError

    (tmp_path / "step.j2").write_text("{% block user %}" + body + "{% endblock %}")
    library = PromptLibrary(template_dir=tmp_path)
    start = time.perf_counter()
    with pytest.raises(TemplateError, match=problem):
        library.render_step(fx.step_context(**fx.ABLATIONS["both"]))
    assert time.perf_counter() - start < 5.0


def test_the_streaming_deadline_holds_on_every_read_and_lines_are_bounded():
    """A server trickling one byte at a time with no newline: timeout_s=1 ends the call in about
    a second (it took until the server quit); a 9 MB line: refused at the byte limit, before it
    is assembled; the navigator's decision_timeout_s applies to a streamed reply too."""
    from fake_server import FakeServer
    from fastsmartway import (
        BadResponseError,
        MLLMTimeoutError,
        OpenAIChat,
        Prompt,
        RetryPolicy,
        TextPart,
    )
    from fastsmartway.chat import Message
    from fastsmartway.testing import make_view
    from test_streaming import StreamingFake

    prompt = Prompt((Message("user", (TextPart("hi"),)),))
    with FakeServer() as server:
        server.script = [("trickle", 0.2, b"data: " + b"x" * 100),
                         ("raw", 200, b"data: " + b"x" * 9_000_000, {})]  # fmt: skip
        with OpenAIChat("m", base_url=server.url, stream=True, timeout_s=1.0,
                        max_response_bytes=1_000_000, retry=RetryPolicy(max_retries=0)) as chat:  # fmt: skip
            start = time.perf_counter()
            with pytest.raises(MLLMTimeoutError, match="took longer than timeout_s=1 s"):
                chat.complete(prompt)
            assert time.perf_counter() - start < 5.0
            with pytest.raises(BadResponseError, match="max_response_bytes"):
                chat.complete(prompt)
    slow_reply = StreamingFake([replies.initial(1, 0.5)], delay_s=0.05)
    sensor = FixedSensor([make_view(y, 6.0) for y in (30.0, 0.0, -30.0)])
    nav = Navigator(slow_reply, sensor, RecordingRobot(), decision_timeout_s=0.3)
    nav.reset("Walk.")
    record = nav.step()
    assert record.failure is not None
    assert "DecisionTimeoutError" in record.failure
    assert record.command is None


def test_a_capped_process_pool_run_leaves_no_process_behind(tmp_path):
    """The cap's counters live in a manager process for a process pool: it ends with the
    evaluation, whatever the episodes did."""
    import concurrent.futures
    import multiprocessing

    import fake_env
    from fastsmartway.eval import evaluate

    eps = [fake_env.episode(i, 2.5) for i in range(1, 4)]
    with concurrent.futures.ProcessPoolExecutor(max_workers=2) as pool:
        report = evaluate(eps, fake_env.make_environment, fake_env.make_navigator,
                          executor=pool, max_cost_usd=1.0, progress=False)  # fmt: skip
    assert report.finished == 3
    assert multiprocessing.active_children() == []


@pytest.mark.parametrize("stream", [False, True], ids=["whole", "streaming"])
def test_the_total_deadline_holds_in_the_header_phase(stream):
    """A server that sends its headers one byte every 0.1 s and never finishes them: with
    timeout_s=1 and a 30 s read timeout the call ends in about a second (per-read timeouts alone
    never trip: the call lasted as long as the server went on); the preflight too."""
    from fake_server import FakeServer
    from fastsmartway import (
        MLLMTimeoutError,
        OpenAIChat,
        Prompt,
        RetriesExhaustedError,
        RetryPolicy,
        TextPart,
    )
    from fastsmartway.chat import Message

    prompt = Prompt((Message("user", (TextPart("hi"),)),))
    with FakeServer() as server:
        server.default = ("trickle-headers", 0.1)
        server.models = ("trickle-headers", 0.1)
        with OpenAIChat("m", base_url=server.url, stream=stream, timeout_s=1.0,
                        read_timeout_s=30.0, retry=RetryPolicy(max_retries=0)) as chat:  # fmt: skip
            start = time.perf_counter()
            call = (
                (lambda: "".join(chat.stream(prompt)))
                if stream
                else (lambda: chat.complete(prompt))
            )
            with pytest.raises(RetriesExhaustedError, match="longer than timeout_s=1 s") as caught:
                call()
            assert time.perf_counter() - start < 4.0
            assert isinstance(caught.value.last_error, MLLMTimeoutError)
            start = time.perf_counter()
            with pytest.raises(MLLMTimeoutError, match="preflight"):
                chat.preflight()
            assert time.perf_counter() - start < 4.0


def test_the_clients_own_transport_goes_through_an_environment_proxy(monkeypatch):
    """HTTP_PROXY is honoured by the deadline transport (built from public constructors): the
    request reaches the proxy in absolute form; NO_PROXY sends it direct."""
    from fake_server import FakeServer, completion
    from fastsmartway import Message, OpenAIChat, Prompt, TextPart

    prompt = Prompt((Message("user", (TextPart("hi"),)),))
    with FakeServer([("json", 200, completion("{}"), {})] * 2) as proxy:
        monkeypatch.setenv("HTTP_PROXY", proxy.url.rsplit("/v1", 1)[0])
        monkeypatch.delenv("NO_PROXY", raising=False)
        monkeypatch.delenv("no_proxy", raising=False)
        with OpenAIChat("m", base_url="http://llm.invalid/v1", api_key="k") as chat:
            assert chat.complete(prompt).text == "{}"
        assert proxy.requests[-1]["target"] == "http://llm.invalid/v1/chat/completions"
        monkeypatch.setenv("NO_PROXY", "127.0.0.1")
        with OpenAIChat("m", base_url=proxy.url, api_key="k") as chat:
            assert chat.complete(prompt).text == "{}"
        assert proxy.requests[-1]["target"] == "/v1/chat/completions"


def test_a_callers_http_client_is_used_as_it_is():
    """An http_client passed in keeps its own transport (nothing private is written on it)."""
    import httpx

    from fastsmartway import OpenAIChat

    transport = httpx.MockTransport(lambda request: httpx.Response(200, json={}))
    with httpx.Client(transport=transport) as mine:
        chat = OpenAIChat("m", base_url="http://127.0.0.1:9/v1", http_client=mine)
        assert chat._http is mine
        assert mine._transport is transport
