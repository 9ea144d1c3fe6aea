"""Collisions of forward moves and success rate in the built-in simulator, per baseline.

Runs N procedural episodes (one per scene, seeds 0..N-1) with the random and the oracle
baselines and counts the forward moves (commands with forward_m > 0) that ended in a
collision, the guard's stops, and the oracle's success rate. The figures in docs/safety.md
come from::

    python benchmarks/safety_sim.py --episodes 100

Works against any version of the package that has the CLI's NavigatorFactory (older
records store command and motion as dicts; both are read).
"""

from __future__ import annotations

import argparse
import json

import fastsmartway as fsw
from fastsmartway import sim
from fastsmartway.factory import NavigatorFactory


def _get(value, key):
    return value[key] if isinstance(value, dict) else getattr(value, key)


def run(mllm: str, episodes: list, config) -> dict:
    env = sim.ProceduralEnvironment()
    make = NavigatorFactory(mllm, config, {})
    forward = collided = guard_stops = successes = 0
    for episode in episodes:
        env.reset(episode)
        navigator = make(env)
        result = navigator.run(episode.instruction)
        world = env.simulator
        for record in result.records:
            command, motion = record.command, record.motion
            if command is None or motion is None:
                continue
            if isinstance(command, dict) and command.get("type") != "move":
                continue
            if not isinstance(command, dict) and not isinstance(command, fsw.Move):
                continue
            if float(_get(command, "forward_m")) <= 0.0:
                continue
            forward += 1
            collided += bool(_get(motion, "collided"))
            if not isinstance(motion, dict):
                guard_stops += bool(getattr(motion, "guard_stopped", False))
        distance = world.distance_to_goal()
        successes += int(result.stop_called and distance < 3.0)
    n = len(episodes)
    return {
        "mllm": mllm,
        "episodes": n,
        "forward_moves": forward,
        "collided": collided,
        "collided_pct": round(100.0 * collided / max(1, forward), 2),
        "guard_stops": guard_stops,
        "success_rate_pct": round(100.0 * successes / n, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    args = parser.parse_args()
    episodes = sim.procedural_episodes(args.episodes, seed=0)
    config = fsw.AgentConfig()
    print(f"package {fsw.__version__}")
    for mllm in ("random", "oracle"):
        print(json.dumps(run(mllm, episodes, config)))


if __name__ == "__main__":
    main()
