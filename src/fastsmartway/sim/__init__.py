"""The built-in simulator: procedural scenes, ray-cast RGB-D views, geodesics, baselines.

So that the package does its main job on a fresh machine with no dataset and no API key::

    from fastsmartway import sim
    scene = sim.generate_scene(7)
    episode = sim.generate_episode(scene, 0)
    world = sim.Simulator(scene)
"""

from __future__ import annotations

from .baselines import GroundTruthTagger, OracleMLLM, RandomMLLM
from .environment import ProceduralEnvironment, procedural_episodes
from .episodes import generate_episode, shortest_path
from .follower import FollowerMLLM
from .generate import generate_scene
from .grid import OccupancyGrid
from .maps import draw_map
from .scene import Box, Room, Scene, SceneError
from .simulator import Simulator

__all__ = [
    "Box",
    "FollowerMLLM",
    "GroundTruthTagger",
    "OccupancyGrid",
    "OracleMLLM",
    "ProceduralEnvironment",
    "RandomMLLM",
    "Room",
    "Scene",
    "SceneError",
    "Simulator",
    "draw_map",
    "generate_episode",
    "generate_scene",
    "procedural_episodes",
    "shortest_path",
    "warm_simulator",
]


def warm_simulator() -> None:
    """Compile (or load from numba's cache) the simulator's kernels: a tiny scene, one view, a
    geodesic and a short move. :func:`fastsmartway.warmup` calls it."""
    from ..protocols import Move

    scene = generate_scene(0)
    world = Simulator(scene)
    episode = generate_episode(scene, 0)
    world.reset(episode)
    world.observe([0.0])
    world.execute(Move(0.0, 0.1))
    world.geodesic_distance(episode.start_position, episode.goal_position)
