"""An episode's top-down map: the scene's navigable area seen from above, where the episode
went, and its file form beside a trace (``<trace stem>.map.npz``, docs/viewer.md).

A :class:`TopDownView` is what habitat's ``pathfinder.get_topdown_view(meters_per_pixel,
height)`` returns, with the navmesh's bounds that place it: a boolean grid whose row ``h`` and
column ``w`` say whether the navmesh is within 0.5 m (vertically) of the point
``(lower_x + w * meters_per_pixel, height, lower_z + h * meters_per_pixel)``, in habitat's frame.
An :class:`EpisodeMap` adds the episode (reference path, start, goal and its radius) and the
path the agent took, dense as the environment recorded it; the view is optional (the built-in
simulator's scene is drawn from its own file), and a map without one says why.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
import numpy.typing as npt

from .episode import Episode, Vec3, habitat_to_world
from .errors import InvalidInputError, TraceError

__all__ = ["MAP_FORMAT", "EpisodeMap", "TopDownView", "read_episode_map", "write_episode_map"]

MAP_FORMAT = "fastsmartway-map/1"
"""The map file's format, stored in it."""


@dataclass(frozen=True, slots=True, eq=False)
class TopDownView:
    """A scene's navigable area at one height, in habitat's layout (module docstring).

    Attributes:
        navigable: ``(rows, cols)`` bool, rows along habitat's +z, columns along +x.
        lower_x, lower_z: habitat's ``x`` and ``z`` of the sample of row 0, column 0 (the
            navmesh bounds' lower corner).
        meters_per_pixel: the spacing of the samples.
        height: habitat's ``y`` of the slice (the episode's start height).
    """

    navigable: npt.NDArray[np.bool_]
    lower_x: float
    lower_z: float
    meters_per_pixel: float
    height: float

    def __post_init__(self) -> None:
        grid = np.asarray(self.navigable)
        if grid.ndim != 2 or grid.dtype != np.bool_:
            raise InvalidInputError(
                f"TopDownView.navigable: expected a 2-D bool array, got {grid.dtype} {grid.shape}"
            )
        if not (np.isfinite(self.meters_per_pixel) and self.meters_per_pixel > 0):
            raise InvalidInputError(
                f"TopDownView.meters_per_pixel: expected a positive number, got "
                f"{self.meters_per_pixel!r}"
            )
        object.__setattr__(self, "navigable", np.ascontiguousarray(grid))

    @classmethod
    def from_habitat(
        cls, grid: Any, bounds: Sequence[Sequence[float]], meters_per_pixel: float, height: float
    ) -> TopDownView:
        """The view from ``get_topdown_view``'s grid and ``get_bounds()``'s two corners (either
        order: habitat starts the grid at the smaller ``x`` and ``z`` of the two)."""
        (ax, _, az), (bx, _, bz) = ([float(c) for c in corner] for corner in bounds)
        return cls(np.asarray(grid, dtype=bool), min(ax, bx), min(az, bz),
                   float(meters_per_pixel), float(height))  # fmt: skip

    def navigable_at(self, position: Sequence[float], slack: int = 1) -> bool:
        """Whether the sample nearest the habitat point ``position`` (its ``x`` and ``z``), or
        one within ``slack`` samples of it, is navigable (False outside the grid)."""
        rows, cols = self.navigable.shape
        w = round((float(position[0]) - self.lower_x) / self.meters_per_pixel)
        h = round((float(position[2]) - self.lower_z) / self.meters_per_pixel)
        h0, h1 = max(0, h - slack), min(rows, h + slack + 1)
        w0, w1 = max(0, w - slack), min(cols, w + slack + 1)
        return h0 < h1 and w0 < w1 and bool(self.navigable[h0:h1, w0:w1].any())

    def world_image(self) -> tuple[npt.NDArray[np.bool_], tuple[float, float, float, float]]:
        """The grid turned into the world frame (docs/conventions.md: ``X = -z``, ``Y = -x``),
        row 0 at the largest ``Y``, column 0 at the smallest ``X``, each sample the centre of its
        cell; and the world rectangle ``(X0, Y0, X1, Y1)`` it covers."""
        rows, cols = self.navigable.shape
        m = self.meters_per_pixel
        image = self.navigable.T[:, ::-1]  # rows: +x (world -Y); columns: -z (world +X)
        x0 = -(self.lower_z + (rows - 0.5) * m)
        x1 = -(self.lower_z - 0.5 * m)
        y0 = -(self.lower_x + (cols - 0.5) * m)
        y1 = -(self.lower_x - 0.5 * m)
        return np.ascontiguousarray(image), (x0, y0, x1, y1)


def _points(name: str, value: Any) -> tuple[Vec3, ...]:
    """``value`` as a tuple of ``(x, y, z)`` floats (habitat's frame)."""
    array = np.asarray(value, dtype=np.float64) if len(value) else np.zeros((0, 3))
    if array.ndim != 2 or array.shape[1] != 3 or not np.all(np.isfinite(array)):
        raise InvalidInputError(
            f"EpisodeMap.{name}: expected finite [x, y, z] points, got an array of shape "
            f"{array.shape}"
        )
    return tuple((float(p[0]), float(p[1]), float(p[2])) for p in array)


@dataclass(frozen=True, slots=True, eq=False)
class EpisodeMap:
    """What an episode's map shows, in habitat's frame; the attribute names are
    :class:`~fastsmartway.episode.Episode` 's, so the simulator's map draws either.

    Attributes:
        episode_id, scene_id: the episode's.
        start_position, goal_position, goal_radius, reference_path: the episode's.
        path: every position the agent passed through (the environment's dense path).
        view: the navigable area, or None (then ``why_no_view`` says why).
        step_ends: per step (the trace's record index), the index in ``path`` where it ended;
            empty when unknown (the page then joins the reported poses).
    """

    episode_id: str
    scene_id: str
    start_position: Vec3
    goal_position: Vec3
    goal_radius: float | None
    reference_path: tuple[Vec3, ...]
    path: tuple[Vec3, ...] = ()
    view: TopDownView | None = None
    why_no_view: str = ""
    step_ends: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        for name in ("start_position", "goal_position"):
            object.__setattr__(self, name, _points(name, [getattr(self, name)])[0])
        object.__setattr__(self, "reference_path", _points("reference_path", self.reference_path))
        object.__setattr__(self, "path", _points("path", self.path))
        ends = tuple(int(i) for i in self.step_ends)
        if any(not 0 <= i < len(self.path) for i in ends) or list(ends) != sorted(ends):
            raise InvalidInputError(
                f"EpisodeMap.step_ends: expected rising indices into the path of "
                f"{len(self.path)} positions, got {ends[:8]}"
            )
        object.__setattr__(self, "step_ends", ends)

    @classmethod
    def of(
        cls,
        episode: Episode,
        path: Sequence[Sequence[float]],
        view: TopDownView | None,
        why_no_view: str = "",
        endpoints: Sequence[Sequence[float]] = (),
    ) -> EpisodeMap:
        """The map of ``episode``; ``endpoints``: the position after reset and after each step
        (found in ``path`` in order, they give :attr:`step_ends`)."""
        dense = _points("path", path)
        return cls(str(episode.episode_id), episode.scene_id, episode.start_position,
                   episode.goal_position, episode.goal_radius, episode.reference_path,
                   dense, view, why_no_view, _step_ends(dense, endpoints))  # fmt: skip

    def path_after(self, step: int) -> tuple[Vec3, ...] | None:
        """The dense path up to the end of step ``step``, or None when that is not known."""
        if step >= len(self.step_ends):
            return None
        return self.path[: self.step_ends[step] + 1]

    def world_points(self) -> list[tuple[float, float]]:
        """Every point the map must show (start, goal, reference, path), in the world plane."""
        points = [self.start_position, self.goal_position, *self.reference_path, *self.path]
        return [habitat_to_world(p)[:2] for p in points]


def _step_ends(path: tuple[Vec3, ...], endpoints: Sequence[Sequence[float]]) -> tuple[int, ...]:
    """Where each step's endpoint (after the first, the start) lies in ``path``, searching on
    from the previous one; empty if one is not found (the dense path is not the steps')."""
    ends: list[int] = []
    at = 0
    for end in [tuple(float(c) for c in p) for p in endpoints][1:]:
        while at < len(path) and max(abs(a - b) for a, b in zip(path[at], end, strict=True)) > 1e-6:
            at += 1
        if at == len(path):
            return ()
        ends.append(at)
    return tuple(ends)


def write_episode_map(target: str | os.PathLike[str] | IO[bytes], episode_map: EpisodeMap) -> None:
    """Write the map as a compressed ``.npz`` (numpy arrays only: it loads without pickle)."""
    meta = {"format": MAP_FORMAT, "episode_id": episode_map.episode_id,
            "scene_id": episode_map.scene_id, "goal_radius": episode_map.goal_radius,
            "why_no_view": episode_map.why_no_view}  # fmt: skip
    arrays: dict[str, Any] = {
        "start": np.asarray(episode_map.start_position),
        "goal": np.asarray(episode_map.goal_position),
        "reference": np.asarray(episode_map.reference_path, dtype=np.float64).reshape(-1, 3),
        "path": np.asarray(episode_map.path, dtype=np.float64).reshape(-1, 3),
        "step_ends": np.asarray(episode_map.step_ends, dtype=np.int64),
    }
    view = episode_map.view
    if view is not None:
        arrays["navigable"] = view.navigable
        meta.update(lower_x=view.lower_x, lower_z=view.lower_z,
                    meters_per_pixel=view.meters_per_pixel, height=view.height)  # fmt: skip
    arrays["meta"] = np.asarray(json.dumps(meta))
    if hasattr(target, "write"):
        np.savez_compressed(target, **arrays)
        return
    buffer = io.BytesIO()  # np.savez would append ".npz" to a name without it
    np.savez_compressed(buffer, **arrays)
    Path(os.fspath(target)).write_bytes(buffer.getvalue())


MAX_MAP_BYTES = 64 * 1024 * 1024
"""The largest map file read, and the most its members may hold once decompressed."""
MAX_VIEW_CELLS = 4096 * 4096
"""The most samples a map's top-down view may have (habitat's at 0.05 m covers 200 m)."""
MAX_POINTS = 200_000
"""The most points a map's path or reference path may have."""
MAX_COORDINATE_M = 10_000.0
"""Points, bounds and radii beyond this many metres are not of a building."""

# each member, its dtype kinds and its dimensions; None: any length
_MEMBERS: dict[str, tuple[str, tuple[int | None, ...]]] = {
    "start": ("fiu", (3,)), "goal": ("fiu", (3,)), "reference": ("fiu", (None, 3)),
    "path": ("fiu", (None, 3)), "step_ends": ("iu", (None,)), "navigable": ("b", (None, None)),
    "meta": ("U", ()),
}  # fmt: skip


def _member_arrays(archive: zipfile.ZipFile) -> dict[str, npt.NDArray[Any]]:
    """Each member of a map archive, its size checked before it is decompressed and its dtype
    and shape after (no pickle, no object arrays)."""
    infos = archive.infolist()
    names = [info.filename.removesuffix(".npy") for info in infos]
    unknown = sorted(set(names) - set(_MEMBERS))
    if unknown or len(set(names)) != len(names):
        raise ValueError(f"unexpected members {unknown[:5] or 'repeated'} (a map has "
                         f"{', '.join(_MEMBERS)})")  # fmt: skip
    if sum(info.file_size for info in infos) > MAX_MAP_BYTES:
        raise ValueError(f"its members hold {sum(i.file_size for i in infos)} bytes "
                         f"decompressed, over {MAX_MAP_BYTES}")  # fmt: skip
    arrays = {}
    for info, name in zip(infos, names, strict=True):
        with archive.open(info) as member:
            array = np.lib.format.read_array(member, allow_pickle=False)
        kinds, dims = _MEMBERS[name]
        if (
            array.dtype.kind not in kinds
            or array.ndim != len(dims)
            or any(d is not None and n != d for n, d in zip(array.shape, dims, strict=True))
        ):
            raise ValueError(f"{name}: expected {len(dims)}-D of kind {kinds!r} shaped "
                             f"{dims}, got {array.dtype} {array.shape}")  # fmt: skip
        arrays[name] = array
    return arrays


def _number(meta: dict[str, Any], key: str, low: float, high: float) -> float:
    value = meta.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value <= high:
        raise ValueError(f"meta.{key}: expected a number in [{low:g}, {high:g}], got "
                         f"{str(value)[:40]}")  # fmt: skip
    return float(value)


def _checked_map(arrays: dict[str, Any]) -> EpisodeMap:
    meta = json.loads(str(arrays["meta"])) if "meta" in arrays else None
    if not isinstance(meta, dict) or meta.get("format") != MAP_FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise ValueError(f"meta: expected a JSON object of format {MAP_FORMAT}, got {got!r}")
    for key in ("start", "goal", "reference", "path"):
        if key not in arrays:
            raise ValueError(f"no {key!r} member")
        points = arrays[key]
        if len(points.reshape(-1, 3)) > MAX_POINTS:
            raise ValueError(f"{key}: {len(points)} points, over {MAX_POINTS}")
        if not np.all(np.abs(points.astype(np.float64)) <= MAX_COORDINATE_M):
            raise ValueError(f"{key}: expected finite coordinates within {MAX_COORDINATE_M:g} m")
    view = None
    if "navigable" in arrays:
        grid = arrays["navigable"]
        if grid.size > MAX_VIEW_CELLS:
            raise ValueError(f"navigable: {grid.shape} samples, over {MAX_VIEW_CELLS}")
        m = _number(meta, "meters_per_pixel", 1e-3, 10.0)
        view = TopDownView(grid, _number(meta, "lower_x", -MAX_COORDINATE_M, MAX_COORDINATE_M),
                           _number(meta, "lower_z", -MAX_COORDINATE_M, MAX_COORDINATE_M), m,
                           _number(meta, "height", -MAX_COORDINATE_M, MAX_COORDINATE_M))  # fmt: skip
    radius = None if meta.get("goal_radius") is None else _number(meta, "goal_radius", 0.0, 100.0)
    return EpisodeMap(  # its __post_init__ checks and converts the arrays
        str(meta.get("episode_id"))[:200], str(meta.get("scene_id"))[:200], arrays["start"],
        arrays["goal"], radius, arrays["reference"], arrays["path"], view,
        str(meta.get("why_no_view", ""))[:2000], arrays.get("step_ends", ()),
    )  # fmt: skip


def read_episode_map(path: str | os.PathLike[str]) -> EpisodeMap:
    """The map written by :func:`write_episode_map`, read as an untrusted file: at most
    :data:`MAX_MAP_BYTES` on disk and decompressed (each member's size is checked before it is
    decompressed), only the members a map has, each of its dtype and shape, numbers finite and
    of a building's size (:data:`MAX_COORDINATE_M`, :data:`MAX_VIEW_CELLS`, :data:`MAX_POINTS`).

    Raises:
        TraceError: the file is not such a map (naming the file and what is wrong with it).
    """
    name = os.fspath(path)
    try:
        with open(name, "rb") as file:  # else numpy says "pickled data" of any other file
            size = os.fstat(file.fileno()).st_size
            if size > MAX_MAP_BYTES:
                raise ValueError(f"{size} bytes, over the {MAX_MAP_BYTES} a map may have")
            if not zipfile.is_zipfile(file):
                raise ValueError("expected a numpy .npz archive (a zip file), got other bytes")
            file.seek(0)
            with zipfile.ZipFile(file) as archive:
                arrays = _member_arrays(archive)
        return _checked_map(arrays)
    except (OSError, ValueError, KeyError, TypeError, OverflowError, InvalidInputError,
            zipfile.BadZipFile, EOFError) as err:  # fmt: skip
        raise TraceError(f"{name}: not a {MAP_FORMAT} map file: {err}") from err
