"""What the spending cap lets through: a scripted loopback server charges $1 a step ($3 an
episode of three decisions); 8 episodes under a $4 cap with 1, 2 and 4 workers. Prints the
dollars billed by the server and the bound the cap guarantees (cap + one step per worker).

Run: ``python benchmarks/cap_overshoot.py`` (from the repository root, tests/ on the path).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import test_paid_run as paid
from fake_server import FakeServer


def main() -> None:
    print(
        "| workers | billed by the server | cap | bound (cap + one step per worker) | capped rows |"
    )
    print("|---|---|---|---|---|")
    for workers in (1, 2, 4):
        with tempfile.TemporaryDirectory() as folder, FakeServer() as server:
            server.responder = charging = paid.Charging()
            report = paid.run(server.url, Path(folder), n=8, workers=workers, max_cost_usd=4.0)
        capped = sum(1 for r in report.rows if r.error_type == "CapReachedError")
        print(f"| {workers} | ${charging.billed:.2f} | $4.00 | ${4 + workers:.2f} | {capped} |")


if __name__ == "__main__":
    main()
