"""A paid run and a shared folder you can trust, second round: a cap that holds whatever the
server reports (no usage, abandoned calls, a killed invocation), replays of priced runs, a
readable settings mismatch, file names that cannot leave the output folder, and the motion
profile warning from what the navigators run. Each test is a case that failed before."""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import signal
import subprocess
import sys
import time

import pytest

import fake_env
from fake_server import FakeServer
from fastsmartway import AgentConfig, Navigator
from fastsmartway.errors import DatasetError
from fastsmartway.eval import evaluate
from fastsmartway.eval.results import file_stem
from fastsmartway.sim import ProceduralEnvironment, procedural_episodes
from test_paid_run import PRICE, Charging, Factory, run

# -- row 1: a server that bills but reports no usage ---------------------------------------


@pytest.mark.parametrize("workers", [1, 2, 4])
def test_the_cap_holds_when_the_server_reports_no_usage(tmp_path, workers):
    """$1 a call, no usage block: each unknown call counts at its ceiling, so the server bills
    at most the cap plus one call per worker (it billed all 24 calls, $24, before)."""
    with FakeServer() as server:
        server.responder = charging = Charging(usage=None)
        report = run(server.url, tmp_path, n=8, workers=workers, max_cost_usd=4.0)
    assert charging.billed <= 4 + workers
    assert report.stopped is not None
    assert any(r.error_type == "CapReachedError" for r in report.rows)
    assert sum(r.usage_unknown_steps for r in report.rows) >= charging.billed - workers


def test_a_call_abandoned_at_the_decision_deadline_counts_at_its_ceiling(tmp_path):
    """A server slower than decision_timeout_s: the abandoned call's tokens are unknown; the
    cap counts it at its ceiling, so the next call is refused under a cap below two ceilings."""
    from fastsmartway.scheduling import Scheduling

    slow = Charging()

    def responder(body):
        time.sleep(1.5)
        return slow(body)

    class Impatient(Factory):
        def __call__(self, env):
            navigator = super().__call__(env)
            return Navigator(navigator.mllm, navigator.sensor, navigator.robot,
                             tagger=navigator.tagger, config=navigator.config,
                             scheduling=Scheduling(decision_timeout_s=0.3))  # fmt: skip

    with FakeServer() as server:
        server.responder = responder
        try:
            report = evaluate(procedural_episodes(3, 0), ProceduralEnvironment,
                              Impatient(server.url), progress=False, prices=PRICE, workers=1,
                              max_cost_usd=5.0)  # fmt: skip
        finally:
            while Factory.made:
                Factory.made.pop().close()
    assert slow.billed <= 5 + 1  # $1 each: never more than the cap and one call
    assert sum(r.usage_unknown_steps for r in report.rows) >= 1
    assert report.stopped is not None


# -- row 2: kill -9, then the same command -------------------------------------------------


def _eval_command(url, out, cap, workers=1, steps=3):
    return [
        sys.executable, "-m", "fastsmartway.cli", "eval", "--mllm", "openai", "--model", "m",
        "--base-url", url, "--price-in", "1000", "--price-out", "0", "--max-cost-usd", str(cap),
        "--workers", str(workers), "--episodes", "8", "--max-steps", str(steps), "--no-preflight",
        "--no-progress", "--tagger", "auto", "--out", str(out),
    ]  # fmt: skip


def killed_then_resumed(folder, workers=1, cap=17, kill_after=8, steps=3):
    """Billed calls of ``eval`` killed (kill -9) once the server billed ``kill_after`` calls,
    then run again with the same command: (billed at the kill, billed in all)."""
    out = folder / "ev"
    env = {**os.environ, "OPENAI_API_KEY": "sk-test", "FASTSMARTWAY_MAX_RETRIES": "0"}
    with FakeServer() as server:
        server.responder = charging = Charging()
        child = subprocess.Popen(_eval_command(server.url, out, cap, workers, steps), env=env,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
        deadline = time.monotonic() + 120
        while charging.billed < kill_after and time.monotonic() < deadline:
            time.sleep(0.01)
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
        killed_at = charging.billed
        again = subprocess.run(_eval_command(server.url, out, cap, workers, steps), env=env,
                               capture_output=True, text=True, timeout=300)  # fmt: skip
        assert again.returncode in (0, 1, 3), again.stderr  # 3: every run left was capped
    return killed_at, charging.billed


def test_a_killed_invocations_spend_counts_on_resume(tmp_path):
    """Cap $17, 1 worker, $1 a step, episodes of 20 steps: kill -9 in the middle of the first
    episode (after 10 calls, before any row), then the same command. Across both invocations
    the server bills at most $18 (cap + one step); before, the killed attempt's spend was not
    counted and $27 were billed."""
    killed_at, billed = killed_then_resumed(tmp_path, kill_after=10, steps=20)
    assert killed_at >= 10
    assert billed <= 18, (killed_at, billed)
    assert billed > killed_at  # the resumed run did go on


def test_a_damaged_ledger_is_a_typed_error_naming_it(tmp_path):
    with FakeServer() as server:
        server.responder = Charging()
        run(server.url, tmp_path, n=1, workers=1, max_cost_usd=10.0)
        ledger = tmp_path / "results.jsonl.spend"
        assert ledger.is_file()
        ledger.write_text('{"key": "x", "usd": -5}\n', encoding="utf-8")
        with pytest.raises(DatasetError, match=r"results.jsonl.spend:1: not a spend line"):
            run(server.url, tmp_path, n=2, workers=1, max_cost_usd=10.0)


# -- row 3: replay of a priced run ---------------------------------------------------------


def cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", "fastsmartway.cli", *args], capture_output=True,
                          text=True, timeout=600, env=env)  # fmt: skip


def test_replay_reproduces_a_priced_run_byte_for_byte(tmp_path):
    """`eval --price-in/--price-out` then `eval --replay`: the prices are in the settings, so
    the replayed rows cost the same (every row differed before)."""
    out = tmp_path / "ev"
    env = {**os.environ, "OPENAI_API_KEY": "sk-test", "FASTSMARTWAY_MAX_RETRIES": "0"}
    with FakeServer() as server:
        server.responder = Charging()
        done = cli("eval", "--mllm", "openai", "--model", "m", "--base-url", server.url,
                   "--price-in", "1000", "--price-out", "2", "--episodes", "2", "--max-steps",
                   "3", "--no-preflight", "--no-progress", "--tagger", "auto", "--out",
                   str(out), env=env)  # fmt: skip
    assert done.returncode == 0, done.stderr
    settings = json.loads((out / "results.jsonl").read_text().splitlines()[0])["settings"]
    assert settings["prices"] == {"m": {"input": 1000.0, "cached_input": 1000.0, "output": 2.0}}
    replay = cli("eval", "--replay", str(out))
    assert replay.returncode == 0, replay.stdout + replay.stderr
    assert "2 reproduced their rows exactly" in replay.stdout


# -- row 4: a settings mismatch in one line ------------------------------------------------


def test_a_resume_with_other_settings_names_each_nested_field_once(tmp_path):
    """--max-steps 5 over a file written with 4: one line, `config.max_steps: 4 then, 5 now`
    (the whole configuration was printed twice before)."""
    out = tmp_path / "ev"
    first = cli("eval", "--episodes", "1", "--mllm", "oracle", "--max-steps", "4", "--no-progress",
                "--no-traces", "--out", str(out))  # fmt: skip
    assert first.returncode == 0, first.stderr
    second = cli("eval", "--episodes", "1", "--mllm", "oracle", "--max-steps", "5",
                 "--no-progress", "--no-traces", "--out", str(out))  # fmt: skip
    assert second.returncode == 2
    message = second.stderr.strip()
    assert "config.max_steps: 4 then, 5 now" in message
    assert len(message.splitlines()) == 1
    assert len(message) < 400
    assert "motion_profile" not in message  # unchanged fields are not listed


# -- row 5: file names from episode ids ----------------------------------------------------

HOSTILE_IDS = ["../../escaped", "/tmp/absolute", "a/b", "a_b", ".hidden", "x" * 300, "ok-1"]


def _episodes(ids):
    base = fake_env.episode(1, 2.5)
    return [dataclasses.replace(base, episode_id=i) for i in ids]


def test_episode_ids_become_safe_distinct_file_names_inside_the_output(tmp_path):
    """Ids with separators, `..`, an absolute path, a dot and 300 characters: every trace, map
    and image stays in trace_dir, no two ids share a file, and each row keeps its id beside its
    trace's name (they used to be written two levels above --out/traces)."""
    out = tmp_path / "out"
    traces = out / "traces"
    before = set(tmp_path.rglob("*"))
    report = evaluate(_episodes(HOSTILE_IDS), fake_env.make_environment, fake_env.make_navigator,
                      results_path=out / "results.jsonl", trace_dir=traces,
                      progress=False)  # fmt: skip
    written = set(tmp_path.rglob("*")) - before
    assert written
    assert all(p.resolve().is_relative_to(out.resolve()) for p in written)
    names = [r.trace for r in report.rows]
    assert len(set(names)) == len(HOSTILE_IDS)
    assert all(n.startswith("traces/") and n.count("/") == 1 for n in names)
    assert all(len(n) < 120 for n in names)
    assert {r.episode_id for r in report.rows} == set(HOSTILE_IDS)
    assert report.rows[-1].trace == "traces/ok-1-run0.jsonl"  # a plain id keeps its name
    assert file_stem("a/b", 0) != file_stem("a_b", 0)


def test_nothing_existing_is_overwritten(tmp_path):
    """A file already at the name a run would take (its trace's map) is left alone: the run
    takes the next attempt's name."""
    traces = tmp_path / "traces"
    traces.mkdir()
    planted = traces / "ok-1-run0.map.npz"
    planted.write_bytes(b"not yours")
    report = evaluate(_episodes(["ok-1"]), fake_env.make_environment, fake_env.make_navigator,
                      trace_dir=traces, progress=False)  # fmt: skip
    assert planted.read_bytes() == b"not yours"
    assert report.rows[0].trace == "traces/ok-1-run0-attempt2.jsonl"


def test_a_results_row_naming_a_trace_outside_its_folder_is_refused(tmp_path):
    evaluate(_episodes(["ok-1"]), fake_env.make_environment, fake_env.make_navigator,
             results_path=tmp_path / "results.jsonl", progress=False)  # fmt: skip
    path = tmp_path / "results.jsonl"
    lines = path.read_text().splitlines()
    row = json.loads(lines[1])
    row["trace"] = "../../etc/passwd"
    path.write_text("\n".join([lines[0], json.dumps(row)]) + "\n")
    with pytest.raises(DatasetError, match=r"trace: .*relative path inside"):
        evaluate(_episodes(["ok-1"]), fake_env.make_environment, fake_env.make_navigator,
                 results_path=path, progress=False)  # fmt: skip


# -- row 9: the safe-profile warning from what the navigators run ---------------------------


class _Profiled:
    def __init__(self, profile):
        self.profile = profile

    def __call__(self, env):
        navigator = fake_env.make_navigator(env)
        assert isinstance(navigator, Navigator)
        navigator.config = AgentConfig(motion_profile=self.profile, max_steps=3)
        return navigator


@pytest.mark.parametrize(("profile", "settings", "warned"), [
    ("safe", None, True),  # no settings passed: it used to say nothing
    ("paper", {"config": AgentConfig().to_dict()}, False),  # settings say safe; runs paper
])  # fmt: skip
def test_the_safe_profile_warning_comes_from_the_navigators(caplog, profile, settings, warned):
    with caplog.at_level(logging.WARNING, logger="fastsmartway.eval"):
        report = evaluate([fake_env.episode(1, 2.5)], fake_env.make_environment,
                          _Profiled(profile), progress=False, settings=settings)  # fmt: skip
    said = any("safe motion profile" in r.getMessage() for r in caplog.records)
    assert said is warned
    assert report.rows[0].motion_profile == profile
    assert f"motion profile: {profile}" in report.markdown()


def test_the_ledger_is_written_as_steps_happen(tmp_path):
    """Each call's reservation is on disk before the call, and each step's dollars before the
    next (what a killed run leaves)."""
    seen = []
    with FakeServer() as server:
        charging = Charging()

        def responder(body):
            ledger = tmp_path / "results.jsonl.spend"
            seen.append(ledger.read_text().count("\n") if ledger.exists() else 0)
            return charging(body)

        server.responder = responder
        run(server.url, tmp_path, n=1, workers=1)
    assert seen == [1, 3, 5]  # before each call its reservation, then each step's dollars
