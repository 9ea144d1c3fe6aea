"""Real-robot paths: a RealSense frameset to a View, and the motion guard at 30 frames per second.

Run with ``nox -s bench`` (or ``python benchmarks/bench_robots.py`` with
``fastsmartway[realsense]``). The frameset comes from the real SDK's software device (as in
``tests/test_realsense.py``): 640 x 480 z16 depth and rgb8 colour with D435-like intrinsics,
aligned to colour with ``rs.align``; the conversion is ``RealSenseCamera.view``. The guard checks
one 256 x 256 frame. Medians over batches, ratios against ``describe_frontal`` in the same run.
"""

from __future__ import annotations

import statistics
import sys
from pathlib import Path

import numpy as np

import fastsmartway as fsw
from _timing import median_seconds
from fastsmartway.robots.realsense import RealSenseCamera

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
import scenes
import test_realsense as rs_test

BOXES = [((2.0, 2.3), (-10.0, 10.0), (0.0, 2.5)), ((1.2, 1.4), (0.3, 0.5), (0.0, 1.4))]


def main() -> None:
    fsw.warmup(simulator=False)
    rs_test.W, rs_test.H = 640, 480
    import math

    fx = (640 / 2) / math.tan(math.radians(69.0) / 2)
    rs_test.CAMERA = fsw.Intrinsics(fx, fx, 319.5, 239.5, 640, 480)
    device = rs_test.SoftwareCamera(0.001)
    frameset = device.frameset(
        scenes.render(BOXES, rs_test.CAMERA), np.zeros((480, 640, 3), np.uint8)
    )
    camera = RealSenseCamera()
    guard = fsw.MotionGuard()
    frame = scenes.views(BOXES, (0.0,), fsw.Intrinsics.from_hfov(256, 256, 90.0))[0]
    frontal = scenes.views(BOXES, (30.0, 0.0, -30.0), fsw.Intrinsics.from_hfov(256, 256, 90.0))
    rows = {
        "describe_frontal (3 views, baseline)": lambda: fsw.describe_frontal(frontal),
        "RealSense frameset -> View (640x480, align, RGB to 224)": lambda: camera.view(frameset),
        "MotionGuard.check (256x256)": lambda: guard.check(2.0, frame, 0.5),
    }
    times: dict[str, list[float]] = {name: [] for name in rows}
    for _ in range(11):
        for name, fn in rows.items():
            times[name].append(median_seconds(fn, 3, 20))
    base = times["describe_frontal (3 views, baseline)"]
    print("| what | median per call | vs describe_frontal | share of a 30 fps frame |")
    print("|---|---|---|---|")
    for name, values in times.items():
        ratio = statistics.median([v / b for v, b in zip(values, base, strict=True)])
        median = statistics.median(values)
        print(f"| {name} | {median * 1e3:.2f} ms | {ratio:.1f}x | {median / (1 / 30):.1%} |")
    device.close()


if __name__ == "__main__":
    main()
