"""Procedural scenes: rooms by binary space partition, walls with doorways, furniture placed
so that it never cuts the flat in two (checked on the occupancy grid)."""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from ..errors import InvalidInputError
from .grid import OccupancyGrid
from .scene import (
    DOOR_WIDTH_M,
    FURNITURE,
    ROOM_FURNITURE,
    ROOM_TYPES,
    WALL_THICKNESS_M,
    Box,
    Room,
    Scene,
)

__all__ = ["generate_scene"]


@dataclass
class _Node:
    x0: float
    y0: float
    x1: float
    y1: float
    axis: str | None = None  # "x": a vertical wall at x = at; "y": a horizontal wall at y = at
    at: float = 0.0
    children: tuple[_Node, _Node] | None = None

    def leaves(self) -> list[_Node]:
        if self.children is None:
            return [self]
        return self.children[0].leaves() + self.children[1].leaves()


MIN_ROOM_M = 2.8


def _split(node: _Node, rng: random.Random) -> bool:
    width, height = node.x1 - node.x0, node.y1 - node.y0
    axis = "x" if width >= height else "y"
    span = width if axis == "x" else height
    if span < 2 * MIN_ROOM_M:
        axis = "y" if axis == "x" else "x"
        span = height if axis == "y" else width
        if span < 2 * MIN_ROOM_M:
            return False
    low = max(MIN_ROOM_M, 0.35 * span)
    high = min(span - MIN_ROOM_M, 0.65 * span)
    if low > high:
        return False
    at = round((node.x0 if axis == "x" else node.y0) + rng.uniform(low, high), 1)
    node.axis, node.at = axis, at
    if axis == "x":
        node.children = (_Node(node.x0, node.y0, at, node.y1), _Node(at, node.y0, node.x1, node.y1))
    else:
        node.children = (_Node(node.x0, node.y0, node.x1, at), _Node(node.x0, at, node.x1, node.y1))
    return True


def _shared(a: _Node, b: _Node, axis: str) -> tuple[float, float] | None:
    """The interval two leaves share along a split line of ``axis``."""
    if axis == "x":
        low, high = max(a.y0, b.y0), min(a.y1, b.y1)
    else:
        low, high = max(a.x0, b.x0), min(a.x1, b.x1)
    return (low, high) if high - low > 0 else None


def generate_scene(seed: int, n_rooms: int | None = None) -> Scene:
    """A procedural apartment: 3-7 typed rooms (BSP split of a rectangle), walls with one
    doorway across every split (so every room is reachable), and typed furniture along walls.

    Raises:
        InvalidInputError: ``n_rooms`` outside 3..7.
    """
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise InvalidInputError(f"seed: expected an integer, got {seed!r}")
    rng = random.Random(seed)
    n = rng.randint(3, 7) if n_rooms is None else n_rooms
    if not 3 <= n <= 7:
        raise InvalidInputError(f"n_rooms: expected 3 to 7, got {n}")
    for _attempt in range(50):
        width = round(rng.uniform(2.9 * math.sqrt(n) + 2, 3.4 * math.sqrt(n) + 4), 1)
        height = round(rng.uniform(2.6 * math.sqrt(n) + 2, 3.0 * math.sqrt(n) + 3), 1)
        root = _Node(0.0, 0.0, width, height)
        leaves = [root]
        while len(leaves) < n:
            candidates = sorted(leaves, key=lambda r: -(r.x1 - r.x0) * (r.y1 - r.y0))
            for leaf in candidates:
                if _split(leaf, rng):
                    break
            else:
                break
            leaves = root.leaves()
        if len(leaves) == n:
            break
    else:  # pragma: no cover - the sizes above always allow n rooms
        raise InvalidInputError(f"could not lay out {n} rooms")
    types = list(ROOM_TYPES)
    rng.shuffle(types)
    if n >= 5 and "hallway" not in types[:n]:
        types[rng.randrange(n)] = "hallway"
    rooms = []
    counts: dict[str, int] = {}
    for leaf, kind in zip(leaves, types[:n], strict=True):
        counts[kind] = counts.get(kind, 0) + 1
        rooms.append(
            Room(
                f"{kind} {counts[kind]}" if counts[kind] > 1 else kind,
                kind,
                leaf.x0,
                leaf.y0,
                leaf.x1,
                leaf.y1,
            )
        )
    walls, doors = _walls(root, rng)
    scene = Scene(tuple(rooms), tuple(walls), (), seed=seed, doors=tuple(doors))
    return _furnish(scene, rng)


def _walls(root: _Node, rng: random.Random) -> tuple[list[Box], list[tuple[float, float]]]:
    half = WALL_THICKNESS_M / 2.0
    x0, y0, x1, y1 = root.x0, root.y0, root.x1, root.y1
    walls = [
        Box("wall", x0 - half, y0 - half, x1 + half, y0 + half),
        Box("wall", x0 - half, y1 - half, x1 + half, y1 + half),
        Box("wall", x0 - half, y0 + half, x0 + half, y1 - half),
        Box("wall", x1 - half, y0 + half, x1 + half, y1 - half),
    ]
    doors: list[tuple[float, float]] = []

    def visit(node: _Node) -> None:
        if node.children is None:
            return
        assert node.axis is not None
        left, right = node.children[0].leaves(), node.children[1].leaves()
        options = []
        for a in left:
            for b in right:
                touching = (
                    (a.x1 == node.at == b.x0) if node.axis == "x" else (a.y1 == node.at == b.y0)
                )
                shared = _shared(a, b, node.axis) if touching else None
                if shared and shared[1] - shared[0] >= DOOR_WIDTH_M + 0.6:
                    options.append(shared)
        low, high = rng.choice(options)
        start = rng.uniform(low + 0.3, high - 0.3 - DOOR_WIDTH_M)
        end = start + DOOR_WIDTH_M
        span_lo = (node.y0 if node.axis == "x" else node.x0) + half
        span_hi = (node.y1 if node.axis == "x" else node.x1) - half
        for lo, hi in ((span_lo, start), (end, span_hi)):
            if hi - lo > 1e-6:
                if node.axis == "x":
                    walls.append(Box("wall", node.at - half, lo, node.at + half, hi))
                else:
                    walls.append(Box("wall", lo, node.at - half, hi, node.at + half))
        centre = (start + end) / 2.0
        doors.append((node.at, centre) if node.axis == "x" else (centre, node.at))
        visit(node.children[0])
        visit(node.children[1])

    visit(root)
    return walls, doors


def _furnish(scene: Scene, rng: random.Random) -> Scene:

    pieces: list[Box] = []
    for room in scene.rooms:
        wanted = list(ROOM_FURNITURE[room.type])
        rng.shuffle(wanted)
        for label in wanted[: rng.randint(max(1, len(wanted) - 1), len(wanted))]:
            piece = _place(label, room, scene, pieces, rng)
            if piece is None:
                continue
            trial = Scene(
                scene.rooms, scene.walls, (*pieces, piece), scene.seed, scene.ceiling_m, scene.doors
            )
            if OccupancyGrid.from_scene(trial).rooms_connected(trial):
                pieces.append(piece)
    return Scene(scene.rooms, scene.walls, tuple(pieces), scene.seed, scene.ceiling_m, scene.doors)


def _place(
    label: str, room: Room, scene: Scene, placed: list[Box], rng: random.Random
) -> Box | None:
    long_side, short_side, height = FURNITURE[label]
    inner = WALL_THICKNESS_M / 2.0 + 0.02
    for _ in range(30):
        side = rng.choice(("south", "north", "west", "east"))
        along_x = side in ("south", "north")
        w, d = (long_side, short_side) if rng.random() < 0.8 else (short_side, long_side)
        sx, sy = (w, d) if along_x else (d, w)
        if sx > room.x1 - room.x0 - 2 * inner - 0.9 or sy > room.y1 - room.y0 - 2 * inner - 0.9:
            continue
        if side == "south":
            x, y = rng.uniform(room.x0 + inner, room.x1 - inner - sx), room.y0 + inner
        elif side == "north":
            x, y = rng.uniform(room.x0 + inner, room.x1 - inner - sx), room.y1 - inner - sy
        elif side == "west":
            x, y = room.x0 + inner, rng.uniform(room.y0 + inner, room.y1 - inner - sy)
        else:
            x, y = room.x1 - inner - sx, rng.uniform(room.y0 + inner, room.y1 - inner - sy)
        box = Box(label, round(x, 2), round(y, 2), round(x + sx, 2), round(y + sy, 2), 0.0, height)
        near_door = any(
            box.x0 - 1.0 < dx < box.x1 + 1.0 and box.y0 - 1.0 < dy < box.y1 + 1.0
            for dx, dy in scene.doors
        )
        if near_door:
            continue
        grown = Box(label, box.x0 - 0.45, box.y0 - 0.45, box.x1 + 0.45, box.y1 + 0.45, 0.0, height)
        if any(grown.overlap_area(p) > 0 for p in placed):
            continue
        if any(box.overlap_area(w) > 0 for w in scene.walls):
            continue
        return box
    return None
