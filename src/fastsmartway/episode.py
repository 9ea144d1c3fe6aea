"""R2R-CE episodes and habitat's coordinate frame, written once (``docs/conventions.md``).

Habitat is y up, forward -z, right +x; rotations are quaternions
``[x, y, z, w]``. The package's world frame for R2R-CE is REP-103-like:
``X = -z_habitat`` (forward at zero yaw), ``Y = -x_habitat`` (left),
``Z = y_habitat`` (up); a yaw is counter-clockwise about Z, so a habitat
rotation by ``theta`` about +y is world yaw ``theta``. Both the evaluation
(``fastsmartway.eval``) and the built-in simulator use these; neither imports
the other for them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "Episode",
    "Vec3",
    "habitat_forward",
    "habitat_to_world",
    "habitat_yaw_deg",
    "world_to_habitat",
    "yaw_to_habitat_rotation",
]

Vec3 = tuple[float, float, float]


def _rotate(quaternion_xyzw: Sequence[float], vector: Sequence[float]) -> Vec3:
    """``q v q*`` for a unit quaternion ``[x, y, z, w]``."""
    x, y, z, w = (float(c) for c in quaternion_xyzw)
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not norm:
        raise ValueError("zero quaternion")
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    vx, vy, vz = (float(c) for c in vector)
    # t = 2 * (q_vec x v); v' = v + w * t + q_vec x t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def habitat_forward(rotation_xyzw: Sequence[float]) -> Vec3:
    """The agent's forward direction in habitat coordinates: the rotated -z axis."""
    return _rotate(rotation_xyzw, (0.0, 0.0, -1.0))


def habitat_yaw_deg(rotation_xyzw: Sequence[float]) -> float:
    """The world-frame yaw (degrees, CCW about up, in (-180, 180]) of a habitat rotation."""
    fx, _, fz = habitat_forward(rotation_xyzw)
    yaw = math.degrees(math.atan2(-fx, -fz))
    return 180.0 if yaw == -180.0 else yaw


def yaw_to_habitat_rotation(yaw_deg: float) -> tuple[float, float, float, float]:
    """The habitat quaternion ``[x, y, z, w]`` of a world yaw (a rotation about +y)."""
    half = math.radians(yaw_deg) / 2.0
    return (0.0, math.sin(half), 0.0, math.cos(half))


def habitat_to_world(position: Sequence[float]) -> Vec3:
    """Habitat ``(x, y, z)`` to world ``(X, Y, Z) = (-z, -x, y)``."""
    x, y, z = (float(c) for c in position)
    return (-z, -x, y)


def world_to_habitat(position: Sequence[float]) -> Vec3:
    """World ``(X, Y, Z)`` to habitat ``(x, y, z) = (-Y, Z, -X)``."""
    wx, wy, wz = (float(c) for c in position)
    return (-wy, wz, -wx)


@dataclass(frozen=True, slots=True)
class Episode:
    """One R2R-CE episode, positions in habitat coordinates.

    Attributes:
        episode_id: VLN-CE's id (an int in R2R-CE).
        scene_id: e.g. ``"mp3d/x8F5xyUWy9e/x8F5xyUWy9e.glb"``.
        start_position, start_rotation: habitat position and ``[x, y, z, w]`` quaternion.
        goal_position, goal_radius: the goal and its success radius.
        reference_path: the sparse R2R waypoints.
        instruction: the instruction text.
        geodesic_distance: start-goal geodesic distance from the episode's ``info``, or None.
        gt_locations: the dense ground-truth locations (nDTW's reference), or None.
        trajectory_id: R2R's path id, when present.
    """

    episode_id: int | str
    scene_id: str
    start_position: Vec3
    start_rotation: tuple[float, float, float, float]
    goal_position: Vec3
    goal_radius: float | None
    reference_path: tuple[Vec3, ...]
    instruction: str
    geodesic_distance: float | None = None
    gt_locations: tuple[Vec3, ...] | None = None
    trajectory_id: int | None = None

    @property
    def scene_name(self) -> str:
        """The scene's short name, e.g. ``"x8F5xyUWy9e"``."""
        return Path(self.scene_id).stem

    @property
    def start_yaw_deg(self) -> float:
        """The start heading as a world yaw (see the module docstring)."""
        return habitat_yaw_deg(self.start_rotation)
