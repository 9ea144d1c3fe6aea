"""An evaluation ``Environment`` over procedural episodes: it builds each episode's scene."""

from __future__ import annotations

from collections.abc import Sequence

from ..episode import Episode
from ..errors import InvalidInputError
from ..protocols import Robot, Sensor
from .episodes import generate_episode
from .generate import generate_scene
from .instructions import EPISODE_GENERATOR
from .simulator import Simulator

__all__ = ["ProceduralEnvironment", "procedural_episodes"]


def _scene_seed(episode: Episode) -> int:
    prefix = "procedural/"
    if not episode.scene_id.startswith(prefix):
        raise InvalidInputError(
            f"episode {episode.episode_id}: not a procedural scene ({episode.scene_id!r})"
        )
    return int(episode.scene_id[len(prefix) :])


class ProceduralEnvironment:
    """Implements ``Environment`` for episodes made by :func:`procedural_episodes`; the current
    :class:`Simulator` is :attr:`simulator` (the oracle reads it)."""

    episode_generator = EPISODE_GENERATOR
    """The version of the generator that made the episodes (written in each trace's header)."""

    def __init__(self) -> None:
        self.simulator: Simulator | None = None
        self._scene_seed: int | None = None

    def reset(self, episode: Episode) -> None:
        seed = _scene_seed(episode)
        if self.simulator is None or seed != self._scene_seed:
            self.simulator = Simulator(generate_scene(seed))
            self._scene_seed = seed
        self.simulator.reset(episode)

    def _sim(self) -> Simulator:
        if self.simulator is None:
            raise InvalidInputError("ProceduralEnvironment: reset(episode) first")
        return self.simulator

    @property
    def sensor(self) -> Sensor:
        return self._sim()

    @property
    def robot(self) -> Robot:
        return self._sim()

    def position(self) -> tuple[float, float, float]:
        return self._sim().position()

    def path(self) -> list[tuple[float, float, float]]:
        """The dense path of the episode so far (at most 0.25 m apart), habitat coordinates."""
        return self._sim().path()

    def geodesic_distance(self, a: Sequence[float], b: Sequence[float]) -> float:
        return self._sim().geodesic_distance(a, b)


def procedural_episodes(count: int, seed: int = 0) -> list[Episode]:
    """``count`` episodes, one per procedural scene, scenes seeded ``seed, seed + 1, ...``."""
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise InvalidInputError(f"count: expected a positive integer, got {count!r}")
    out = []
    for k in range(count):
        scene = generate_scene(seed + k)
        out.append(generate_episode(scene, seed + k))
    return out
