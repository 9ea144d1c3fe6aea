"""Episodes in a procedural scene: reachable start and goal, the shortest path as reference,
dense ground truth every 0.25 m, and an instruction generated from the route."""

from __future__ import annotations

import itertools
import math
import random

import numpy as np

from ..episode import Episode, world_to_habitat, yaw_to_habitat_rotation
from ..errors import InvalidInputError
from .grid import OccupancyGrid
from .instructions import compose_instruction
from .scene import Scene

__all__ = [
    "clear_line",
    "generate_episode",
    "instruction_for_route",
    "planned_points",
    "shortest_path",
]

Point = tuple[float, float]
_NEIGHBOURS = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc]


def planned_points(grid: OccupancyGrid, start: Point, goal: Point) -> list[Point]:
    """Dense world points (one per grid cell) down the grid's planning field from start to goal.

    Raises:
        InvalidInputError: the goal cannot be reached from the start.
    """
    field = grid.distance_field(*goal, planning=True)
    cell = grid.nearest_free(*start)
    if cell is None or not math.isfinite(field[cell]):
        raise InvalidInputError(f"goal {goal} is not reachable from {start}")
    rows, cols = field.shape
    cells = [cell]
    while field[cell] > 0.0:
        r, c = cell
        best = min(
            (
                (r + dr, c + dc)
                for dr, dc in _NEIGHBOURS
                if 0 <= r + dr < rows and 0 <= c + dc < cols
            ),
            key=lambda rc: field[rc],
        )
        if field[best] >= field[cell]:
            break
        cell = best
        cells.append(cell)
    return [start] + [grid.centre(*rc) for rc in cells[1:-1]] + [goal]


def shortest_path(
    grid: OccupancyGrid, start: Point, goal: Point, *, min_clearance_m: float = 0.3
) -> list[Point]:
    """The shortest path that keeps clear of obstacles (doorways and corridors through their
    middle), simplified to straight segments that keep ``min_clearance_m`` beyond the robot's
    radius wherever the planned path itself does.

    Raises:
        InvalidInputError: the goal cannot be reached from the start.
    """
    return _string_pull(grid, planned_points(grid, start, goal), min_clearance_m)


def clear_line(grid: OccupancyGrid, a: Point, b: Point, min_clearance_m: float = 0.0) -> bool:
    """Whether the robot can drive straight from a to b keeping ``min_clearance_m`` beyond its radius."""
    steps = max(2, int(math.dist(a, b) / (grid.resolution_m / 2)))
    for t in range(steps + 1):
        x = a[0] + (b[0] - a[0]) * t / steps
        y = a[1] + (b[1] - a[1]) * t / steps
        if not grid.is_free(x, y) or grid.clearance[grid.cell(x, y)] < min_clearance_m:
            return False
    return True


def _string_pull(grid: OccupancyGrid, points: list[Point], min_clearance_m: float) -> list[Point]:
    out = [points[0]]
    i = 0
    while i < len(points) - 1:
        j = len(points) - 1
        while j > i + 1 and not clear_line(grid, points[i], points[j], min_clearance_m):
            j -= 1
        out.append(points[j])
        i = j
    return out


def _resample(points: list[Point], spacing: float) -> list[Point]:
    out = [points[0]]
    carry = 0.0
    for a, b in itertools.pairwise(points):
        length = math.dist(a, b)
        t = spacing - carry
        while t <= length + 1e-9:
            out.append((a[0] + (b[0] - a[0]) * t / length, a[1] + (b[1] - a[1]) * t / length))
            t += spacing
        carry = (carry + length) % spacing
    if math.dist(out[-1], points[-1]) > 1e-6:
        out.append(points[-1])
    return out


def instruction_for_route(
    scene: Scene,
    waypoints: list[Point],
    rng: random.Random,
    *,
    start_yaw_deg: float | None = None,
) -> str:
    """An R2R-style instruction grounded in the route (:func:`~fastsmartway.sim.instructions.compose_instruction`):
    an opening turn from ``start_yaw_deg`` (none when it is None), the real turns with a
    landmark in sight nearby, the rooms in the order the path enters them, the goal's room and
    landmark."""
    if start_yaw_deg is None and len(waypoints) >= 2:
        start_yaw_deg = math.degrees(
            math.atan2(waypoints[1][1] - waypoints[0][1], waypoints[1][0] - waypoints[0][0])
        )
    return compose_instruction(scene, waypoints, start_yaw_deg or 0.0, rng).text


def generate_episode(
    scene: Scene,
    seed: int,
    *,
    min_geodesic_m: float = 5.0,
    max_geodesic_m: float = 20.0,
    grid: OccupancyGrid | None = None,
) -> Episode:
    """A reachable episode in ``scene``: start and goal in free space, geodesic distance in
    [min, max], the shortest path as reference path, ground-truth locations every 0.25 m.

    Positions are habitat coordinates (``fastsmartway.episode` (frames) and `fastsmartway.eval.r2r` (loading)`); ``episode_id`` is ``"{scene seed}-{seed}"``.

    Raises:
        InvalidInputError: no start and goal at such a distance exist after 500 draws.
    """
    grid = OccupancyGrid.from_scene(scene) if grid is None else grid
    rng = random.Random(seed)
    rows, cols = np.nonzero(grid.free)
    inside = [
        (int(r), int(c))
        for r, c in zip(rows, cols, strict=True)
        if scene.room_at(*grid.centre(int(r), int(c)))
    ]
    if len(inside) < 2:
        raise InvalidInputError("scene: not enough free space for an episode")
    for _ in range(500):
        start = grid.centre(*rng.choice(inside))
        goal = grid.centre(*rng.choice(inside))
        distance = grid.geodesic(start, goal)
        if min_geodesic_m <= distance <= max_geodesic_m:
            break
    else:
        raise InvalidInputError(
            f"scene: no start and goal {min_geodesic_m:g}-{max_geodesic_m:g} m apart found in 500 draws"
        )
    waypoints = shortest_path(grid, start, goal)
    dense = _resample(waypoints, 0.25)
    yaw = rng.uniform(-180.0, 180.0)

    def to3(p: Point) -> tuple[float, float, float]:
        return world_to_habitat((p[0], p[1], 0.0))

    return Episode(
        episode_id=f"{scene.seed}-{seed}",
        scene_id=f"procedural/{scene.seed}",
        start_position=to3(start),
        start_rotation=yaw_to_habitat_rotation(yaw),
        goal_position=to3(goal),
        goal_radius=3.0,
        reference_path=tuple(to3(p) for p in waypoints),
        instruction=instruction_for_route(scene, waypoints, rng, start_yaw_deg=yaw),
        geodesic_distance=distance,
        gt_locations=tuple(to3(p) for p in dense),
    )
