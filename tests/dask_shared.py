"""The Dask half of ``test_ratelimit.py``, run in a fresh interpreter: a LocalCluster of two
worker processes on 127.0.0.1; the shared state a Dask executor gets, six tasks counting
through it, and a capped, rate-limited evaluation on the cluster. Prints one JSON line."""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def bump(state, _task=0):
    with state.held() as live:
        live["n"] = live.get("n", 0) + 1
        return live["n"]


def main() -> None:
    import distributed

    from fake_server import FakeServer, TokenLimited
    from fastsmartway.coordination import state_for
    from fastsmartway.eval import evaluate
    from fastsmartway.sim import ProceduralEnvironment, procedural_episodes
    from test_paid_run import PRICE, Charging, Factory

    tpm = 240_000
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       host="127.0.0.1", scheduler_port=0,
                                       dashboard_address="127.0.0.1:0")  # fmt: skip
    with cluster, distributed.Client(cluster) as client:
        client.wait_for_workers(2, timeout=120)
        executor = client.get_executor()
        state = state_for(executor, {"n": 0})
        futures = [executor.submit(bump, state, k) for k in range(6)]  # distinct: Dask dedups
        bumps = sorted(f.result(timeout=120) for f in futures)
        state.close()
        charging = Charging()
        with FakeServer() as server:
            server.responder = limited = TokenLimited(charging, tpm=tpm, cost=1010, burst=tpm / 6)
            try:
                report = evaluate(procedural_episodes(8, 0), ProceduralEnvironment,
                                  Factory(server.url), executor=executor, workers=2,
                                  progress=False, prices=PRICE, max_cost_usd=4.0,
                                  tpm=tpm)  # fmt: skip
            finally:
                while Factory.made:
                    Factory.made.pop().close()
    print(json.dumps({"state": type(state).__name__, "bumps": bumps, "billed": charging.billed,
                      "stopped": report.stopped is not None,
                      "refused": limited.refused}))  # fmt: skip


if __name__ == "__main__":
    main()
