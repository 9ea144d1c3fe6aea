"""The safety checks' cost: the motion guard per depth frame, and the clamp's added cost per step.

Run with ``nox -s bench`` (or ``python benchmarks/bench_safety.py`` with the package installed).
Depth frames are 256x256 float32 (VLN-CE's depth camera, 90 degrees) of a room with a few
obstacles. Each row is the median over batches, with the ratio to ``describe_frontal`` on the
same three views measured in the same run (the step's existing describer cost).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import fastsmartway as fsw
from _timing import median_seconds
from fastsmartway.clearance import merge_scans

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
import scenes

BOXES = [
    ((1.5, 1.7), (0.2, 0.4), (0.0, 1.4)),
    ((0.9, 1.0), (-0.6, -0.5), (0.0, 0.8)),
    ((3.0, 3.2), (-2.0, 2.0), (0.0, 2.5)),
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=15)
    args = parser.parse_args()
    fsw.warmup(simulator=False)
    camera = fsw.Intrinsics.from_hfov(256, 256, 90.0)
    frontal = scenes.views(BOXES, (30.0, 0.0, -30.0), camera)
    frame = frontal[1]
    guard = fsw.MotionGuard()
    config = fsw.AgentConfig()
    memory = [fsw.scan_obstacles(frontal) for _ in range(config.obstacle_memory_steps)]

    def clamp() -> None:
        fsw.clearance.corridor_clearance(merge_scans(fsw.scan_obstacles(frontal), *memory), 15.0)

    merged = merge_scans(fsw.scan_obstacles(frontal), *memory)
    rows = {
        "describe_frontal (3 views, baseline)": lambda: fsw.describe_frontal(frontal),
        "MotionGuard.check (1 frame)": lambda: guard.check(2.0, frame, 0.5),
        "clamp: scan 3 views + memory + corridor": clamp,
        "corridor_clearance only (merged scan)": lambda: fsw.clearance.corridor_clearance(
            merged, 15.0
        ),
    }
    baseline = []
    results: dict[str, list[float]] = {name: [] for name in rows}
    for _ in range(args.repeat):
        for name, fn in rows.items():
            results[name].append(median_seconds(fn, 3, 50))
        baseline.append(results["describe_frontal (3 views, baseline)"][-1])
    print("| what | median per call | vs describe_frontal |")
    print("|---|---|---|")
    for name, times in results.items():
        ratios = [t / b for t, b in zip(times, baseline, strict=True)]
        print(
            f"| {name} | {statistics.median(times) * 1e6:.0f} us | {statistics.median(ratios):.2f}x |"
        )
    budget = 1.0 / 30.0
    guard_s = statistics.median(results["MotionGuard.check (1 frame)"])
    print(f"\nGuard at 30 frames/s: {guard_s / budget * 100:.2f}% of the 33.3 ms frame interval.")


if __name__ == "__main__":
    main()
