"""The Chat Completions client against a real HTTP server on 127.0.0.1."""

from __future__ import annotations

import base64
import concurrent.futures
import email.utils
import io
import json
import logging
import pickle
import random
import time

import numpy as np
import pytest
from PIL import Image

import replies
from fake_server import FakeServer, completion
from fastsmartway import (
    AuthenticationError,
    BadResponseError,
    DecisionParseError,
    ImagePart,
    InvalidInputError,
    Message,
    MLLMConnectionError,
    MLLMTagger,
    MLLMTimeoutError,
    Navigator,
    OpenAIChat,
    Prompt,
    RateLimitError,
    RequestRejectedError,
    RetriesExhaustedError,
    RetryPolicy,
    ServerError,
    TextPart,
    encode_jpeg,
)
from fastsmartway.decisions import step_schema
from fastsmartway.replay import RecordingMLLM
from fastsmartway.testing import FixedSensor, RecordingRobot, check_mllm

KEY = "sk-test-SECRETKEY-0123456789abcdef"
RGB = np.random.default_rng(0).integers(0, 256, (32, 48, 3), dtype=np.uint8)
PROMPT = Prompt(
    (
        Message("system", (TextPart("You navigate."),)),
        Message(
            "user",
            (
                TextPart("Where now?\n"),
                TextPart("Image 1 (go forward):"),
                ImagePart(RGB, "Image 1 (go forward)"),
            ),
        ),
    )
)


class Sleeps(list):
    """A fake sleep that records the delays requested."""

    def __call__(self, seconds):
        self.append(seconds)


MADE = []


@pytest.fixture(autouse=True)
def _close_clients():
    """Every client a test makes is closed after it (no leaked sockets)."""
    yield
    while MADE:
        MADE.pop().close()


def client(server, sleeps=None, **kwargs):
    kwargs.setdefault(
        "retry", RetryPolicy(max_retries=3, base_delay_s=0.1, max_delay_s=1.0, jitter=0.0)
    )
    made = OpenAIChat(
        "gpt-4o",
        base_url=server.url,
        api_key=KEY,
        sleep=sleeps if sleeps is not None else Sleeps(),
        rng=random.Random(0),
        **kwargs,
    )
    MADE.append(made)
    return made


def test_success_with_structured_output_and_the_exact_body():
    """The body carries model, temperature 0, max_tokens, the messages with a JPEG data URL and the strict schema."""
    schema = step_schema()
    with FakeServer([("json", 200, completion('{"a": 1}', usage=(120, 30, 150)), {})]) as server:
        c = client(server, seed=7, detail="high")
        result = c.complete(PROMPT, response_schema=schema)
    assert result.text == '{"a": 1}'
    assert result.model == "fake-model"
    assert (
        result.usage.prompt_tokens,
        result.usage.completion_tokens,
        result.usage.total_tokens,
    ) == (120, 30, 150)
    assert result.finish_reason == "stop"
    request = server.requests[0]
    assert request["path"] == "/v1/chat/completions"
    assert request["headers"]["Authorization"] == f"Bearer {KEY}"
    body = request["body"]
    assert {k: body[k] for k in ("model", "temperature", "max_tokens", "seed")} == {
        "model": "gpt-4o",
        "temperature": 0.0,
        "max_tokens": 1024,
        "seed": 7,
    }
    assert body["response_format"] == {"type": "json_schema", "json_schema": schema}
    assert body["messages"][0] == {"role": "system", "content": "You navigate."}
    user = body["messages"][1]["content"]
    assert user[0] == {"type": "text", "text": "Where now?\nImage 1 (go forward):"}
    image = user[1]["image_url"]
    assert image["detail"] == "high"
    assert image["url"].startswith("data:image/jpeg;base64,")
    decoded = Image.open(io.BytesIO(base64.b64decode(image["url"].split(",", 1)[1])))
    assert decoded.format == "JPEG"
    assert decoded.size == (48, 32)
    assert c.usage.total_tokens == 150
    assert c.requests == 1


def test_success_without_response_format():
    """response_format='none' sends no response_format; json_object sends JSON mode."""
    with FakeServer(
        [("json", 200, completion("x"), {}), ("json", 200, completion("y"), {})]
    ) as server:
        assert (
            client(server, response_format="none")
            .complete(PROMPT, response_schema=step_schema())
            .text
            == "x"
        )
        assert (
            client(server, response_format="json_object")
            .complete(PROMPT, response_schema=step_schema())
            .text
            == "y"
        )
    assert "response_format" not in server.requests[0]["body"]
    assert server.requests[1]["body"]["response_format"] == {"type": "json_object"}


def test_429_honours_retry_after_seconds_and_dates():
    """Retry-After in seconds is waited exactly (capped); as an HTTP date it is converted."""
    future = email.utils.formatdate(time.time() + 30, usegmt=True)
    script = [
        ("json", 429, {"error": {"message": "slow down"}}, {"Retry-After": "7"}),
        ("json", 429, {"error": {"message": "slow down"}}, {"Retry-After": future}),
        ("json", 429, {"error": {"message": "slow down"}}, {"Retry-After": "1000"}),
        ("json", 200, completion("ok"), {}),
    ]
    sleeps = Sleeps()
    with FakeServer(script) as server:
        assert client(server, sleeps).complete(PROMPT).text == "ok"
    assert len(server.requests) == 4
    assert sleeps[0] == 7.0
    assert 25.0 < sleeps[1] <= 31.0
    assert sleeps[2] == 60.0  # capped at max_retry_after_s


def test_500_then_success():
    """A 500 is retried after the first backoff; the second attempt's answer is returned."""
    sleeps = Sleeps()
    with FakeServer(
        [("json", 500, {"error": {"message": "boom"}}, {}), ("json", 200, completion("ok"), {})]
    ) as server:
        assert client(server, sleeps).complete(PROMPT).text == "ok"
    assert len(server.requests) == 2
    assert sleeps == [0.1]


def test_503_until_exhaustion():
    """503 on every attempt: 1 + max_retries requests, exponential delays, then RetriesExhaustedError."""
    sleeps = Sleeps()
    with FakeServer() as server:
        server.default = ("json", 503, {"error": {"message": "overloaded"}}, {})
        with pytest.raises(RetriesExhaustedError) as caught:
            client(server, sleeps).complete(PROMPT)
    assert len(server.requests) == 4
    assert caught.value.attempts == 4
    assert isinstance(caught.value.last_error, ServerError)
    assert caught.value.last_error.status == 503
    assert caught.value.__cause__ is caught.value.last_error
    assert sleeps == [0.1, 0.2, 0.4]
    assert "overloaded" in str(caught.value)


def test_backoff_is_capped_and_jittered():
    """Delays double up to max_delay_s; jitter draws them within [(1 - j) d, d]."""
    policy = RetryPolicy(max_retries=8, base_delay_s=1.0, max_delay_s=5.0, jitter=0.5)
    rng = random.Random(1)
    delays = [policy.backoff(k, rng) for k in range(1, 8)]
    caps = [1, 2, 4, 5, 5, 5, 5]
    assert all(cap * 0.5 <= d <= cap for d, cap in zip(delays, caps, strict=True))
    assert len(set(delays)) == len(delays)


def test_read_timeout_is_retried():
    """A response slower than read_timeout_s raises a timeout, which is retried."""
    sleeps = Sleeps()
    script = [
        ("sleep", 1.0, ("json", 200, completion("late"), {})),
        ("json", 200, completion("ok"), {}),
    ]
    with FakeServer(script) as server:
        result = client(server, sleeps, read_timeout_s=0.25).complete(PROMPT)
    assert result.text == "ok"
    assert len(server.requests) == 2
    assert sleeps == [0.1]


def test_read_timeout_until_exhaustion_names_the_timeout():
    """Timeouts on every attempt end in RetriesExhaustedError whose last error is MLLMTimeoutError."""
    with FakeServer() as server:
        server.default = ("sleep", 0.6, ("json", 200, completion("late"), {}))
        with pytest.raises(RetriesExhaustedError) as caught:
            client(
                server, read_timeout_s=0.2, retry=RetryPolicy(max_retries=1, base_delay_s=0.0)
            ).complete(PROMPT)
    assert isinstance(caught.value.last_error, MLLMTimeoutError)
    assert caught.value.attempts == 2


def test_connection_reset_mid_response_is_retried():
    """A connection reset in the middle of the body is a connection error, retried."""
    sleeps = Sleeps()
    with FakeServer([("reset",), ("json", 200, completion("ok"), {})]) as server:
        assert client(server, sleeps).complete(PROMPT).text == "ok"
    assert len(server.requests) == 2
    with FakeServer() as server:
        server.default = ("reset",)
        with pytest.raises(RetriesExhaustedError) as caught:
            client(server, retry=RetryPolicy(max_retries=1, base_delay_s=0.0)).complete(PROMPT)
    assert isinstance(caught.value.last_error, MLLMConnectionError)


def test_connection_refused_is_a_connection_error():
    """Nothing listening: a connection error on every attempt."""
    with FakeServer() as server:
        url = server.url
    c = OpenAIChat(
        "m", base_url=url, retry=RetryPolicy(max_retries=1, base_delay_s=0.0), sleep=Sleeps()
    )
    MADE.append(c)
    with pytest.raises(RetriesExhaustedError) as caught:
        c.complete(PROMPT)
    assert isinstance(caught.value.last_error, MLLMConnectionError)


@pytest.mark.parametrize(
    ("action", "words"),
    [
        (("raw", 200, b'{"choices": [{"message": {"content": "hi"', {}), "not JSON"),
        (("json", 200, completion("cut", finish_reason="length"), {}), "finish_reason 'length'"),
        (("json", 200, completion(None), {}), "no text content"),
        (("json", 200, completion("   "), {}), "no text content"),
        (("json", 200, completion(None, refusal="I can't help with that."), {}), "refused"),
        (("json", 200, {"choices": []}, {}), "no choices"),
        (("json", 200, {"object": "error"}, {}), "no choices"),
    ],
)
def test_unusable_bodies_are_bad_response_errors_without_retry(action, words):
    """Truncated JSON, a cut-off reply, null or empty content, a refusal, no choices: one attempt, a typed error."""
    with FakeServer([action]) as server, pytest.raises(BadResponseError, match=words):
        client(server).complete(PROMPT)
    assert len(server.requests) == 1


@pytest.mark.parametrize(
    ("status", "error"),
    [
        (401, AuthenticationError),
        (403, AuthenticationError),
        (400, RequestRejectedError),
        (404, RequestRejectedError),
        (422, RequestRejectedError),
    ],
)
def test_client_errors_raise_at_once_with_the_servers_message(status, error):
    """401/403/400/404/422 are never retried and carry the server's message."""
    sleeps = Sleeps()
    body = {"error": {"message": f"Incorrect API key provided: {KEY[:10]}...{KEY[-4:]} / {KEY}"}}
    with FakeServer([("json", status, body, {})]) as server, pytest.raises(error) as caught:
        client(server, sleeps).complete(PROMPT)
    assert len(server.requests) == 1
    assert sleeps == []
    assert caught.value.status == status
    assert f"HTTP {status}" in str(caught.value)
    assert "Incorrect API key provided" in str(caught.value)
    assert KEY not in str(caught.value)


def test_408_and_409_are_retried():
    """408 and 409 count as transient."""
    script = [("json", 408, {}, {}), ("json", 409, {}, {}), ("json", 200, completion("ok"), {})]
    with FakeServer(script) as server:
        assert client(server).complete(PROMPT).text == "ok"
    assert len(server.requests) == 3


def test_rate_limit_exhaustion_keeps_the_rate_limit_error():
    """Retries exhausted on 429: the last error is a RateLimitError."""
    with FakeServer() as server:
        server.default = ("json", 429, {"error": {"message": "quota"}}, {"Retry-After": "0"})
        with pytest.raises(RetriesExhaustedError) as caught:
            client(server).complete(PROMPT)
    assert isinstance(caught.value.last_error, RateLimitError)


def test_threads_share_one_client():
    """Eight threads sharing one client all get their answers; usage adds up."""
    with FakeServer() as server:
        server.default = ("json", 200, completion("ok", usage=(1, 2, 3)), {})
        c = client(server)
        with concurrent.futures.ThreadPoolExecutor(8) as pool:
            results = list(pool.map(lambda _: c.complete(PROMPT).text, range(32)))
    assert results == ["ok"] * 32
    assert len(server.requests) == 32
    assert c.usage.total_tokens == 96
    assert c.requests == 32


def test_azure_mode_uses_deployment_path_api_version_and_api_key_header():
    """Azure: /openai/deployments/{deployment}/chat/completions?api-version=..., an api-key header, no model."""
    with FakeServer([("json", 200, completion("ok"), {})]) as server:
        base = server.url.removesuffix("/v1")
        with OpenAIChat(
            "my-gpt4o", base_url=base, api_key=KEY, azure=True, api_version="2024-10-21"
        ) as c:
            c.complete(PROMPT)
    request = server.requests[0]
    assert request["path"] == "/openai/deployments/my-gpt4o/chat/completions"
    assert request["query"] == {"api-version": ["2024-10-21"]}
    assert request["headers"]["api-key"] == KEY
    assert "Authorization" not in request["headers"]
    assert "model" not in request["body"]


def test_from_env_reads_the_documented_variables():
    """from_env: OpenAI-style and Azure-style variables, overrides, and a clear error without a model."""
    c = OpenAIChat.from_env(
        {
            "FASTSMARTWAY_MODEL": "qwen",
            "OPENAI_BASE_URL": "http://localhost:8000/v1",
            "OPENAI_API_KEY": KEY,
            "FASTSMARTWAY_IMAGE_DETAIL": "auto",
            "FASTSMARTWAY_MAX_RETRIES": "2",
            "FASTSMARTWAY_RESPONSE_FORMAT": "json_object",
        }
    )
    assert (c.model, c.base_url, c.detail, c.retry.max_retries, c.response_format) == (
        "qwen",
        "http://localhost:8000/v1",
        "auto",
        2,
        "json_object",
    )
    azure = OpenAIChat.from_env(
        {
            "FASTSMARTWAY_MODEL": "dep",
            "AZURE_OPENAI_ENDPOINT": "https://r.openai.azure.com",
            "AZURE_OPENAI_API_KEY": KEY,
        }
    )
    assert azure.azure
    assert azure.url == "https://r.openai.azure.com/openai/deployments/dep/chat/completions"
    other = OpenAIChat.from_env({"FASTSMARTWAY_MODEL": "a"}, model="b")
    MADE.extend([c, azure, other])
    assert other.model == "b"
    with pytest.raises(InvalidInputError, match="FASTSMARTWAY_MODEL"):
        OpenAIChat.from_env({})
    with pytest.raises(InvalidInputError, match="FASTSMARTWAY_MAX_TOKENS"):
        OpenAIChat.from_env({"FASTSMARTWAY_MODEL": "a", "FASTSMARTWAY_MAX_TOKENS": "lots"})


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"detail": "medium"}, "detail"),
        ({"response_format": "xml"}, "response_format"),
        ({"max_tokens": 0}, "max_tokens"),
        ({"base_url": "localhost:8000"}, "base_url"),
        ({"jpeg_quality": 100}, "jpeg_quality"),
        ({"read_timeout_s": 0}, "read_timeout_s"),
    ],
)
def test_bad_settings_are_rejected(kwargs, word):
    """Each bad setting raises InvalidInputError naming it."""
    with pytest.raises(InvalidInputError, match=word):
        MADE.append(OpenAIChat("m", **kwargs))


def test_images_encode_to_jpeg_and_jpeg_passes_through():
    """Arrays become JPEG (downscaled when asked); JPEG bytes are untouched; anything else is an error."""
    jpeg = encode_jpeg(RGB, quality=90)
    assert jpeg[:2] == b"\xff\xd8"
    assert encode_jpeg(jpeg, quality=10, max_side_px=4) is jpeg or encode_jpeg(jpeg) == jpeg
    small = Image.open(io.BytesIO(encode_jpeg(RGB, max_side_px=24)))
    assert small.size == (24, 16)
    for bad in (RGB.astype(np.float32), RGB[..., 0], "image.png", b"\x89PNG"):
        with pytest.raises(InvalidInputError, match="image"):
            encode_jpeg(bad)


def test_the_key_never_leaks(tmp_path, caplog):
    """Search every produced string — repr, errors, logs, traces, recordings — for the key."""
    caplog.set_level(logging.DEBUG)
    produced = []
    with FakeServer() as server:
        server.default = ("json", 200, completion(replies.step("E")), {})
        server.script = [
            ("json", 401, {"error": {"message": f"bad key {KEY}"}}, {}),
            ("json", 500, {"error": {"message": f"echo Bearer {KEY}"}}, {}),
            ("json", 500, {"error": {"message": f"echo {KEY}"}}, {}),
            ("json", 200, completion(replies.initial(1)), {}),
        ]
        c = client(server, retry=RetryPolicy(max_retries=1, base_delay_s=0.0))
        produced += [repr(c), str(c), repr(c.__dict__)]
        for _ in range(2):
            try:
                c.complete(PROMPT)
            except Exception as err:  # collect every message
                produced += [
                    str(err),
                    repr(err),
                    str(err.__cause__),
                    repr(getattr(err, "last_error", None)),
                ]
        recording = tmp_path / "calls.jsonl"
        trace = tmp_path / "trace.jsonl"
        nav = Navigator(RecordingMLLM(c, recording), FixedSensor(), RecordingRobot())
        nav.run("Walk to the kitchen.", trace_path=trace)
        produced += [recording.read_text(), trace.read_text(), repr(nav.mllm)]
    produced += [record.getMessage() for record in caplog.records] + [caplog.text]
    assert all(KEY not in text for text in produced)
    assert any("[redacted]" in text for text in produced)
    with pytest.raises(TypeError, match="cannot be pickled"):
        pickle.dumps(c._key)


def test_usage_flows_into_step_records():
    """Token usage the server reports reaches the navigator's StepRecord and EpisodeResult."""
    with FakeServer(
        [
            ("json", 200, completion(replies.initial(1), usage=(900, 60, 960)), {}),
            ("json", 200, completion(replies.step("E"), usage=(700, 40, 740)), {}),
        ]
    ) as server:
        result = Navigator(client(server), FixedSensor(), RecordingRobot()).run(
            "Walk to the kitchen."
        )
    assert [r.usage.total_tokens for r in result.records] == [960, 740]
    assert result.usage.prompt_tokens == 1600
    assert result.records[0].model == "fake-model"


def test_client_passes_the_mllm_contract():
    """OpenAIChat against the fake server satisfies check_mllm."""
    with FakeServer() as server:
        server.default = ("json", 200, completion("{}"), {})
        check_mllm(client(server))


def test_mllm_tagger_one_request_strict_parse():
    """The tagger asks once for all images and returns normalised, deduplicated, bounded names."""
    reply = json.dumps(
        {
            "Image 1": ["Door", "door", "  Sofa  ", "rug"],
            "Image 2": [],
            "Image 3": ["Kitchen   Counter"],
        }
    )
    with FakeServer([("json", 200, completion(reply), {})]) as server:
        tagger = MLLMTagger(client(server), max_tags=2)
        tags = tagger.tag([RGB, RGB, RGB])
    assert tags == [["door", "sofa"], [], ["kitchen counter"]]
    assert len(server.requests) == 1
    body = server.requests[0]["body"]
    assert sum(1 for part in body["messages"][1]["content"] if part["type"] == "image_url") == 3
    assert body["response_format"]["json_schema"]["schema"]["required"] == [
        "Image 1",
        "Image 2",
        "Image 3",
    ]


@pytest.mark.parametrize(
    ("reply", "word"),
    [
        ('{"Image 1": ["door"]}', "Image 2: missing"),
        ('{"Image 1": [], "Image 2": [], "Image 3": []}', "Image 3: unknown key"),
        ('{"Image 1": "door", "Image 2": []}', "Image 1: expected a list"),
        ('{"Image 1": [3], "Image 2": []}', "Image 1: expected a list"),
        ('{"Image 1": ["' + "x" * 60 + '"], "Image 2": []}', "not a short object name"),
        ("no json", "no JSON object"),
    ],
)
def test_mllm_tagger_rejects_malformed_replies(reply, word):
    """Malformed tagging replies raise DecisionParseError naming the problem."""
    with (
        FakeServer([("json", 200, completion(reply), {})]) as server,
        pytest.raises(DecisionParseError) as caught,
    ):
        MLLMTagger(client(server)).tag([RGB, RGB])
    assert any(word in p for p in caught.value.problems), caught.value.problems
