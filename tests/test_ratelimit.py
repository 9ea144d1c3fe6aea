"""One rate limiter for every worker of an evaluation: Retry-After and the x-ratelimit headers
pause every worker, a tpm/rpm budget paces them, and the budget is shared across threads,
processes and a Dask cluster's workers (its own Lock and Variable)."""

from __future__ import annotations

import concurrent.futures

import pytest

from fake_server import FakeServer, TokenLimited
from fastsmartway import InvalidInputError
from fastsmartway.coordination import LocalState, ManagerState, state_for
from fastsmartway.eval import evaluate
from fastsmartway.ratelimit import RateLimiter, reset_seconds
from fastsmartway.sim import ProceduralEnvironment, procedural_episodes
from test_paid_run import PRICE, Charging, Factory

TPM = 240_000


class Clock:
    """Fake wall time that the limiter's sleep advances."""

    def __init__(self):
        self.now = 1000.0
        self.slept = []

    def __call__(self):
        return self.now

    def sleep(self, seconds):
        self.slept.append(seconds)
        self.now += seconds


def limiter(**kwargs):
    clock = Clock()
    return RateLimiter(clock=clock, sleep=clock.sleep, **kwargs), clock


@pytest.mark.parametrize(("text", "seconds"), [
    ("1s", 1.0), ("6m0s", 360.0), ("120ms", 0.12), ("1h2m3.5s", 3723.5), ("2", 2.0),
    ("0.5", 0.5), ("soon", None), ("-1", None), ("1s junk", None), (None, None),
])  # fmt: skip
def test_reset_headers_are_read_as_openai_writes_them(text, seconds):
    assert reset_seconds(text) == (pytest.approx(seconds) if seconds is not None else None)


def test_a_tokens_per_minute_budget_paces_requests():
    """3,600 tokens a minute (60 a second, a bucket of 10 seconds' worth: 600): two requests of
    300 go at once, the third waits 5 s of refill; a reply that used less than its estimate
    gives the rest back; one over the bucket waits for a full bucket."""
    rate, _clock = limiter(tpm=3600)
    assert rate.acquire(300) == 0.0
    assert rate.acquire(300) == 0.0
    assert rate.acquire(300) == pytest.approx(5.0)
    rate.settle(300, 100)  # 200 back
    assert rate.acquire(200) == 0.0
    assert rate.acquire(5000) == pytest.approx(10.0)  # over the bucket: waits for a full one


def test_a_requests_per_minute_budget_paces_requests():
    rate, _clock = limiter(rpm=12)  # a bucket of 2 requests, one more every 5 s
    assert rate.acquire(1) == rate.acquire(1) == 0.0
    assert rate.acquire(1) == pytest.approx(5.0)


def test_retry_after_pauses_every_client_not_only_the_one_that_got_it():
    rate, _clock = limiter()
    rate.observe(429, {"retry-after": "5"})
    assert rate.acquire(10) == pytest.approx(5.0)  # any caller waits, not only the 429's
    assert rate.acquire(10) == 0.0
    rate.observe(429, {"x-ratelimit-reset-tokens": "2.5s"})  # no Retry-After: the reset
    assert rate.acquire(10) == pytest.approx(2.5)
    rate.observe(429, {"retry-after": "99999"})  # a wrong header cannot stall the run
    assert rate.acquire(10) == pytest.approx(120.0)


def test_spent_budgets_in_the_headers_pause_until_they_refill():
    rate, _clock = limiter()
    rate.observe(200, {"x-ratelimit-remaining-requests": "0", "x-ratelimit-reset-requests": "2s"})
    assert rate.acquire(10) == pytest.approx(2.0)
    # the server's limit a minute and what remains: a bucket learned from the headers
    rate.observe(200, {"x-ratelimit-limit-tokens": "6000", "x-ratelimit-remaining-tokens": "50"})
    assert rate.acquire(100) == pytest.approx(0.5)  # 50 missing at 100 a second
    assert rate.acquire(1000) == pytest.approx(10.0)  # over the bucket (1,000): a full one


def test_bad_budgets_are_refused():
    with pytest.raises(InvalidInputError, match="tpm"):
        RateLimiter(tpm=0)
    with pytest.raises(InvalidInputError, match="rpm"):
        RateLimiter(rpm=-3)


class Retrying(Factory):
    """The tests' navigator factory with ``retries`` retries (honouring Retry-After)."""

    def __init__(self, url, retries):
        super().__init__(url)
        self.retries = retries

    def __call__(self, env):
        from fastsmartway import AgentConfig, Navigator, OpenAIChat, RetryPolicy
        from fastsmartway.sim import GroundTruthTagger

        chat = OpenAIChat("m", base_url=self.url, api_key="sk-test-key",
                          retry=RetryPolicy(max_retries=self.retries))  # fmt: skip
        Factory.made.append(chat)
        world = env.simulator
        return Navigator(chat, world, world, tagger=GroundTruthTagger(world),
                         config=AgentConfig(max_steps=self.max_steps))  # fmt: skip


def _limited_run(executor=None, workers=8, retries=0, **kwargs):
    limited = TokenLimited(Charging(usage=(1990, 10, 2000)), tpm=TPM, cost=2000, burst=TPM / 6)
    with FakeServer() as server:
        server.responder = limited
        try:
            report = evaluate(procedural_episodes(12, 0), ProceduralEnvironment,
                              Retrying(server.url, retries), executor=executor,
                              workers=workers, progress=False, prices=PRICE, **kwargs)  # fmt: skip
        finally:
            while Factory.made:
                Factory.made.pop().close()
    return report, limited


def test_eight_workers_under_a_tpm_limit_get_no_429_and_no_error_row():
    """A server refusing beyond 240,000 tokens a minute (40,000 at once), clients with no
    retries at all: with the shared limiter every one of the 36 requests is served first time."""
    report, limited = _limited_run(tpm=TPM)
    assert limited.refused == 0
    assert all(r.error is None for r in report.rows)
    assert limited.served == 36


def test_the_headers_alone_keep_eight_workers_within_the_limit():
    """No --tpm: the server's x-ratelimit headers teach the limiter its budget after the first
    reply; a few requests race the first reply, none after it is known."""
    report, limited = _limited_run(retries=2)
    assert all(r.error is None for r in report.rows)
    assert limited.served == 36
    assert limited.refused <= 8  # at most the requests sent before the first reply came


def test_the_limiter_is_shared_by_a_process_pool():
    with concurrent.futures.ProcessPoolExecutor(2) as pool:
        report, limited = _limited_run(executor=pool, workers=2, tpm=TPM)
    assert limited.refused == 0
    assert all(r.error is None for r in report.rows)


def test_the_shared_state_follows_the_executor():
    with concurrent.futures.ThreadPoolExecutor(1) as threads:
        assert isinstance(state_for(threads, {}), LocalState)
    with concurrent.futures.ProcessPoolExecutor(1) as processes:
        state = state_for(processes, {"n": 0})
        try:
            assert isinstance(state, ManagerState)
            assert processes.submit(_bump, state).result() == 1
            with state.held() as live:
                assert live["n"] == 1
        finally:
            state.close()


def _bump(state, _task=0):
    with state.held() as live:
        live["n"] = live.get("n", 0) + 1
        return live["n"]


def test_on_a_dask_cluster_the_cap_and_the_limiter_live_in_dask():
    """A LocalCluster of two worker processes on 127.0.0.1: the state is Dask's Lock and
    Variable (no manager socket a worker on another host could not reach), every worker sees
    the same dict, and the cap's bound and the rate limit hold through it. Run in a fresh
    interpreter (``dask_shared.py``), bounded in time: the cluster's worker processes then do
    not share this process's state left by earlier tests (its process pools, its signals)."""
    pytest.importorskip("distributed")
    import json
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).with_name("dask_shared.py")
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=300, cwd=script.parent)  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["state"] == "DaskState"
    assert result["bumps"] == [1, 2, 3, 4, 5, 6]  # six tasks on two workers, one counter
    assert result["billed"] <= 4 + 2  # the cap: cap + one step per worker
    assert result["stopped"]
    assert result["refused"] == 0


@pytest.mark.parametrize("stream", [False, True])
def test_a_reply_settles_its_estimate_whole_or_streamed(stream):
    """The client debits its estimate before the request and the reply's usage settles it, for
    a whole reply and for a streamed one (usage in the last chunk): the bucket ends at its
    start less the 120 tokens used, not less the estimate."""
    from fake_server import completion, sse_events
    from fastsmartway import OpenAIChat, RetryPolicy
    from test_client import PROMPT

    clock = Clock()
    rate = RateLimiter(tpm=60_000, clock=clock, sleep=clock.sleep)  # a bucket of 10,000
    with FakeServer() as server:
        server.script = [("sse", sse_events("{}"), 0.0) if stream else
                         ("json", 200, completion("{}", usage=(100, 20, 120)), {})]  # fmt: skip
        with OpenAIChat("m", base_url=server.url, api_key="k", stream=stream,
                        retry=RetryPolicy(max_retries=0)) as chat:  # fmt: skip
            chat.use_rate_limiter(rate)
            chat.complete(PROMPT)
    with rate._state.held() as live:
        assert live["tokens"] == pytest.approx(10_000 - 120)
        assert live["dearest"] >= 1024  # the estimate counted max_tokens


def test_a_server_error_without_retry_after_still_backs_off_under_the_limiter():
    """The limiter takes over the wait only where the server named one (a 429, a Retry-After);
    a bare 500 keeps the client's own backoff, so a limited client does not hammer it."""
    from fake_server import completion
    from fastsmartway import OpenAIChat, RetryPolicy
    from test_client import PROMPT

    slept = []
    with FakeServer() as server:
        server.script = [("json", 500, {"error": {"message": "down"}}, {}),
                         ("json", 200, completion("{}"), {})]  # fmt: skip
        with OpenAIChat("m", base_url=server.url, api_key="k", sleep=slept.append,
                        retry=RetryPolicy(max_retries=1)) as chat:  # fmt: skip
            chat.use_rate_limiter(RateLimiter())
            chat.complete(PROMPT)
    assert len(slept) == 1
    assert slept[0] > 0


def test_a_bad_budget_is_refused_before_anything_is_written(tmp_path):
    import fake_env

    with pytest.raises(InvalidInputError, match="tpm: expected an integer >= 1, got 0"):
        evaluate([fake_env.episode(1, 2.5)], fake_env.make_environment, fake_env.make_navigator,
                 results_path=tmp_path / "out" / "results.jsonl", progress=False, tpm=0)  # fmt: skip
    assert not (tmp_path / "out").exists()
