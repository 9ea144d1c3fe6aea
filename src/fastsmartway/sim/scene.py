"""Procedural indoor scenes as plain data: rooms, walls with doorways, labelled furniture boxes.

A :class:`Scene` is JSON-serialisable (``to_dict`` / ``Scene.from_dict``), so a user can write one
by hand. Coordinates: the simulator's world frame, metres, x and y on the floor, z up.
"""

from __future__ import annotations

import json
import math
import random
from dataclasses import asdict, dataclass, field
from typing import Any

from ..errors import InvalidInputError

__all__ = [
    "FURNITURE",
    "LABELS",
    "ROOM_TYPES",
    "Box",
    "Room",
    "Scene",
    "SceneError",
    "generate_scene",
]

ROOM_TYPES = ("bedroom", "kitchen", "living room", "bathroom", "hallway", "office", "dining room")
WALL_HEIGHT_M = 2.5
WALL_THICKNESS_M = 0.1
DOOR_WIDTH_M = 1.0

# label -> (footprint long side, short side, height) in metres
FURNITURE: dict[str, tuple[float, float, float]] = {
    "bed": (2.0, 1.5, 0.6),
    "sofa": (2.0, 0.9, 0.85),
    "table": (1.4, 0.8, 0.75),
    "chair": (0.5, 0.5, 0.9),
    "fridge": (0.8, 0.7, 1.9),
    "sink": (0.8, 0.55, 0.9),
    "toilet": (0.7, 0.45, 0.8),
    "desk": (1.4, 0.7, 0.75),
    "tv": (1.2, 0.35, 1.3),
    "shelf": (1.0, 0.4, 1.8),
    "plant": (0.45, 0.45, 1.1),
    "bathtub": (1.7, 0.75, 0.6),
    "oven": (0.7, 0.65, 0.9),
    "armchair": (0.85, 0.85, 0.9),
    "wardrobe": (1.2, 0.6, 2.0),
}
ROOM_FURNITURE: dict[str, tuple[str, ...]] = {
    "bedroom": ("bed", "wardrobe", "plant", "desk"),
    "kitchen": ("fridge", "oven", "sink", "table"),
    "living room": ("sofa", "tv", "armchair", "plant"),
    "bathroom": ("toilet", "bathtub", "sink"),
    "hallway": ("plant", "shelf"),
    "office": ("desk", "chair", "shelf"),
    "dining room": ("table", "chair", "plant", "shelf"),
}
# render labels: 0 floor, 1 wall, 2 ceiling, then one per furniture type
LABELS: tuple[str, ...] = ("floor", "wall", "ceiling", *FURNITURE)


MAX_SIDE_M = 100.0
"""The largest scene extent the simulator takes (its occupancy grid is 5 cm)."""
MAX_BOXES = 5000
"""The most walls and furniture a scene may hold."""
MAX_ROOMS = 500
MAX_JSON_CHARS = 16 * 1024 * 1024


def _first_overlap(boxes: list[Box]) -> tuple[int, int] | None:
    """Two boxes whose footprints overlap (area > 1e-6 m^2), or None. O(n log n).

    A sweep along x: the boxes crossing the sweep line are kept sorted by y;
    in a scene without overlaps they have disjoint y-intervals, so a new box
    can only overlap its neighbours in that order (checked), and the first
    overlap found is reported.
    """
    import bisect
    import heapq

    order = sorted(range(len(boxes)), key=lambda i: boxes[i].x0)
    active: list[tuple[float, int]] = []  # (y0, index), sorted
    ending: list[tuple[float, int]] = []  # heap of (x1, index)
    for i in order:
        box = boxes[i]
        while ending and ending[0][0] <= box.x0 + 1e-12:
            _, j = heapq.heappop(ending)
            active.remove((boxes[j].y0, j))
        position = bisect.bisect_left(active, (box.y0, i))
        for k in (position - 1, position):
            if 0 <= k < len(active):
                j = active[k][1]
                if box.overlap_area(boxes[j]) > 1e-6:
                    return (j, i)
        # a box overlapping a farther one also overlaps a neighbour of it: the active
        # intervals are disjoint, so checking the two neighbours suffices
        for k in range(position, len(active)):
            j = active[k][1]
            if boxes[j].y0 >= box.y1:
                break
            if box.overlap_area(boxes[j]) > 1e-6:
                return (j, i)
        active.insert(position, (box.y0, i))
        heapq.heappush(ending, (box.x1, i))
    return None


class SceneError(InvalidInputError):
    """Bad scene data: overlapping walls, furniture outside its room or inside a wall, ..."""


@dataclass(frozen=True, slots=True)
class Box:
    """An axis-aligned box: ``x0 < x1``, ``y0 < y1``, ``z0 < z1`` (metres), with a label."""

    label: str
    x0: float
    y0: float
    x1: float
    y1: float
    z0: float = 0.0
    z1: float = WALL_HEIGHT_M

    def __post_init__(self) -> None:
        values = (self.x0, self.y0, self.x1, self.y1, self.z0, self.z1)
        if not isinstance(self.label, str) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            for v in values
        ):
            raise SceneError(f"box {self.label!r}: expected finite coordinates, got {values}")
        if not (self.x0 < self.x1 and self.y0 < self.y1 and self.z0 < self.z1):
            raise SceneError(
                f"box {self.label!r}: expected x0 < x1, y0 < y1, z0 < z1, got {values}"
            )
        if self.label not in LABELS:
            raise SceneError(
                f"box {self.label!r}: unknown label; expected one of {', '.join(LABELS[1:])}"
            )

    @property
    def centre(self) -> tuple[float, float]:
        return ((self.x0 + self.x1) / 2.0, (self.y0 + self.y1) / 2.0)

    def overlap_area(self, other: Box) -> float:
        dx = min(self.x1, other.x1) - max(self.x0, other.x0)
        dy = min(self.y1, other.y1) - max(self.y0, other.y0)
        return dx * dy if dx > 0 and dy > 0 else 0.0


@dataclass(frozen=True, slots=True)
class Room:
    """A named, typed rectangle of floor."""

    name: str
    type: str
    x0: float
    y0: float
    x1: float
    y1: float

    def __post_init__(self) -> None:
        values = (self.x0, self.y0, self.x1, self.y1)
        if not isinstance(self.name, str) or not isinstance(self.type, str):
            raise SceneError(f"room {self.name!r}: expected a str name and type")
        if not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            for v in values
        ):
            raise SceneError(f"room {self.name!r}: expected finite coordinates, got {values}")

    def contains(self, x: float, y: float, margin: float = 0.0) -> bool:
        return (
            self.x0 + margin <= x <= self.x1 - margin and self.y0 + margin <= y <= self.y1 - margin
        )

    @property
    def centre(self) -> tuple[float, float]:
        return ((self.x0 + self.x1) / 2.0, (self.y0 + self.y1) / 2.0)


@dataclass(frozen=True)
class Scene:
    """Rooms, walls and furniture. Validated on construction.

    Raises:
        SceneError: overlapping walls, furniture overlapping a wall or another
            piece, furniture outside every room, rooms outside the bounds.
    """

    rooms: tuple[Room, ...]
    walls: tuple[Box, ...]
    furniture: tuple[Box, ...]
    seed: int | None = None
    ceiling_m: float = WALL_HEIGHT_M
    doors: tuple[tuple[float, float], ...] = field(default=())

    def __post_init__(self) -> None:
        object.__setattr__(self, "rooms", tuple(self.rooms))
        object.__setattr__(self, "walls", tuple(self.walls))
        object.__setattr__(self, "furniture", tuple(self.furniture))
        object.__setattr__(self, "doors", tuple(tuple(d) for d in self.doors))
        if not self.rooms:
            raise SceneError("rooms: expected at least one room")
        for name, items, kind in (
            ("rooms", self.rooms, Room),
            ("walls", self.walls, Box),
            ("furniture", self.furniture, Box),
        ):
            for i, item in enumerate(items):
                if not isinstance(item, kind):
                    raise SceneError(f"{name}[{i}]: expected a {kind.__name__}, got {item!r:.60}")
        if len(self.rooms) > MAX_ROOMS or len(self.walls) + len(self.furniture) > MAX_BOXES:
            raise SceneError(
                f"scene: {len(self.rooms)} rooms and {len(self.walls) + len(self.furniture)} boxes; "
                f"the simulator takes at most {MAX_ROOMS} rooms and {MAX_BOXES} boxes"
            )
        x0, y0, x1, y1 = self.bounds
        if max(x1 - x0, y1 - y0) > MAX_SIDE_M:
            raise SceneError(
                f"scene: {max(x1 - x0, y1 - y0):.0f} m across; the simulator's grid takes at most "
                f"{MAX_SIDE_M:g} m"
            )
        if not (isinstance(self.ceiling_m, (int, float)) and 0.0 < self.ceiling_m <= 20.0):
            raise SceneError(
                f"ceiling_m: expected a height in (0, 20] metres, got {self.ceiling_m!r}"
            )
        for room in self.rooms:
            if room.type not in ROOM_TYPES:
                raise SceneError(
                    f"room {room.name!r}: unknown type {room.type!r}; expected one of {ROOM_TYPES}"
                )
            if not (room.x0 < room.x1 and room.y0 < room.y1):
                raise SceneError(f"room {room.name!r}: expected x0 < x1 and y0 < y1")
        for i, a in enumerate(self.walls):
            if a.label != "wall":
                raise SceneError(f"walls[{i}]: expected label 'wall', got {a.label!r}")
        for i, piece in enumerate(self.furniture):
            if piece.label in ("floor", "wall", "ceiling"):
                raise SceneError(f"furniture[{i}]: {piece.label!r} is not furniture")
            if not any(r.contains(*piece.centre) for r in self.rooms):
                raise SceneError(f"furniture[{i}] ({piece.label}): its centre is in no room")
        clash = _first_overlap([*self.walls, *self.furniture])
        if clash is not None:
            names = [f"walls[{i}]" for i in range(len(self.walls))] + [
                f"furniture[{i}] ({f.label})" for i, f in enumerate(self.furniture)
            ]
            first, second = sorted(clash)
            raise SceneError(f"{names[first]} and {names[second]} overlap")

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        boxes = list(self.walls) + list(self.furniture)
        xs = [r.x0 for r in self.rooms] + [b.x0 for b in boxes]
        ys = [r.y0 for r in self.rooms] + [b.y0 for b in boxes]
        xe = [r.x1 for r in self.rooms] + [b.x1 for b in boxes]
        ye = [r.y1 for r in self.rooms] + [b.y1 for b in boxes]
        return (min(xs), min(ys), max(xe), max(ye))

    def room_at(self, x: float, y: float) -> Room | None:
        for room in self.rooms:
            if room.contains(x, y):
                return room
        return None

    def to_dict(self) -> dict[str, Any]:
        return {
            "seed": self.seed,
            "ceiling_m": self.ceiling_m,
            "rooms": [asdict(r) for r in self.rooms],
            "walls": [asdict(w) for w in self.walls],
            "furniture": [asdict(f) for f in self.furniture],
            "doors": [list(d) for d in self.doors],
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Scene:
        """A scene from :meth:`to_dict`'s data (or a hand-written equivalent).

        Raises:
            SceneError: missing keys or bad values.
        """
        try:
            return cls(
                rooms=tuple(Room(**r) for r in data["rooms"]),
                walls=tuple(Box(**w) for w in data["walls"]),
                furniture=tuple(Box(**f) for f in data.get("furniture", ())),
                seed=data.get("seed"),
                ceiling_m=float(data.get("ceiling_m", WALL_HEIGHT_M)),
                doors=tuple(tuple(d) for d in data.get("doors", ())),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            if isinstance(err, SceneError):
                raise
            raise SceneError(f"scene data: {type(err).__name__}: {err}") from err

    @classmethod
    def from_json(cls, text: str) -> Scene:
        """A scene from :meth:`to_json`'s text.

        Raises:
            SceneError: not JSON, too large, or bad scene data.
        """
        if not isinstance(text, str):
            raise SceneError(f"scene JSON: expected text, got {type(text).__name__}")
        if len(text) > MAX_JSON_CHARS:
            raise SceneError(f"scene JSON: {len(text)} characters, over the {MAX_JSON_CHARS} limit")
        try:
            data = json.loads(text)
        except (ValueError, RecursionError) as err:
            raise SceneError(f"scene JSON: not valid JSON: {err}") from None
        if not isinstance(data, dict):
            raise SceneError(f"scene JSON: expected an object, got {type(data).__name__}")
        return cls.from_dict(data)


# ----------------------------------------------------------------------------- generation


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
    from .grid import OccupancyGrid  # the grid checks that furniture never cuts the flat in two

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
