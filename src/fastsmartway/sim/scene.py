"""Procedural indoor scenes as plain data: rooms, walls with doorways, labelled furniture boxes.

Data only: :mod:`fastsmartway.sim.generate` makes scenes. A :class:`Scene` is JSON-serialisable (``to_dict`` / ``Scene.from_dict``), so a user can write one
by hand. Coordinates: the simulator's world frame, metres, x and y on the floor, z up.
"""

from __future__ import annotations

import json
import math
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
