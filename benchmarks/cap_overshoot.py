"""What the spending cap lets through: a scripted loopback server charges $1 a step ($3 an
episode of three decisions). Three cases, each with 1, 2 and 4 workers:

- ``usage reported``: 8 episodes under a $4 cap;
- ``no usage``: the same, the server sending no ``usage`` block (each such call counts at its
  ceiling);
- ``kill -9, resumed``: ``fastsmartway eval`` with episodes of 20 steps under a $17 cap, killed
  after 10 billed calls (in the middle of the first episodes, before any row), then the same
  command run again; the figure is what both invocations billed.

Prints the dollars billed by the server and the bound the cap guarantees (cap + one step per
worker).

Run: ``python benchmarks/cap_overshoot.py`` (from the repository root, tests/ on the path).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import test_paid_run as paid
import test_trust as trust
from fake_server import FakeServer


def capped(workers: int, usage: tuple[int, int, int] | None) -> tuple[float, int]:
    with tempfile.TemporaryDirectory() as folder, FakeServer() as server:
        server.responder = charging = paid.Charging(usage=usage)
        report = paid.run(server.url, Path(folder), n=8, workers=workers, max_cost_usd=4.0)
    return charging.billed, sum(1 for r in report.rows if r.error_type == "CapReachedError")


def main() -> None:
    print("| case | workers | billed by the server | cap | bound (cap + one step per worker) "
          "| capped rows |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    for name, usage in (("usage reported", paid.STEP_USAGE), ("no usage", None)):
        for workers in (1, 2, 4):
            billed, rows = capped(workers, usage)
            print(f"| {name} | {workers} | ${billed:.2f} | $4.00 | ${4 + workers:.2f} | {rows} |",
                  flush=True)  # fmt: skip
    for workers in (1, 2, 4):
        with tempfile.TemporaryDirectory() as folder:
            killed_at, billed = trust.killed_then_resumed(Path(folder), workers, kill_after=10,
                                                          steps=20)  # fmt: skip
        print(f"| kill -9 after ${killed_at}, resumed | {workers} | ${billed:.2f} | $17.00 | "
              f"${17 + workers:.2f} | - |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
