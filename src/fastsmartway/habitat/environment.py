"""R2R-CE episodes in habitat through a :class:`~fastsmartway.habitat.backend.HabitatBackend`.

:class:`HabitatEnvironment` is the evaluation's ``Environment`` and the navigator's ``Sensor``
and ``Robot`` at once: a stateful class (the current episode, the agent's pose, the dense path
it has driven) whose only IO is the backend's few calls. What it adds to them: scene paths,
habitat's frame (``docs/conventions.md``), the peers' high-to-low motion (the turn set directly,
forward in 0.25 m steps with the navmesh's ``try_step``, collisions, every position recorded),
and geodesic distances.
"""

from __future__ import annotations

import logging
import math
import threading
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..camera import Intrinsics, View, wrap_deg
from ..episode import (
    Episode,
    Vec3,
    habitat_forward,
    habitat_to_world,
    habitat_yaw_deg,
    yaw_to_habitat_rotation,
)
from ..errors import DatasetError, InvalidInputError, SimulatorError
from ..protocols import Command, MotionResult, Pose, Stop
from ..topdown import TopDownView
from .backend import BridgeBackend, HabitatBackend, TopDownBackend, in_process_backend

__all__ = ["HabitatConfig", "HabitatEnvironment", "HabitatFactory", "resolve_scene"]

log = logging.getLogger("fastsmartway.habitat")


@dataclass(frozen=True, slots=True)
class HabitatConfig:
    """The sensors and motion of the paper and VLN-CE.

    Attributes:
        depth_px, rgb_px: square depth (256) and RGB (224) images.
        hfov_deg: both cameras' horizontal field of view (90).
        height_m: the cameras above the agent's base (1.25).
        forward_step_m: the low-level forward step (0.25, VLN-CE's).
        forward_remainder: what a distance that is not a multiple of the step does with the
            rest: ``"floor"`` drops it (Open-Nav's high-to-low action: ``int(d / 0.25)``
            steps; the default, as the paper's evaluation follows Open-Nav) or
            ``"execute"`` drives it as one shorter last step.
        stop_at_no_headway: end the motion after a step that made no headway; False (the
            default, as Open-Nav) attempts every step, sliding along what it meets.
        geodesic_tolerance: a relative difference between the navmesh's start-goal
            geodesic and the episode's ``info.geodesic_distance`` above this is logged.
    """

    depth_px: int = 256
    rgb_px: int = 224
    hfov_deg: float = 90.0
    height_m: float = 1.25
    forward_step_m: float = 0.25
    forward_remainder: str = "floor"
    stop_at_no_headway: bool = False
    geodesic_tolerance: float = 0.01

    def __post_init__(self) -> None:
        if self.forward_remainder not in ("floor", "execute"):
            raise InvalidInputError(
                f"HabitatConfig.forward_remainder: expected 'floor' or 'execute', got "
                f"{self.forward_remainder!r}"
            )
        if not isinstance(self.stop_at_no_headway, bool):
            raise InvalidInputError(
                f"HabitatConfig.stop_at_no_headway: expected a bool, got {self.stop_at_no_headway!r}"
            )

    def sensors(self) -> dict[str, Any]:
        return {"depth_px": self.depth_px, "rgb_px": self.rgb_px, "hfov_deg": self.hfov_deg,
                "height_m": self.height_m}  # fmt: skip


def resolve_scene(scenes_dir: str | Path, scene_id: str) -> tuple[Path, Path]:
    """The ``.glb`` and ``.navmesh`` of ``scene_id`` (``mp3d/<scene>/<scene>.glb``) under
    ``scenes_dir``, laid out as VLN-CE's ``data/scene_datasets`` (``scenes_dir`` may be that
    folder or its ``mp3d`` child).

    Raises:
        DatasetError: the folder, the scene or its navmesh is missing (naming the path looked at).
    """
    root = Path(scenes_dir)
    if not root.is_dir():
        raise DatasetError(f"--scenes {root}: not a folder; expected VLN-CE's data/scene_datasets")
    relative = Path(scene_id)
    candidates = [root / relative]
    if relative.parts and relative.parts[0] == root.name:
        candidates.append(root / Path(*relative.parts[1:]))
    for glb in candidates:
        if glb.is_file():
            navmesh = glb.with_suffix(".navmesh")
            if not navmesh.is_file():
                raise DatasetError(
                    f"{navmesh}: the scene's navmesh is missing (next to {glb.name})"
                )
            return glb, navmesh
    raise DatasetError(
        f"scene {scene_id}: not found at {candidates[0]}; expected <scenes>/mp3d/<scene>/<scene>.glb "
        "(download MP3D for habitat, docs/habitat.md)"
    )


class HabitatEnvironment:
    """One R2R-CE episode at a time in habitat, as Environment, Sensor and Robot.

    Args:
        backend: the habitat seam (in-process or a bridge).
        scenes_dir: VLN-CE's scene folder (``mp3d/<scene>/<scene>.glb`` with ``.navmesh``).
        config: sensors and motion.
    """

    def __init__(
        self, backend: HabitatBackend, scenes_dir: str | Path, config: HabitatConfig | None = None
    ) -> None:
        self.backend = backend
        self.scenes_dir = Path(scenes_dir)
        self.config = HabitatConfig() if config is None else config
        k = self.config
        self.depth_intrinsics = Intrinsics.from_hfov(k.depth_px, k.depth_px, k.hfov_deg)
        self.episode: Episode | None = None
        self.notes: list[str] = []
        self._scene: str | None = None
        self._position: Vec3 = (0.0, 0.0, 0.0)
        self._yaw_deg = 0.0
        self._path: list[Vec3] = []
        self._views: dict[tuple[str, float, float], TopDownView] = {}

    # -- Environment -------------------------------------------------------------------------

    @property
    def sensor(self) -> HabitatEnvironment:
        return self

    @property
    def robot(self) -> HabitatEnvironment:
        return self

    def reset(self, episode: Episode) -> None:
        """Load the episode's scene (when it changes) and place the agent at its start.

        Raises:
            DatasetError: the scene or navmesh is missing.
            SimulatorError: habitat (or its bridge) failed.
        """
        glb, navmesh = resolve_scene(self.scenes_dir, episode.scene_id)
        if self._scene != str(glb):
            try:
                self.backend.load_scene(str(glb), str(navmesh))
            except SimulatorError as err:
                raise SimulatorError(f"scene {glb}: habitat cannot load it: {err}") from err
            except Exception as err:  # habitat-sim in-process raises a bare RuntimeError
                raise SimulatorError(
                    f"scene {glb}: habitat cannot load it: {type(err).__name__}: {err}"
                ) from err
            self._scene = str(glb)
        self.episode = episode
        self._position = tuple(float(c) for c in episode.start_position)  # type: ignore[assignment]
        self._yaw_deg = habitat_yaw_deg(episode.start_rotation)
        self.backend.set_agent_state(self._position, list(episode.start_rotation))
        self._path = [self._position]
        self.notes = []
        if episode.geodesic_distance:
            measured = self.geodesic_distance(episode.start_position, episode.goal_position)
            relative = abs(measured - episode.geodesic_distance) / episode.geodesic_distance
            if relative > self.config.geodesic_tolerance:
                note = (
                    f"episode {episode.episode_id}: the navmesh's start-goal geodesic {measured:.3f} m "
                    f"differs from the episode's {episode.geodesic_distance:.3f} m by {relative:.1%}"
                )
                self.notes.append(note)
                log.warning(note)

    def position(self) -> Vec3:
        return self._position

    def path(self) -> list[Vec3]:
        """Every position since reset, after each low-level step (at most 0.25 m apart)."""
        return list(self._path)

    def geodesic_distance(self, a: Sequence[float], b: Sequence[float]) -> float:
        return float(self.backend.geodesic_distance(list(a), list(b)))

    def top_down_view(self, meters_per_pixel: float = 0.05) -> TopDownView:
        """The navmesh seen from above at the episode's start height (habitat's
        ``get_topdown_view``), once per scene and floor: the episode map's background.

        Raises:
            SimulatorError: the backend has no ``topdown_view`` (a backend of its own that
                predates it; the map is drawn without the navigable area), or habitat failed.
        """
        if self.episode is None or self._scene is None:
            raise InvalidInputError("top_down_view() before reset(episode)")
        if not isinstance(self.backend, TopDownBackend):
            raise SimulatorError(
                f"the habitat backend {type(self.backend).__name__} has no topdown_view"
            )
        height = round(float(self.episode.start_position[1]), 2)
        key = (self._scene, height, float(meters_per_pixel))
        if key not in self._views:
            try:
                grid, bounds = self.backend.topdown_view(float(meters_per_pixel), height)
            except SimulatorError:
                raise
            except Exception as err:  # habitat-sim in-process raises bare RuntimeErrors
                raise SimulatorError(f"habitat topdown_view: {type(err).__name__}: {err}") from err
            self._views[key] = TopDownView.from_habitat(grid, bounds, meters_per_pixel, height)
        return self._views[key]

    # -- Sensor ------------------------------------------------------------------------------

    def observe(self, yaws_deg: Sequence[float]) -> list[View]:
        """RGB-D views at ``yaws_deg`` (CCW from the agent's heading), depth in metres."""
        frames = self.backend.render([float(y) for y in yaws_deg])
        if len(frames) != 2 * len(yaws_deg):
            raise SimulatorError(
                f"habitat render: expected {2 * len(yaws_deg)} images for {len(yaws_deg)} yaws, "
                f"got {len(frames)}"
            )
        views = []
        for i, yaw in enumerate(yaws_deg):
            rgb, depth = frames[2 * i], frames[2 * i + 1]
            views.append(
                View(
                    depth=np.asarray(depth, dtype=np.float32),
                    intrinsics=self.depth_intrinsics,
                    yaw_deg=float(yaw),
                    height_m=self.config.height_m,
                    rgb=np.ascontiguousarray(rgb, dtype=np.uint8),
                )
            )
        return views

    # -- Robot -------------------------------------------------------------------------------

    def execute(self, command: Command) -> MotionResult:
        """Turn by the command's angle at once, then drive in 0.25 m steps with ``try_step``.

        A distance that is not a multiple of 0.25 m is floored to one (Open-Nav's rule,
        ``forward_remainder="floor"``) or ends with one shorter step of the remainder
        (``"execute"``). Every step is attempted, sliding along what it meets, unless
        ``stop_at_no_headway`` ends the motion after a step without headway. A step that moved the agent less
        far horizontally than it asked (the navmesh slid or stopped it) is a collision, as in
        habitat-sim's own step filter but on the floor plane, so the height a step gains on a
        stair or a slope is not one (docs/habitat.md).
        """
        if isinstance(command, Stop):
            return MotionResult(0.0, 0.0)
        self._yaw_deg = wrap_deg(self._yaw_deg + command.turn_deg)
        rotation = yaw_to_habitat_rotation(self._yaw_deg)
        self.backend.set_agent_state(self._position, list(rotation))
        forward = np.asarray(habitat_forward(rotation))
        moved, collided, remaining = 0.0, False, command.forward_m
        step_m = self.config.forward_step_m
        if self.config.forward_remainder == "floor":  # int(d / 0.25) whole steps, as Open-Nav
            remaining = step_m * math.floor(remaining / step_m + 1e-9)
        while remaining > 1e-9:
            step = min(step_m, remaining)
            target = np.asarray(self._position) + forward * step
            end = self.backend.try_step(list(self._position), list(target))
            advance = float(np.dot(np.asarray(end) - np.asarray(self._position), forward))
            if _collided(self._position, end, step):
                collided = True
            self._position = tuple(float(c) for c in end)  # type: ignore[assignment]
            self._path.append(self._position)
            moved += max(0.0, advance)
            remaining -= step
            if advance < 1e-3 and self.config.stop_at_no_headway:
                break
        self.backend.set_agent_state(self._position, list(rotation))
        return MotionResult(command.turn_deg, moved, collided)

    def pose(self) -> Pose:
        x, y, _ = habitat_to_world(self._position)
        return Pose(x, y, self._yaw_deg)


@dataclass
class HabitatFactory:
    """Makes :class:`HabitatEnvironment` s for ``evaluate`` (picklable for process pools).

    One backend per worker thread is made on first use and reused for later episodes (a
    scene loads once per scene, not per episode); a bridge that died is replaced.

    Args:
        scenes_dir: VLN-CE's scene folder.
        python: run habitat under this interpreter (a bridge); None: in this one.
        backend: ``"module:Class"`` a bridge serves instead of habitat-sim (tests).
        config: sensors and motion.
    """

    scenes_dir: str
    python: str | None = None
    backend: str | None = None
    config: HabitatConfig = field(default_factory=HabitatConfig)

    def __post_init__(self) -> None:
        self._local = threading.local()
        self._made: list[HabitatBackend] = []  # every thread's, so close() ends them all
        self._made_lock = threading.Lock()

    def __getstate__(self) -> dict[str, Any]:
        return {
            k: v for k, v in self.__dict__.items() if k not in ("_local", "_made", "_made_lock")
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._local = threading.local()
        self._made = []
        self._made_lock = threading.Lock()

    def _backend(self) -> HabitatBackend:
        backend = getattr(self._local, "backend", None)
        alive = backend is not None and (not isinstance(backend, BridgeBackend) or backend.alive)
        if not alive:
            if isinstance(backend, BridgeBackend):
                backend.close()  # a failed bridge is never reused: its pipes are released
            if self.python is not None or self.backend is not None:
                backend = BridgeBackend(self.python or _this_python(), backend=self.backend,
                                        **self.config.sensors())  # fmt: skip
            else:
                backend = in_process_backend(**self.config.sensors())
            self._local.backend = backend
            with self._made_lock:
                self._made.append(backend)
            self._local.environment = HabitatEnvironment(backend, self.scenes_dir, self.config)
        assert backend is not None
        made: HabitatBackend = backend
        return made

    def close(self) -> None:
        """Close every backend this factory made, in any thread (a bridge's process ends)."""
        with self._made_lock:
            made, self._made = self._made, []
        for backend in made:
            backend.close()
        self._local.backend = None

    def __call__(self) -> HabitatEnvironment:
        self._backend()
        environment: HabitatEnvironment = self._local.environment
        return environment


COLLISION_EPS_M2 = 1e-5
"""habitat-sim's step filter's tolerance: a step collided when its squared distance moved
falls short of the squared distance asked by more than this."""


def _collided(start: Sequence[float], end: Sequence[float], asked_m: float) -> bool:
    """The step from ``start`` to ``end`` (habitat's frame, y up) covered less floor than the
    ``asked_m`` it was asked to: the horizontal distance, so a change of height is not a
    collision."""
    dx, dz = float(end[0]) - float(start[0]), float(end[2]) - float(start[2])
    return dx * dx + dz * dz + COLLISION_EPS_M2 < asked_m * asked_m


def _this_python() -> str:
    import sys

    return sys.executable


def episode_seed(episode: Episode) -> int:
    """A stable seed of an episode (CRC32 of its id): for the random baseline."""
    return zlib.crc32(str(episode.episode_id).encode())
