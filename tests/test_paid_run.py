"""A paid evaluation run you can trust, against a scripted loopback server that charges known
token counts: infrastructure failures are error rows (never scored) and are retried on resume,
the spending cap holds with 1, 2 and 4 workers, every row is validated when read back, one
evaluation at a time writes a results file, and usage the server got wrong is unknown, not 0."""

from __future__ import annotations

import json
import threading
from typing import ClassVar

import pytest

import fake_env
import replies
from fake_server import FakeServer, completion
from fastsmartway import AgentConfig, OpenAIChat, read_trace
from fastsmartway.errors import DatasetError
from fastsmartway.eval import evaluate
from fastsmartway.eval.costs import Price
from fastsmartway.eval.results import ResultsFile
from fastsmartway.sim import ProceduralEnvironment, procedural_episodes

PRICE = {"m": Price(1000.0, 1000.0, 0.0)}  # $1 per 1,000 prompt tokens: each step costs $1
STEP_USAGE = (1000, 10, 1010)


class Charging:
    """Answers every decision request validly for its phase (by the structured-output schema
    it asks for) and charges ``STEP_USAGE``; counts what it billed."""

    def __init__(self, usage=STEP_USAGE, cached=None):
        self.usage, self.cached = usage, cached
        self.billed = 0
        self.lock = threading.Lock()

    def __call__(self, body):
        name = body["response_format"]["json_schema"]["name"]
        text = {
            "initial_decision": replies.initial(1, 0.5),
            "step_decision": replies.step("A", 2, 0.5),
            "disambiguation_decision": replies.disambiguation(1),
        }[name]
        reply = completion(text, usage=self.usage, model="m")
        if self.cached is not None:
            reply["usage"]["prompt_tokens_details"] = {"cached_tokens": self.cached}
        with self.lock:
            self.billed += 1
        return ("json", 200, reply, {})


class Factory:
    """A navigator on the built-in simulator asking the server (no retries: tests are fast)."""

    made: ClassVar[list] = []  # every client, closed after each run (the navigator does not own it)

    def __init__(self, url, max_steps=3, **client):
        self.url, self.max_steps, self.client = url, max_steps, client

    def __call__(self, env):
        from fastsmartway import Navigator, RetryPolicy
        from fastsmartway.sim import GroundTruthTagger

        chat = OpenAIChat(
            "m", base_url=self.url, api_key="sk-test-key", retry=RetryPolicy(max_retries=0),
            **self.client,
        )  # fmt: skip
        Factory.made.append(chat)
        world = env.simulator
        config = AgentConfig(max_steps=self.max_steps)
        return Navigator(chat, world, world, tagger=GroundTruthTagger(world), config=config)


def run(url, tmp_path, n=3, **kwargs):
    try:
        return evaluate(
            procedural_episodes(n, 0), ProceduralEnvironment,
            Factory(url, **kwargs.pop("nav", {})), results_path=tmp_path / "results.jsonl",
            progress=False, prices=PRICE, **kwargs,
        )  # fmt: skip
    finally:
        while Factory.made:
            Factory.made.pop().close()


# -- infrastructure failures are not navigation failures ----------------------------------


def test_401_makes_error_rows_then_a_fixed_key_resumes_them(tmp_path):
    """A 401 on every request: every run is an error row naming AuthenticationError, none is
    scored; the rerun (key fixed) resumes and runs them, it does not skip them."""
    with FakeServer() as server:
        server.default = ("json", 401, {"error": {"message": "bad key"}}, {})
        report = run(server.url, tmp_path, workers=1)
        assert (report.finished, report.errors) == (0, 3)
        assert {r.error_type for r in report.rows} == {"AuthenticationError"}
        assert all(r.success is None for r in report.rows)
        assert report.aggregate == {}  # nothing scored
        server.default = None
        server.responder = Charging()
        again = run(server.url, tmp_path, workers=1)
    assert (again.finished, again.errors, again.retried, again.resumed) == (3, 0, 3, 0)


def test_a_refused_port_and_server_errors_are_error_rows(tmp_path):
    """A closed port (connection refused) and a server answering 500: error rows with the
    connection and server error classes."""
    with FakeServer() as server:
        url = server.url
    refused = run(url, tmp_path / "a", workers=1)  # the server is gone: its port refuses
    assert {r.error_type for r in refused.rows} == {"RetriesExhaustedError"}
    assert all("MLLMConnectionError" in r.error for r in refused.rows)
    with FakeServer() as server:
        server.default = ("json", 500, {"error": {"message": "overloaded"}}, {})
        failing = run(server.url, tmp_path / "b", workers=1)
    assert all("ServerError" in r.error for r in failing.rows)
    assert failing.finished == 0


def test_a_slow_server_past_the_deadline_is_an_error_row(tmp_path):
    """A server slower than the request deadline: MLLMTimeoutError, an error row."""
    with FakeServer() as server:
        server.default = ("sleep", 2.0, ("json", 200, completion(replies.initial(1)), {}))
        report = run(server.url, tmp_path, n=1, workers=1, nav={"timeout_s": 0.5})
    (row,) = report.rows
    assert row.error is not None
    assert "MLLMTimeoutError" in row.error


def test_unusable_replies_are_scored_not_errors(tmp_path):
    """Replies the model gave that stay unusable after the re-asks are the agent's doing: the
    run is scored (a failure), not an error row."""
    with FakeServer() as server:
        server.default = ("json", 200, completion("I cannot decide.", usage=STEP_USAGE), {})
        report = run(server.url, tmp_path, n=1, workers=1)
    (row,) = report.rows
    assert row.error is None
    assert row.success == 0.0


# -- usage the server got wrong ------------------------------------------------------------


def test_missing_and_inconsistent_usage_is_unknown_with_a_note(tmp_path):
    """No usage block, or cached > prompt tokens: the step's usage is unknown (noted in its
    record and counted in the report), never 0 tokens and never an error row."""
    with FakeServer() as server:
        server.responder = Charging(usage=None)
        missing = run(server.url, tmp_path / "a", n=1, workers=1, trace_dir=tmp_path / "ta")
        server.responder = Charging(cached=5000)
        wrong = run(server.url, tmp_path / "b", n=1, workers=1, trace_dir=tmp_path / "tb")
    for report, folder in ((missing, "ta"), (wrong, "tb")):
        (row,) = report.rows
        assert row.error is None
        assert row.usage_unknown_steps == row.steps > 0
        assert row.total_tokens == 0
        assert row.cost_usd is None
        assert f"Usage unknown for {row.steps} model call(s)" in report.markdown()
        trace = read_trace(tmp_path / folder / row.trace.split("/")[-1])
        assert all(any("tokens unknown" in n for n in r.notes) for r in trace.records)
    assert "cached of 1000 prompt tokens" in " ".join(read_trace(
        tmp_path / "tb" / wrong.rows[0].trace.split("/")[-1]).records[0].notes)  # fmt: skip


# -- a cap that holds ----------------------------------------------------------------------


@pytest.mark.parametrize("workers", [1, 2, 4])
def test_the_cap_holds_with_any_number_of_workers(tmp_path, workers):
    """Cap $4 at $3 an episode ($1 a step), 8 episodes: the server bills at most the cap plus
    one step per worker (it billed $9 / $12 / $18 with 1 / 2 / 4 workers before the cap held).
    The episodes stopped at a step boundary are "capped" error rows."""
    with FakeServer() as server:
        server.responder = charging = Charging()
        report = run(server.url, tmp_path, n=8, workers=workers, max_cost_usd=4.0)
    assert charging.billed <= 4 + workers
    assert report.stopped is not None
    capped = [r for r in report.rows if r.error_type == "CapReachedError"]
    spent = sum(r.cost_usd or 0.0 for r in report.rows)
    assert spent == pytest.approx(charging.billed)  # every billed step is in the rows
    assert all(r.error is not None for r in capped)


def test_a_resumed_run_honours_the_cap_spent_before(tmp_path):
    """What the results file already spent counts: a rerun under the same cap launches
    nothing more once it is reached."""
    with FakeServer() as server:
        server.responder = charging = Charging()
        run(server.url, tmp_path, n=8, workers=1, max_cost_usd=4.0)
        billed = charging.billed
        again = run(server.url, tmp_path, n=8, workers=1, max_cost_usd=4.0)
    assert charging.billed == billed  # not one more request
    assert again.stopped is not None


# -- results files that cannot lie ---------------------------------------------------------


def rows_file(tmp_path):
    report = evaluate([fake_env.episode(1, 2.5)], fake_env.make_environment,
                      fake_env.make_navigator, results_path=tmp_path / "r.jsonl",
                      progress=False)  # fmt: skip
    return tmp_path / "r.jsonl", report


@pytest.mark.parametrize(
    ("edit", "problem"),
    [
        (lambda row: row.update(success=7.0), "success"),
        (lambda row: row.update(spl=-3.0), "spl"),
        (lambda row: row.pop("episode_id"), "episode_id"),
        (lambda row: row.update(navigation_error="NaN"), "navigation_error"),
        (lambda row: row.update(surprise=1), "surprise"),
    ],
)
def test_an_edited_row_is_a_typed_error_naming_file_and_line(tmp_path, edit, problem):
    """Hand-edited or foreign rows are refused on resume, naming the file, line and field."""
    path, _ = rows_file(tmp_path)
    header, line = path.read_text().splitlines()
    row = json.loads(line)
    edit(row)
    path.write_text(header + "\n" + json.dumps(row) + "\n")
    with pytest.raises(DatasetError, match=rf"r\.jsonl:2: not a valid result row: .*{problem}"):
        rows_file(tmp_path)


def test_a_complete_invalid_last_line_is_an_error_not_deleted(tmp_path):
    """Only a last line the writer never finished (no newline) is dropped; a complete bad one
    is an error and the file is left as it was."""
    path, _ = rows_file(tmp_path)
    path.write_text(path.read_text() + '{"episode_id": "9", "success": 2}\n')
    before = path.read_text()
    with pytest.raises(DatasetError, match=":3:"):
        rows_file(tmp_path)
    assert path.read_text() == before


def test_an_unreachable_goal_is_written_as_infinity_and_resumes(tmp_path):
    """NE = inf (no path to the goal) is written as "Infinity", read back as inf, resumed
    without a crash, and left out of the NE mean (counted as unreachable)."""

    class Unreachable(fake_env.PlaneEnvironment):
        """The goal is reachable from the start only: the agent ends where it is not."""

        def geodesic_distance(self, a, b):
            return 2.5 if tuple(a) == (0.0, 0.0, 0.0) else float("inf")

    path = tmp_path / "r.jsonl"
    kwargs = {"results_path": path, "progress": False}
    first = evaluate([fake_env.episode(1, 2.5)], Unreachable, fake_env.make_navigator, **kwargs)
    assert first.rows[0].navigation_error == float("inf")
    assert '"navigation_error":"Infinity"' in path.read_text()
    again = evaluate([fake_env.episode(1, 2.5)], Unreachable, fake_env.make_navigator, **kwargs)
    assert again.resumed == 1
    assert again.unreachable == 1
    assert "navigation_error" not in again.aggregate  # no finite NE to average
    assert again.aggregate["success"]["mean"] == 0.0
    assert "unreachable (NE = inf)" in again.markdown()


def test_a_second_evaluation_on_the_same_file_is_refused(tmp_path):
    """While one evaluation holds a results file, another is refused with a message (both
    used to run every episode: duplicate rows, double spend)."""
    path = tmp_path / "r.jsonl"
    holder = ResultsFile(path)
    holder.open({"x": 1})
    try:
        with pytest.raises(DatasetError, match=r"another evaluation .*pid"):
            evaluate([fake_env.episode(1, 2.5)], fake_env.make_environment,
                     fake_env.make_navigator, results_path=path, progress=False)  # fmt: skip
    finally:
        holder.close()
    evaluate([fake_env.episode(1, 2.5)], fake_env.make_environment, fake_env.make_navigator,
             results_path=path, progress=False, fresh=True)  # fmt: skip


def test_a_settings_mismatch_names_only_the_fields_that_differ(tmp_path):
    """The message lists the changed settings, old and new, not the whole config cut off."""
    path, _ = rows_file(tmp_path)
    with pytest.raises(DatasetError) as caught:
        evaluate([fake_env.episode(1, 2.5)], fake_env.make_environment, fake_env.make_navigator,
                 results_path=path, progress=False, protocol="opennav")  # fmt: skip
    message = str(caught.value)
    assert "protocol: 'vlnce' then, 'opennav' now" in message
    assert "require_stop: True then, False now" in message  # what the protocol implies
    assert "episodes" not in message
    assert "dtw" not in message


# -- every reply kept, a report to read ----------------------------------------------------


def test_every_run_writes_a_trace_its_row_names(tmp_path):
    """One trace per episode run (raw replies, decisions, motions), named by its row; the
    report has a per-episode table and the settings."""
    with FakeServer() as server:
        server.responder = Charging()
        report = run(server.url, tmp_path, n=2, workers=2, trace_dir=tmp_path / "traces")
    for row in report.rows:
        trace = read_trace(tmp_path / row.trace)
        assert len(trace.records) == row.steps
        assert all(r.replies for r in trace.records)
    text = report.markdown()
    assert "| episode | run | success | NE (m) |" in text
    assert all(f"| {r.episode_id} | 0 |" in text for r in report.rows)
    assert "## Settings" in text


def preflight(model, url):
    with OpenAIChat(model, base_url=url) as chat:
        chat.preflight()


def test_preflight_names_the_url_and_the_problem():
    """One cheap request before the run: a refused key, an unknown model, a closed port."""
    from fastsmartway import AuthenticationError, MLLMConnectionError, RequestRejectedError

    with FakeServer() as server:
        server.models = ("json", 401, {"error": {"message": "bad key"}}, {})
        with pytest.raises(AuthenticationError, match=rf"preflight: .*{server.url}/models"):
            preflight("m", server.url)
        server.models = ("json", 200, {"data": [{"id": "gpt-4o"}, {"id": "other"}]}, {})
        with pytest.raises(RequestRejectedError, match="does not list the model 'm'"):
            preflight("m", server.url)
        preflight("gpt-4o", server.url)  # listed: fine
        assert all(r["method"] == "GET" for r in server.requests)  # nothing generated, billed
        url = server.url
    with pytest.raises(MLLMConnectionError, match=rf"preflight: {url}/models: cannot connect"):
        preflight("m", url)


# -- looking again without a model ---------------------------------------------------------


def cli(*args, cwd=None):
    import subprocess
    import sys

    return subprocess.run(
        [sys.executable, "-m", "fastsmartway.cli", *args], capture_output=True, text=True,
        timeout=600, cwd=cwd,
    )  # fmt: skip


def test_replay_reproduces_the_rows_and_rescore_needs_no_model(tmp_path):
    """`eval --replay DIR` runs every scored episode again from its trace's replies and gets
    the same row, byte for byte but for the measured seconds and the trace's name;
    `eval --rescore DIR` rebuilds the report under another rule from the rows alone."""
    from fastsmartway.eval.offline import comparable, read_results

    out = tmp_path / "ev"
    done = cli("eval", "--episodes", "3", "--mllm", "oracle", "--no-progress", "--out", str(out))
    assert done.returncode == 0, done.stderr
    replay = cli("eval", "--replay", str(out))
    assert replay.returncode == 0, replay.stderr
    assert "3 reproduced their rows exactly" in replay.stdout
    # the comparison is not vacuous: a changed decision changes the row
    _settings, rows = read_results(out)
    edited = rows[0].model_copy(update={"path_length": rows[0].path_length + 0.5})
    assert comparable(edited) != comparable(rows[0])
    rescored = cli("eval", "--rescore", str(out), "--protocol", "opennav")
    assert rescored.returncode == 0, rescored.stderr
    report = json.loads((out / "report-opennav-exact.json").read_text())
    original = json.loads((out / "report.json").read_text())
    assert report["protocol"] == "opennav"
    assert report["require_stop"] is False
    # OSR and NE do not depend on the stop rule: the rescored rows agree with the originals
    for a, b in zip(report["rows"], original["rows"], strict=True):
        assert a["navigation_error"] == pytest.approx(b["navigation_error"], abs=0.01)
        assert a["success"] >= b["success"]  # no stop needed: at least as many successes
