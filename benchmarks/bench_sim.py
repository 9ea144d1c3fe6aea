"""The simulator's rendering cost: a 12-view panorama and three frontal views (RGB 224 + depth 256).

Run with ``nox -s bench`` (or ``python benchmarks/bench_sim.py`` with the package installed).
"""

from __future__ import annotations

import statistics
import sys
import time

from fastsmartway import sim


def main() -> None:
    scene = sim.generate_scene(7)
    world = sim.Simulator(scene)
    episode = sim.generate_episode(scene, 7, grid=world.grid)
    world.reset(episode)
    world.observe([0.0])  # compile or load the kernels
    print(
        f"python {sys.version.split()[0]}; scene 7: {len(scene.rooms)} rooms, "
        f"{len(scene.walls) + len(scene.furniture)} boxes ({len(world._boxes)} drawn: walls and "
        "furniture parts)\n"
    )
    print("| observation | median | min |")
    print("|---|---|---|")
    for name, yaws in (
        ("panorama, 12 views", [30.0 * i for i in range(12)]),
        ("frontal, 3 views", [30.0, 0.0, -30.0]),
    ):
        times = []
        for _ in range(15):
            start = time.perf_counter()
            world.observe(yaws)
            times.append(time.perf_counter() - start)
        print(f"| {name} | {statistics.median(times) * 1e3:.1f} ms | {min(times) * 1e3:.1f} ms |")


if __name__ == "__main__":
    main()
