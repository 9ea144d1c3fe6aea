"""The navigator's own per-step overhead: everything in step() except the MLLM and the sensor.

Run with ``nox -s bench`` (or ``python benchmarks/bench_navigator.py`` with the
package installed). Frontal steps with three 224x224 RGB and 256x256 depth
views; the MLLM answers instantly with a valid reply, the sensor serves
ready-made views. Overhead = total - perception - inference, per step.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

import fastsmartway as fsw
from fastsmartway.testing import FixedSensor, RecordingRobot, make_view

REPLY = json.dumps(
    {
        "Thought": "Keep going toward the kitchen.",
        "Prediction": "The kitchen counter ahead.",
        "Selected Image": 2,
        "Action Option": "B",
        "Degree": 15,
        "Safe Distance": 1.0,
        "Confuse": False,
        "Updated History": {
            "Trajectory Summary": "Left the hallway toward the kitchen.",
            "Instruction Progress": [{"Subgoal": "Walk into the kitchen", "Status": "In Progress"}],
        },
    }
)
INITIAL = json.dumps(
    {
        "Thought": "The kitchen is ahead.",
        "Selected Image": 1,
        "Safe Distance": 1.0,
        "Trajectory Summary": "In a hallway.",
        "Instruction Progress": [{"Subgoal": "Walk into the kitchen", "Status": "In Progress"}],
    }
)


class InstantMLLM:
    def __init__(self) -> None:
        self.calls = 0

    def complete(self, prompt, *, response_schema=None):
        self.calls += 1
        return fsw.Completion(INITIAL if self.calls == 1 else REPLY, "instant", fsw.Usage(1, 1, 2))


def overheads(steps: int, trace: bool) -> list[float]:
    sensor = FixedSensor([make_view(y, 3.0, seed=i) for i, y in enumerate((30.0, 0.0, -30.0))])
    nav = fsw.Navigator(
        InstantMLLM(), sensor, RecordingRobot(), config=fsw.AgentConfig(max_steps=steps + 1)
    )
    with tempfile.TemporaryDirectory() as folder:
        nav.reset(
            "Walk into the kitchen area and stop by the sink.",
            trace_path=Path(folder) / "t.jsonl" if trace else None,
        )
        nav.step()  # the initial panorama: not a frontal step
        out = []
        while not nav.done:
            t = nav.step().timings
            out.append(t.total - t.perception - t.inference)
        nav.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args()
    fsw.warmup()
    overheads(20, False)  # warm caches (templates, lru caches)
    print(f"python {sys.version.split()[0]}, {args.steps} frontal steps\n")
    print("| configuration | median overhead per step | 90th percentile |")
    print("|---|---|---|")
    for name, trace in (("no trace", False), ("JSONL trace (flush + fsync per step)", True)):
        values = sorted(overheads(args.steps, trace))
        p90 = values[int(0.9 * (len(values) - 1))]
        print(f"| {name} | {statistics.median(values) * 1e3:.2f} ms | {p90 * 1e3:.2f} ms |")


if __name__ == "__main__":
    main()
