"""Eight workers against a provider's tokens-per-minute limit: a loopback server that charges
2,000 tokens a request and answers 429 with ``Retry-After`` beyond a limit of 240,000 tokens a
minute (a bucket of 10 seconds' worth, refilled continuously), 24 episodes of 3 decisions on
the built-in simulator, the client's default retries (4, honouring Retry-After).

Prints, per variant: error rows, 429s, requests served, seconds, and the throughput as a
fraction of the limit, measured after the first 10 seconds' burst (tokens served beyond the
burst over the time from the first request to the end of the evaluation, against tpm / 60).

Variants: ``headers`` (the evaluation's shared limiter fed only by the server's Retry-After
and x-ratelimit headers) and ``tpm`` (the same with ``tpm=240000``); with ``--before``, the
package found on ``PYTHONPATH`` runs as it is (an older checkout, with no shared limiter).

Run: ``python benchmarks/bench_ratelimit.py`` (from the repository root, tests/ on the path);
``PYTHONPATH=/path/to/old/src python benchmarks/bench_ratelimit.py --before`` for the baseline.
"""

from __future__ import annotations

import argparse
import inspect
import logging
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import test_paid_run as paid
from fake_server import FakeServer, TokenLimited

TPM = 240_000
COST = 2_000
BURST = TPM / 6  # 10 seconds' worth
EPISODES = 24
WORKERS = 8


class Navigators:
    """A navigator on the built-in simulator asking the server with the default retries."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.made: list = []

    def __call__(self, env):
        from fastsmartway import AgentConfig, Navigator, OpenAIChat
        from fastsmartway.sim import GroundTruthTagger

        chat = OpenAIChat("m", base_url=self.url, api_key="sk-test-key")
        self.made.append(chat)
        world = env.simulator
        return Navigator(chat, world, world, tagger=GroundTruthTagger(world),
                         config=AgentConfig(max_steps=3))  # fmt: skip


def measure(variant: str) -> str:
    from fastsmartway.eval import evaluate
    from fastsmartway.sim import ProceduralEnvironment, procedural_episodes

    limited = TokenLimited(paid.Charging(usage=(1990, 10, COST)), TPM, COST, burst=BURST)
    extra = {"tpm": TPM} if variant == "tpm" else {}
    if "tpm" in extra and "tpm" not in inspect.signature(evaluate).parameters:
        raise SystemExit("this checkout's evaluate() takes no tpm")
    with FakeServer() as server:
        server.responder = limited
        navigators = Navigators(server.url)
        start = time.monotonic()
        try:
            report = evaluate(procedural_episodes(EPISODES, 0), ProceduralEnvironment, navigators,
                              workers=WORKERS, progress=False, prices=paid.PRICE, **extra)  # fmt: skip
        finally:
            for chat in navigators.made:
                chat.close()
        seconds = time.monotonic() - start
        end = limited.clock()
    errors = sum(1 for r in report.rows if r.error is not None)
    span = end - (limited.first or end)
    beyond = limited.served * COST - BURST
    fraction = beyond / span / (TPM / 60.0) if span > 0 else float("nan")
    return (f"| {variant} | {errors} | {limited.refused} | {limited.served} | {seconds:.1f} | "
            f"{fraction:.2f} |")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--before", action="store_true", help="only the package as found")
    args = parser.parse_args()
    logging.disable(logging.WARNING)  # every 429 retried is a warning line otherwise
    print("| variant | error rows | 429s | requests served | seconds | throughput / limit |")
    print("|---|---|---|---|---|---|")
    for variant in ("before",) if args.before else ("headers", "tpm"):
        print(measure(variant), flush=True)


if __name__ == "__main__":
    main()
