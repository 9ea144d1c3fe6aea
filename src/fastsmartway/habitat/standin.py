"""A stand-in habitat backend built on the package's own simulator (for tests and demos).

It follows :class:`~fastsmartway.habitat.backend.HabitatBackend` call for call, in habitat's
frame, so the adapter's whole logic, the bridge protocol and the CLI run end to end where
habitat-sim cannot be installed. Scenes are procedural: ``.../proc-<seed>/proc-<seed>.glb``
loads :func:`fastsmartway.sim.generate_scene` with that seed (the files themselves are only
checked to exist, as habitat would). ``try_step`` slides along walls in 2 cm sub-steps, as
habitat's navmesh does; ``topdown_view`` copies ``getTopDownView``'s truncation and sampling.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ..episode import habitat_to_world, habitat_yaw_deg, world_to_habitat
from ..errors import InvalidInputError
from ..sim import Simulator, generate_scene

__all__ = ["SimulatorBackend"]


_GL_BANNER = (
    b"Renderer: llvmpipe (LLVM 15.0.6, 256 bits) by Mesa\n"
    b"OpenGL version: 4.5 (Core Profile) Mesa 22.3.6\n"
    b"Using optional features:\n    GL_ARB_vertex_array_object\n"
)
"""What habitat-sim's renderer prints to C stdout (fd 1) on context creation, unless the user
sets MAGNUM_LOG=quiet: the stand-in prints it too, as the real thing would."""


class SimulatorBackend:
    """The built-in simulator behind habitat's backend calls."""

    def __init__(
        self, depth_px: int = 256, rgb_px: int = 224, hfov_deg: float = 90.0, height_m: float = 1.25
    ) -> None:
        self.depth_px, self.rgb_px = int(depth_px), int(rgb_px)
        self.hfov_deg, self.height_m = float(hfov_deg), float(height_m)
        self.sim: Simulator | None = None
        self._banner_printed = False

    def _world(self) -> Simulator:
        if self.sim is None:
            raise InvalidInputError("no scene loaded: call load_scene first")
        return self.sim

    def load_scene(self, scene_path: str, navmesh_path: str) -> None:
        if not self._banner_printed:
            # as habitat-sim does when it makes its GL context: Magnum's banner on C stdout
            os.write(1, _GL_BANNER)
            self._banner_printed = True
        for path in (scene_path, navmesh_path):
            if not Path(path).is_file():
                raise FileNotFoundError(f"{path}: no such file")
        match = re.fullmatch(r"proc-(\d+)", Path(scene_path).stem)
        if match is None:
            raise InvalidInputError(
                f"{scene_path}: the stand-in loads procedural scenes named proc-<seed>.glb"
            )
        self.sim = Simulator(
            generate_scene(int(match.group(1))),
            guard=None,
            depth_size_px=self.depth_px,
            rgb_size_px=self.rgb_px,
            hfov_deg=self.hfov_deg,
            camera_height_m=self.height_m,
        )
        self.sim.place(*self._free_point(), 0.0)

    def _free_point(self) -> tuple[float, float]:
        room = self._world().scene.rooms[0]
        return room.centre

    def set_agent_state(self, position: Sequence[float], rotation: Sequence[float]) -> None:
        x, y, _ = habitat_to_world(position)
        self._world().place(x, y, habitat_yaw_deg(rotation))

    def get_agent_state(self) -> tuple[list[float], list[float]]:
        world = self._world()
        half = math.radians(world.yaw_deg) / 2.0
        return list(world.position()), [0.0, math.sin(half), 0.0, math.cos(half)]

    def render(self, yaws_deg: Sequence[float]) -> list[npt.NDArray[Any]]:
        world = self._world()
        frames: list[npt.NDArray[Any]] = []
        for view in world.observe([float(y) for y in yaws_deg]):
            assert view.depth is not None
            assert isinstance(view.rgb, np.ndarray)
            frames += [np.array(view.rgb), np.array(view.depth)]
        return frames

    def try_step(self, start: Sequence[float], end: Sequence[float]) -> list[float]:
        world = self._world()
        sx, sy, _ = habitat_to_world(start)
        ex, ey, _ = habitat_to_world(end)
        length = math.hypot(ex - sx, ey - sy)
        n = max(1, math.ceil(length / 0.02))
        dx, dy = (ex - sx) / n, (ey - sy) / n
        x, y = sx, sy
        for _ in range(n):
            # as habitat-sim's navmesh try_step: a blocked step slides along the wall (the
            # component of the motion the wall allows), it does not stop at first contact
            for mx, my in ((dx, dy), (dx, 0.0), (0.0, dy)):
                if (mx or my) and world.grid.is_free(x + mx, y + my):
                    x, y = x + mx, y + my
                    break
            else:
                break
        return list(world_to_habitat((x, y, 0.0)))

    def geodesic_distance(self, a: Sequence[float], b: Sequence[float]) -> float:
        return float(self._world().geodesic_distance(a, b))

    def topdown_view(
        self, meters_per_pixel: float, height: float
    ) -> tuple[npt.NDArray[np.bool_], list[list[float]]]:
        """As habitat's ``PathFinder::getTopDownView`` on a navmesh of the free floor (height
        0): bounds are the free cells' box; the grid has ``int(span / meters_per_pixel)`` rows
        and columns (truncated: the last part-cell is dropped), samples start at the lower
        corner and step by repeated float32 addition, and a sample is navigable when it is free
        floor within 0.5 m of ``height`` (a slice at another floor's height is empty)."""
        grid = self._world().grid
        rows, cols = np.nonzero(grid.free)
        if rows.size == 0:
            raise InvalidInputError("the scene has no navigable floor")
        res = grid.resolution_m
        wx0, wx1 = grid.x0 + cols.min() * res, grid.x0 + (cols.max() + 1) * res  # world X
        wy0, wy1 = grid.y0 + rows.min() * res, grid.y0 + (rows.max() + 1) * res  # world Y
        lower = [-wy1, 0.0, -wx1]  # habitat x = -Y, z = -X
        upper = [-wy0, 0.0, -wx0]
        step = np.float32(meters_per_pixel)
        x_res = int(np.float32(upper[0] - lower[0]) / step)
        z_res = int(np.float32(upper[2] - lower[2]) / step)

        def samples(start: float, n: int) -> npt.NDArray[np.float32]:
            steps = np.full(n, step, dtype=np.float32)
            steps[0] = np.float32(start) if n else steps[0]
            return np.add.accumulate(steps, dtype=np.float32)

        hx, hz = samples(lower[0], x_res), samples(lower[2], z_res)
        world_x, world_y = -hz[:, None].astype(np.float64), -hx[None, :].astype(np.float64)
        col = np.floor((world_x - grid.x0) / res).astype(np.int64)
        row = np.floor((world_y - grid.y0) / res).astype(np.int64)
        row, col = np.broadcast_arrays(row, col)
        inside = (row >= 0) & (row < grid.free.shape[0]) & (col >= 0) & (col < grid.free.shape[1])
        navigable = np.zeros((z_res, x_res), dtype=bool)
        if abs(float(height)) <= 0.5:
            navigable[inside] = grid.free[row[inside], col[inside]]
        return navigable, [lower, upper]

    def close(self) -> None:
        self.sim = None
