"""The built-in simulator: ray-cast RGB-D views, a kinematic robot with collisions, geodesics.

:class:`Simulator` implements the navigator's ``Sensor`` and ``Robot`` (and ``pose()``) and the
evaluation's ``Environment``. Sensors follow VLN-CE: depth 256x256 and RGB 224x224 at 90 degrees
HFOV, the camera level at 1.25 m. Positions exchanged with episodes and metrics are habitat
coordinates (see ``fastsmartway.episode` (frames) and `fastsmartway.eval.r2r` (loading)`); the simulator itself works in its world frame
(x, y on the floor, z up, yaw counter-clockwise).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import numpy as np
import numpy.typing as npt

from .. import _checks
from ..camera import Intrinsics, View, wrap_deg
from ..clearance import MotionGuard
from ..episode import Episode, habitat_to_world, habitat_yaw_deg, world_to_habitat
from ..errors import InvalidInputError
from ..protocols import Command, MotionResult, Pose, Stop
from . import _kernels
from .grid import OccupancyGrid
from .scene import LABELS, ROOM_TYPES, Scene
from .shapes import colour_index, colour_table, parts_of, room_colour

__all__ = ["PALETTE", "Simulator", "label_name"]

N_LABELS = len(LABELS)
DENSE_STEP_M = 0.25
"""The dense path's spacing: a position every 0.25 m driven (VLN-CE's forward step)."""


def label_name(label: int) -> str:
    """The name of a render label (floors are named after their room type)."""
    if 0 <= label < N_LABELS:
        return LABELS[label]
    if N_LABELS <= label < N_LABELS + len(ROOM_TYPES):
        return f"{ROOM_TYPES[label - N_LABELS]} floor"
    return "nothing"


PALETTE = colour_table()
"""The renderer's colours (``fastsmartway.sim.shapes``): named part colours, then each room
type's floor and wall."""


class Simulator:
    """A scene, a robot in it and its cameras.

    Args:
        scene: the :class:`Scene`.
        depth_size_px, rgb_size_px, hfov_deg, camera_height_m: the sensors (VLN-CE's by default).
        robot_radius_m: the robot's footprint for collisions and geodesics.
        resolution_m: the occupancy grid's cell size.
        step_m: collision checking resolution along a forward motion.
        guard: the motion guard run while driving (a fresh depth frame every
            ``guard_step_m``); ``MotionGuard(robot_radius_m=robot_radius_m)`` by
            default, None to drive blind (docs/safety.md).
        guard_step_m: metres driven between two guard frames (0.25, VLN-CE's step).
    """

    def __init__(
        self,
        scene: Scene,
        *,
        depth_size_px: int = 256,
        rgb_size_px: int = 224,
        hfov_deg: float = 90.0,
        camera_height_m: float = 1.25,
        robot_radius_m: float = 0.18,
        resolution_m: float = 0.05,
        step_m: float = 0.02,
        guard: MotionGuard | Literal["default"] | None = "default",
        guard_step_m: float = 0.25,
    ) -> None:
        if not isinstance(scene, Scene):
            raise InvalidInputError(f"scene: expected a Scene, got {type(scene).__name__}")
        self.scene = scene
        self.depth_intrinsics = Intrinsics.from_hfov(depth_size_px, depth_size_px, hfov_deg)
        self.rgb_intrinsics = Intrinsics.from_hfov(rgb_size_px, rgb_size_px, hfov_deg)
        self.camera_height_m = camera_height_m
        self.step_m = step_m
        self.robot_radius_m = robot_radius_m
        self.guard = MotionGuard(robot_radius_m=robot_radius_m) if guard == "default" else guard
        if self.guard is not None and not isinstance(self.guard, MotionGuard):
            raise InvalidInputError(f"guard: expected a MotionGuard or None, got {guard!r}")
        self.guard_step_m = _checks.non_negative("guard_step_m", guard_step_m)
        if self.guard_step_m <= 0.0:
            raise InvalidInputError(f"guard_step_m: expected metres > 0, got {guard_step_m!r}")
        self.guard_stops = 0
        self.grid = OccupancyGrid.from_scene(scene, resolution_m, robot_radius_m)
        # walls as they are, each piece of furniture as its parts (docs/simulator.md)
        drawn = [(w.x0, w.y0, w.x1, w.y1, w.z0, w.z1, colour_index("wall"), 1) for w in scene.walls]
        for piece in scene.furniture:
            label = LABELS.index(piece.label)
            drawn += [(*part, label) for part in parts_of(piece, scene.rooms)]
        self._boxes = np.array([d[:6] for d in drawn], dtype=np.float64).reshape(-1, 6)
        self._box_colours = np.array([d[6] for d in drawn], dtype=np.int64)
        self._box_labels = np.array([d[7] for d in drawn], dtype=np.int64)
        self._rooms = np.array(
            [[r.x0, r.y0, r.x1, r.y1] for r in scene.rooms], dtype=np.float64
        ).reshape(-1, 4)
        self._room_labels = np.array(
            [N_LABELS + ROOM_TYPES.index(r.type) for r in scene.rooms], dtype=np.int64
        )
        self._room_colours = np.array(
            [[room_colour(r.type), room_colour(r.type) + 1] for r in scene.rooms], dtype=np.int64
        ).reshape(-1, 2)
        self.x = self.y = self.yaw_deg = 0.0
        self.episode: Episode | None = None
        self.trajectory: list[tuple[float, float]] = []
        self.collisions = 0
        self._labelled: list[tuple[object, npt.NDArray[np.int16]]] = []

    # -- Environment ------------------------------------------------------------------

    @property
    def sensor(self) -> Simulator:
        return self

    @property
    def robot(self) -> Simulator:
        return self

    def reset(self, episode: Episode) -> None:
        """Place the robot at the episode's start (habitat coordinates and rotation)."""
        x, y, _ = habitat_to_world(episode.start_position)
        self.place(x, y, habitat_yaw_deg(episode.start_rotation))
        self.episode = episode

    def place(self, x: float, y: float, yaw_deg: float) -> None:
        """Put the robot at world (x, y) facing ``yaw_deg``.

        Raises:
            InvalidInputError: the point is not free (inside furniture, a wall, or outside).
        """
        if not self.grid.is_free(x, y):
            raise InvalidInputError(
                f"start ({x:.2f}, {y:.2f}): not free space for a robot of this size"
            )
        self.x, self.y, self.yaw_deg = float(x), float(y), float(yaw_deg)
        self.trajectory = [(self.x, self.y)]
        self.collisions = 0

    def position(self) -> tuple[float, float, float]:
        """The robot's position in habitat coordinates (floor height 0)."""
        return world_to_habitat((self.x, self.y, 0.0))

    def path(self) -> list[tuple[float, float, float]]:
        """Every position since ``reset``/``place``, habitat coordinates, at most 0.25 m apart
        (the dense path VLN-CE's metrics use)."""
        return [world_to_habitat((x, y, 0.0)) for x, y in self.trajectory]

    def geodesic_distance(self, a: Sequence[float], b: Sequence[float]) -> float:
        """Shortest walkable distance between two habitat positions (metres)."""
        ax, ay, _ = habitat_to_world(a)
        bx, by, _ = habitat_to_world(b)
        return self.grid.geodesic((ax, ay), (bx, by))

    def distance_to_goal(self) -> float:
        if self.episode is None:
            raise InvalidInputError("distance_to_goal() before reset(episode)")
        return self.geodesic_distance(self.position(), self.episode.goal_position)

    # -- Sensor -----------------------------------------------------------------------

    def render(
        self, yaw_deg: float, size_px: int, x: float | None = None, y: float | None = None
    ) -> tuple[
        npt.NDArray[np.float32],
        npt.NDArray[np.int16],
        npt.NDArray[np.float32],
        npt.NDArray[np.int16],
    ]:
        """z-depth, labels, shade and colour indices (into :data:`PALETTE`) of a level square
        view at world yaw ``yaw_deg``, with the depth or RGB sensor's intrinsics when
        ``size_px`` is one of theirs (else 90 degrees HFOV)."""
        known = {k.width: k for k in (self.depth_intrinsics, self.rgb_intrinsics)}
        k = known.get(size_px) or Intrinsics.from_hfov(size_px, size_px, 90.0)
        images: tuple[npt.NDArray[np.float32], npt.NDArray[np.int16], npt.NDArray[np.float32], npt.NDArray[np.int16]] = _kernels.render(
            self._boxes, self._box_labels, self._box_colours, self._rooms, self._room_labels,
            self._room_colours, size_px, size_px, k.fx, k.fy, k.cx, k.cy,
            self.x if x is None else x, self.y if y is None else y, self.camera_height_m,
            math.radians(yaw_deg), self.scene.ceiling_m, 1, colour_index("ceiling"), colour_index("wall"),
        )  # fmt: skip
        return images

    def rgb(
        self,
        colour: npt.NDArray[np.int16],
        shade: npt.NDArray[np.float32],
        depth: npt.NDArray[np.float32],
    ) -> npt.NDArray[np.uint8]:
        """Colour from the palette indices, face shading and a little distance fog."""
        colours = PALETTE[colour].astype(np.float32)
        fog = 1.0 / (1.0 + 0.04 * np.where(np.isfinite(depth), depth, 30.0))
        image = colours * (0.35 + 0.65 * shade * fog)[..., None]
        return np.clip(image, 0, 255).astype(np.uint8)

    def observe(self, yaws_deg: Sequence[float]) -> list[View]:
        """RGB-D views at ``yaws_deg`` relative to the robot's heading (CCW positive)."""
        views = []
        labelled: list[tuple[object, npt.NDArray[np.int16]]] = []
        for yaw in yaws_deg:
            world_yaw = self.yaw_deg + float(yaw)
            depth = self.render(world_yaw, self.depth_intrinsics.width)[0]
            rgb_depth, labels, shade, colour = self.render(world_yaw, self.rgb_intrinsics.width)
            image = self.rgb(colour, shade, rgb_depth)
            view = View(depth=depth, intrinsics=self.depth_intrinsics, yaw_deg=float(yaw),
                        height_m=self.camera_height_m, rgb=image)  # fmt: skip
            labelled.append((view.rgb, labels))
            views.append(view)
        # kept with the images themselves, so a lookup matches by identity, never by a reused id()
        self._labelled = labelled
        return views

    def labels_for(self, image: object) -> npt.NDArray[np.int16] | None:
        """The label image of an RGB image from the latest ``observe`` (None if it is not one)."""
        for rgb, labels in self._labelled:
            if rgb is image:
                return labels
        return None

    # -- Robot --------------------------------------------------------------------------

    def execute(self, command: Command) -> MotionResult:
        """Turn exactly, then drive straight until the distance is covered, the motion guard
        stops the robot, or it would collide.

        With a guard, every ``guard_step_m`` of the drive starts with a fresh forward depth
        frame; the guard's allowance bounds the next increment (``MotionResult.guard_stopped``
        says when it cut the motion short).
        """
        if isinstance(command, Stop):
            return MotionResult(0.0, 0.0, False)
        turned = self.yaw_deg + command.turn_deg
        self.yaw_deg = wrap_deg(turned)
        heading = math.radians(self.yaw_deg)
        dx, dy = math.cos(heading), math.sin(heading)
        travelled, collided, stopped = 0.0, False, False
        goal = command.forward_m
        while travelled < goal - 1e-9 and not collided:
            leg = min(self.guard_step_m, goal - travelled)
            if self.guard is not None:
                decision = self.guard.check(goal, self._guard_view(), travelled)
                if decision.stop:
                    stopped = True
                    break
                leg = min(leg, decision.allowed_m)
                if leg <= 1e-9:
                    break
            end = travelled + leg
            while travelled < end - 1e-9:
                step = min(self.step_m, end - travelled)
                nx, ny = self.x + dx * step, self.y + dy * step
                if not self.grid.is_free(nx, ny):
                    collided = True
                    break
                self.x, self.y = nx, ny
                travelled += step
                last_x, last_y = self.trajectory[-1]
                if math.hypot(self.x - last_x, self.y - last_y) >= DENSE_STEP_M - 1e-9:
                    self.trajectory.append((self.x, self.y))  # the dense path, VLN-CE's spacing
        if collided:
            self.collisions += 1
        if stopped:
            self.guard_stops += 1
        if self.trajectory[-1] != (self.x, self.y):
            self.trajectory.append((self.x, self.y))
        return MotionResult(command.turn_deg, travelled, collided, stopped)

    def _guard_view(self) -> View:
        """The forward depth frame the motion guard checks (no RGB: nothing else reads it)."""
        depth = self.render(self.yaw_deg, self.depth_intrinsics.width)[0]
        return View(depth=depth, intrinsics=self.depth_intrinsics, height_m=self.camera_height_m)

    def pose(self) -> Pose:
        return Pose(self.x, self.y, self.yaw_deg)
