"""Microbenchmarks of the spatial describer: medians over repeats, ratios against baselines of the same run.

Run with ``nox -s bench`` (or ``python benchmarks/bench_describe.py`` with the
package installed). Prints a Markdown table for docs/performance.md.

Baselines measured beside each case, on the same inputs:
* the numpy reference of the tests (``tests/naive.py``, docs/design.md followed literally);
* a numba loop that reads every pixel the describer reads, once, and sums it
  per column (``read_once``): the floor of any scan.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from numba import njit

import fastsmartway as fsw
from _timing import median_seconds

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
import naive


@njit(cache=True, nogil=True)
def read_once(depths, bottom_half):
    """Sum every pixel the describer reads, once: the floor of what a scan can cost.

    The read-only baseline of the table (a benchmark kernel, not shipped in the package).
    """
    total = np.float32(0.0)
    for i in range(len(depths)):
        depth = depths[i]
        height, width = depth.shape
        acc = np.zeros(width, np.float32)
        for v in range(height // 2 if bottom_half else 0, height):
            row = depth[v]
            for u in range(width):
                acc[u] += row[u]
        total += acc.sum()
    return total


def room_depth(intrinsics: fsw.Intrinsics, yaw_deg: float, seed: int) -> np.ndarray:
    """A plausible indoor z-depth: floor, a wall 3-6 m away, a box, 1% dropouts (float32 metres)."""
    rng = np.random.default_rng(seed)
    k = intrinsics
    v = np.mgrid[0 : k.height, 0 : k.width][0].astype(np.float64)
    ry = (v - k.cy) / k.fy
    with np.errstate(divide="ignore"):
        floor = np.where(ry > 0, 1.25 / ry, np.inf)
    wall = rng.uniform(3.0, 6.0)
    depth = np.minimum(floor, wall)
    u0 = rng.integers(0, k.width // 2)
    depth[:, u0 : u0 + k.width // 6] = np.minimum(
        depth[:, u0 : u0 + k.width // 6], rng.uniform(0.8, 2.5)
    )
    depth[rng.random(depth.shape) < 0.01] = np.nan
    return depth.astype(np.float32)


def views(n: int, width: int, height: int, yaws) -> list[fsw.View]:
    k = fsw.Intrinsics.from_hfov(width, height, 90.0)
    return [
        fsw.View(depth=room_depth(k, yaw, i), intrinsics=k, yaw_deg=yaw)
        for i, yaw in enumerate(yaws[:n])
    ]


def fmt(seconds: float) -> str:
    return f"{seconds * 1e6:,.1f} µs" if seconds < 1e-2 else f"{seconds * 1e3:,.1f} ms"


def startup(repeat: int) -> tuple[float, float]:
    code_pkg = (
        "import numpy as np, fastsmartway as f\n"
        "k = f.Intrinsics.from_hfov(256, 256)\n"
        "d = np.full((256, 256), 2.0, np.float32)\n"
        "f.describe_frontal([f.View(depth=d, intrinsics=k, yaw_deg=y) for y in (30, 0, -30)])\n"
    )
    code_base = "import numpy, numba\n"
    env = {key: value for key, value in os.environ.items() if not key.startswith("NUMBA_")}
    subprocess.run([sys.executable, "-c", code_pkg], check=True, env=env)  # warm numba's disk cache
    result = []
    for code in (code_pkg, code_base):
        times = []
        for _ in range(repeat):
            start = time.perf_counter()
            subprocess.run([sys.executable, "-c", code], check=True, env=env)
            times.append(time.perf_counter() - start)
        result.append(statistics.median(times))
    return result[0], result[1]


def row(name, describe, reference, vs, config, repeat: int) -> str:
    """One table row: the describer beside the numpy reference and the read-only pass.

    The describer and the read-only pass are timed in alternating batches, and the ratio is
    the median of the per-batch ratios, so that a noisy machine slows both sides alike.
    """
    depths = tuple(v.depth for v in vs)
    pixels = sum(d.size for d in depths)
    number = max(1, int(2e7 // pixels))
    read_once(depths, True)
    describe_times, read_times, ratios = [], [], []
    for _ in range(repeat):
        t_describe = median_seconds(lambda: describe(vs), 1, number)
        t_read = median_seconds(lambda: read_once(depths, True), 1, number)
        describe_times.append(t_describe)
        read_times.append(t_read)
        ratios.append(t_describe / t_read)
    t_describe = statistics.median(describe_times)
    t_read = statistics.median(read_times)
    t_ref = median_seconds(lambda: reference(vs, config), max(3, repeat // 3), 1)
    return (
        f"| {name} | {fmt(t_describe)} | {fmt(t_ref)} | {fmt(t_read)} | "
        f"{t_ref / t_describe:,.0f}x | {statistics.median(ratios):.2f}x |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=15)
    args = parser.parse_args()
    fsw.warmup()
    frontal_yaws = (30.0, 0.0, -30.0)
    panorama_yaws = tuple(30.0 * i for i in range(12))
    cases = [
        (
            "describe_frontal, 3 views 256x256",
            fsw.describe_frontal,
            naive.frontal,
            views(3, 256, 256, frontal_yaws),
        ),
        (
            "describe_frontal, 3 views 480x640",
            fsw.describe_frontal,
            naive.frontal,
            views(3, 640, 480, frontal_yaws),
        ),
        (
            "describe_panorama, 12 views 256x256",
            fsw.describe_panorama,
            naive.panorama,
            views(12, 256, 256, panorama_yaws),
        ),
    ]
    config = fsw.DescriberConfig()
    print(
        f"python {sys.version.split()[0]}, numpy {np.__version__}, numba {__import__('numba').__version__}, "
        f"{os.cpu_count()} cpus, repeat={args.repeat}\n"
    )
    print(
        "| case | describe | numpy reference | read-only pass | reference / describe | describe / read-only |"
    )
    print("|---|---|---|---|---|---|")
    for name, describe, reference, vs in cases:
        print(row(name, describe, reference, vs, config, args.repeat))
    t_pkg, t_base = startup(max(5, args.repeat // 2))
    print(
        f"\nfresh process, warm numba cache: import fastsmartway + describe 3 views {fmt(t_pkg)}; "
        f"import numpy, numba {fmt(t_base)}; ratio {t_pkg / t_base:.2f}x"
    )


if __name__ == "__main__":
    main()
