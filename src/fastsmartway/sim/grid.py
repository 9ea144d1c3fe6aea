"""The occupancy grid of a scene (inflated by the robot's radius) and geodesic distances on it."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from . import _kernels

if TYPE_CHECKING:
    from .scene import Scene

__all__ = ["OccupancyGrid"]


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """``free[row, col]`` is True where the robot's centre may be.

    Cell ``(row, col)`` covers ``x in [x0 + col * res, x0 + (col + 1) * res)`` and the same in y
    with ``row``. A cell is blocked when its centre is closer than ``robot_radius_m`` to a wall
    or a piece of furniture, or outside every room.
    """

    free: npt.NDArray[np.bool_]
    x0: float
    y0: float
    resolution_m: float
    robot_radius_m: float
    _fields: dict[tuple[int, int, bool], npt.NDArray[np.float64]] = field(
        default_factory=dict, repr=False
    )

    @classmethod
    def from_scene(
        cls, scene: Scene, resolution_m: float = 0.05, robot_radius_m: float = 0.18
    ) -> OccupancyGrid:
        bx0, by0, bx1, by1 = scene.bounds
        x0, y0 = bx0 - 0.5, by0 - 0.5
        cols = math.ceil((bx1 + 0.5 - x0) / resolution_m)
        rows = math.ceil((by1 + 0.5 - y0) / resolution_m)
        xs = x0 + (np.arange(cols) + 0.5) * resolution_m
        ys = y0 + (np.arange(rows) + 0.5) * resolution_m
        inside = np.zeros((rows, cols), dtype=bool)
        for room in scene.rooms:
            inside[np.ix_((ys >= room.y0) & (ys <= room.y1), (xs >= room.x0) & (xs <= room.x1))] = (
                True
            )
        blocked = ~inside
        for box in (*scene.walls, *scene.furniture):
            c0 = max(0, int((box.x0 - robot_radius_m - x0) / resolution_m) - 1)
            c1 = min(cols, int((box.x1 + robot_radius_m - x0) / resolution_m) + 2)
            r0 = max(0, int((box.y0 - robot_radius_m - y0) / resolution_m) - 1)
            r1 = min(rows, int((box.y1 + robot_radius_m - y0) / resolution_m) + 2)
            if c0 >= c1 or r0 >= r1:
                continue
            gx = xs[c0:c1][None, :]
            gy = ys[r0:r1][:, None]
            dx = np.maximum(np.maximum(box.x0 - gx, 0.0), gx - box.x1)
            dy = np.maximum(np.maximum(box.y0 - gy, 0.0), gy - box.y1)
            blocked[r0:r1, c0:c1] |= np.hypot(dx, dy) < robot_radius_m
        return cls(~blocked, x0, y0, resolution_m, robot_radius_m)

    @property
    def shape(self) -> tuple[int, int]:
        rows, cols = self.free.shape
        return rows, cols

    def cell(self, x: float, y: float) -> tuple[int, int]:
        """The (row, col) holding world point (x, y), clipped to the grid."""
        rows, cols = self.free.shape
        col = min(cols - 1, max(0, int((x - self.x0) / self.resolution_m)))
        row = min(rows - 1, max(0, int((y - self.y0) / self.resolution_m)))
        return row, col

    def centre(self, row: int, col: int) -> tuple[float, float]:
        return (
            self.x0 + (col + 0.5) * self.resolution_m,
            self.y0 + (row + 0.5) * self.resolution_m,
        )

    def is_free(self, x: float, y: float) -> bool:
        rows, cols = self.free.shape
        col = math.floor((x - self.x0) / self.resolution_m)
        row = math.floor((y - self.y0) / self.resolution_m)
        return 0 <= row < rows and 0 <= col < cols and bool(self.free[row, col])

    def nearest_free(self, x: float, y: float, max_m: float = 1.0) -> tuple[int, int] | None:
        """The free cell nearest (x, y) within ``max_m``; None if there is none."""
        row, col = self.cell(x, y)
        if self.free[row, col]:
            return row, col
        reach = int(max_m / self.resolution_m)
        rows, cols = self.free.shape
        r0, r1 = max(0, row - reach), min(rows, row + reach + 1)
        c0, c1 = max(0, col - reach), min(cols, col + reach + 1)
        window = self.free[r0:r1, c0:c1]
        if not window.any():
            return None
        rr, cc = np.nonzero(window)
        k = int(np.argmin((rr + r0 - row) ** 2 + (cc + c0 - col) ** 2))
        return int(rr[k] + r0), int(cc[k] + c0)

    def distance_field(
        self, x: float, y: float, *, planning: bool = False
    ) -> npt.NDArray[np.float64]:
        """Geodesic metres from (x, y) to every cell (inf where unreachable); cached per cell.

        With ``planning``, steps near obstacles cost more (see :attr:`planning_weight`): the
        field's descent keeps to the middle of doorways and corridors. It is not a distance.
        """
        start = self.nearest_free(x, y)
        if start is None:
            return np.full(self.free.shape, np.inf)
        key = (start[0], start[1], planning)
        cached = self._fields.get(key)
        if cached is None:
            weight = self.planning_weight if planning else self._ones
            cached = _kernels.dijkstra(self.free, start[0], start[1], self.resolution_m, weight)
            cached.flags.writeable = False
            if len(self._fields) > 64:
                self._fields.clear()
            self._fields[key] = cached
        return cached

    @functools.cached_property
    def _ones(self) -> npt.NDArray[np.float64]:
        return np.ones(self.free.shape)

    @functools.cached_property
    def clearance(self) -> npt.NDArray[np.float64]:
        """Metres from every cell to the nearest blocked cell (0 on blocked cells)."""
        values: npt.NDArray[np.float64] = _kernels.clearance(self.free, self.resolution_m)
        return values

    @functools.cached_property
    def planning_weight(self) -> npt.NDArray[np.float64]:
        """Step cost factor: 1 with 0.6 m of clearance or more, up to 6 right at the boundary."""
        shortfall = np.clip((0.6 - self.clearance) / 0.6, 0.0, 1.0)
        return 1.0 + 5.0 * shortfall

    def geodesic(self, a: tuple[float, float], b: tuple[float, float]) -> float:
        """Shortest walkable distance between two world points (inf when none)."""
        target = self.nearest_free(*a)
        if target is None:
            return math.inf
        return float(self.distance_field(*b)[target])

    @functools.cached_property
    def _components(self) -> npt.NDArray[np.int64]:
        labels: npt.NDArray[np.int64] = _kernels.components(self.free)
        return labels

    def rooms_connected(self, scene: Scene) -> bool:
        """Whether one connected free region touches every room."""
        labels = self._components
        seen = None
        for room in scene.rooms:
            r0, c0 = self.cell(room.x0, room.y0)
            r1, c1 = self.cell(room.x1, room.y1)
            ids = set(np.unique(labels[r0 : r1 + 1, c0 : c1 + 1]).tolist()) - {-1}
            seen = ids if seen is None else seen & ids
            if not seen:
                return False
        return True
