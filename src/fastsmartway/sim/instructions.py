"""Instructions grounded in the route: what the path shows where it shows it (docs/simulator.md,
"Instructions").

The route is analysed first (:func:`route_facts`): the opening turn from the start heading, the
real turns of the reference path (small heading changes dropped, turns close together merged),
the rooms in the order the path enters them, the landmarks a reader can see near each turn and
near the goal. Sentences are then written from those facts in R2R's manner, each from a
different form where the route allows, with the phrases a reader (and the test suite, and
:class:`~fastsmartway.sim.FollowerMLLM`) can parse.
"""

from __future__ import annotations

import itertools
import math
import random
from collections.abc import Sequence
from dataclasses import dataclass, field

from ..camera import wrap_deg
from .scene import Box, Room, Scene

__all__ = [
    "EPISODE_GENERATOR",
    "MIN_TURN_DEG",
    "ROOM_SYNONYMS",
    "SYNONYMS",
    "Clause",
    "Instruction",
    "RouteFacts",
    "Turn",
    "compose_instruction",
    "route_facts",
    "sees",
    "simplify",
]

EPISODE_GENERATOR = "fastsmartway-episodes/2"
"""The version of the episode generator: start, goal and heading draws and the instruction
writer. Version 1 (before 0.9) wrote ungrounded instructions; a seed gives the same start and
goal in both."""

MIN_TURN_DEG = 30.0
"""A heading change smaller than this is not a turn."""
MERGE_WITHIN_M = 1.0
"""Turns within this distance of a first one along the path are one turn with it (a jog
through a doorway cancels out)."""
TURN_LANDMARK_M = 2.0
"""A turn's landmark is at most this far from where the turn happens (footprint distance)."""
GOAL_LANDMARK_M = 1.5
"""The goal's landmark is at most this far from the goal."""
MIN_ROOM_VISIT_M = 0.5
"""A room the path crosses for less than this is not named."""

SYNONYMS: dict[str, tuple[str, ...]] = {
    "sofa": ("couch",),
    "fridge": ("refrigerator",),
    "tv": ("television",),
    "bathtub": ("tub",),
    "plant": ("potted plant",),
    "shelf": ("bookshelf",),
    "armchair": ("easy chair",),
    "oven": ("stove",),
}
"""Common names a furniture category is also called by (a reader maps them back)."""
ROOM_SYNONYMS: dict[str, tuple[str, ...]] = {
    "hallway": ("hall", "corridor"),
    "living room": ("lounge",),
    "office": ("study",),
}
"""Common names a room type is also called by."""

Point = tuple[float, float]


@dataclass(frozen=True, slots=True)
class Turn:
    """A turn of the route: where (metres along the path and the point), by how much (degrees,
    counter-clockwise positive: left)."""

    along_m: float
    point: Point
    angle_deg: float

    @property
    def side(self) -> str:
        return "left" if self.angle_deg > 0 else "right"


@dataclass(frozen=True, slots=True)
class RoomVisit:
    """A stretch of the path inside one room."""

    room: Room
    start_m: float
    end_m: float


@dataclass(frozen=True)
class RouteFacts:
    """What the route shows: its opening turn (None: the start heading is already the route's),
    its turns, the rooms it passes through in order, the goal's room and landmark."""

    opening_deg: float | None
    turns: tuple[Turn, ...]
    visits: tuple[RoomVisit, ...]
    goal_room: Room | None
    goal_landmark: Box | None
    length_m: float
    start: Point = (0.0, 0.0)


@dataclass(frozen=True, slots=True)
class Clause:
    """One sentence of an instruction with the facts it states: a turn (``None`` for none), the
    landmark it names with the point it is seen from, the rooms it names, whether it is the
    goal clause."""

    text: str
    turn: Turn | None = None
    landmark: Box | None = None
    seen_from: Point | None = None
    rooms: tuple[str, ...] = ()
    goal: bool = False
    opening: bool = False


@dataclass(frozen=True)
class Instruction:
    """An instruction's text and its clauses, in route order."""

    clauses: tuple[Clause, ...]
    facts: RouteFacts = field(repr=False)

    @property
    def text(self) -> str:
        return " ".join(c.text for c in self.clauses)


def _heading(a: Point, b: Point) -> float:
    return math.degrees(math.atan2(b[1] - a[1], b[0] - a[0]))


def _turns(waypoints: Sequence[Point]) -> list[Turn]:
    """Heading changes at the interior waypoints, those closer than ``MERGE_WITHIN_M`` merged
    (a jog through a doorway cancels out), the small ones dropped."""
    raw: list[Turn] = []
    along = 0.0
    for k in range(1, len(waypoints) - 1):
        along += math.dist(waypoints[k - 1], waypoints[k])
        change = wrap_deg(
            _heading(waypoints[k], waypoints[k + 1]) - _heading(waypoints[k - 1], waypoints[k])
        )
        raw.append(Turn(along, waypoints[k], change))
    groups: list[list[Turn]] = []
    for turn in raw:
        if groups and turn.along_m - groups[-1][0].along_m < MERGE_WITHIN_M:
            groups[-1].append(turn)
        else:
            groups.append([turn])
    out = []
    for group in groups:
        total = sum(t.angle_deg for t in group)
        if abs(total) >= MIN_TURN_DEG:  # placed halfway between its first and last bend
            along = (group[0].along_m + group[-1].along_m) / 2.0
            out.append(Turn(along, _point_at(waypoints, along), max(-180.0, min(180.0, total))))
    return out


def simplify(points: Sequence[Point], tolerance_m: float = 0.25) -> list[Point]:
    """The polyline with the points that stray less than ``tolerance_m`` from a straight line
    dropped (Douglas-Peucker): the wiggles of a planned path near its ends are not turns."""
    pts = [tuple(p) for p in points]
    if len(pts) <= 2:
        return pts  # type: ignore[return-value]
    keep = [False] * len(pts)
    keep[0] = keep[-1] = True
    stack = [(0, len(pts) - 1)]
    while stack:
        i, j = stack.pop()
        (ax, ay), (bx, by) = pts[i], pts[j]
        length = math.hypot(bx - ax, by - ay) or 1e-12
        worst, at = 0.0, -1
        for k in range(i + 1, j):
            px, py = pts[k]
            d = abs((bx - ax) * (ay - py) - (ax - px) * (by - ay)) / length
            if d > worst:
                worst, at = d, k
        if worst > tolerance_m:
            keep[at] = True
            stack += [(i, at), (at, j)]
    return [p for p, kept in zip(pts, keep, strict=True) if kept]  # type: ignore[misc]


def _point_at(points: Sequence[Point], along_m: float) -> Point:
    walked = 0.0
    for a, b in itertools.pairwise(points):
        length = math.dist(a, b)
        if length > 0.0 and walked + length >= along_m:
            t = (along_m - walked) / length
            return (a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t)
        walked += length
    return tuple(points[-1])  # type: ignore[return-value]


def _samples(waypoints: Sequence[Point], spacing: float) -> list[tuple[float, Point]]:
    """Points every ``spacing`` metres along the polyline with their distance along it."""
    out: list[tuple[float, Point]] = []
    along = 0.0
    for a, b in itertools.pairwise(waypoints):
        length = math.dist(a, b)
        count = max(1, int(length / spacing))
        for k in range(count):
            t = k / count
            out.append((along + t * length, (a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t)))
        along += length
    out.append((along, tuple(waypoints[-1])))  # type: ignore[arg-type]
    return out


def _visits(scene: Scene, waypoints: Sequence[Point]) -> list[RoomVisit]:
    """The rooms along the path in order, each stretch shorter than ``MIN_ROOM_VISIT_M``
    dropped (a corner cut), neighbours of the same room then joined."""
    stretches: list[RoomVisit] = []
    for along, point in _samples(waypoints, 0.1):
        room = scene.room_at(*point)
        if room is None:
            continue
        if stretches and stretches[-1].room is room:
            stretches[-1] = RoomVisit(room, stretches[-1].start_m, along)
        else:
            stretches.append(RoomVisit(room, along, along))
    kept: list[RoomVisit] = []
    for visit in stretches:
        if visit.end_m - visit.start_m < MIN_ROOM_VISIT_M and visit is not stretches[-1]:
            continue
        if kept and kept[-1].room is visit.room:
            kept[-1] = RoomVisit(visit.room, kept[-1].start_m, visit.end_m)
        else:
            kept.append(visit)
    return kept


def _footprint_point(piece: Box, point: Point) -> Point:
    return (min(max(point[0], piece.x0), piece.x1), min(max(point[1], piece.y0), piece.y1))


def sees(scene: Scene, point: Point, piece: Box) -> bool:
    """Whether a piece of furniture is in sight from ``point``: no wall crosses the straight
    line to the nearest point of its footprint (sampled every 5 cm)."""
    target = _footprint_point(piece, point)
    steps = max(2, int(math.dist(point, target) / 0.05))
    for k in range(1, steps):
        x = point[0] + (target[0] - point[0]) * k / steps
        y = point[1] + (target[1] - point[1]) * k / steps
        if any(w.x0 <= x <= w.x1 and w.y0 <= y <= w.y1 for w in scene.walls):
            return False
    return True


def _distance(piece: Box, point: Point) -> float:
    return math.dist(point, _footprint_point(piece, point))


def _landmark(
    scene: Scene, point: Point, room: Room | None, within_m: float, used: dict[str, int]
) -> Box | None:
    """The nearest furniture of ``room`` within ``within_m`` of ``point`` and in sight of it,
    whose label is named fewer than twice so far."""
    if room is None:
        return None
    candidates = [
        piece
        for piece in scene.furniture
        if room.contains(*piece.centre)
        and _distance(piece, point) <= within_m
        and used.get(piece.label, 0) < 2
        and sees(scene, point, piece)
    ]
    return min(candidates, key=lambda p: _distance(p, point), default=None)


def route_facts(scene: Scene, waypoints: Sequence[Point], start_yaw_deg: float) -> RouteFacts:
    """The facts an instruction may state about a route (waypoints in the world frame, the
    robot's start heading in degrees, counter-clockwise from +x)."""
    points = [tuple(p) for p in waypoints]
    route = simplify(points)  # type: ignore[arg-type]
    opening = None
    if len(route) >= 2:  # the heading the robot first drives: toward the point 1 m on
        change = wrap_deg(_heading(points[0], _point_at(points, 1.0)) - start_yaw_deg)  # type: ignore[arg-type]
        opening = change if abs(change) >= MIN_TURN_DEG else None
    goal = points[-1]
    goal_room = scene.room_at(*goal)
    length = sum(math.dist(a, b) for a, b in itertools.pairwise(points))
    return RouteFacts(
        opening,
        tuple(_turns(route)),
        tuple(_visits(scene, points)),  # type: ignore[arg-type]
        goal_room,
        _landmark(scene, goal, goal_room, GOAL_LANDMARK_M, {}),  # type: ignore[arg-type]
        length,
        points[0],  # type: ignore[arg-type]
    )


# -- writing ------------------------------------------------------------------------------


def turn_phrase(angle_deg: float, rng: random.Random) -> str:
    """A lower-case turn phrase for a signed turn: slight below 60 degrees, sharp from 130,
    around from 165."""
    side = "left" if angle_deg > 0 else "right"
    size = abs(angle_deg)
    if size >= 165.0:
        return "turn around"
    if size >= 130.0:
        return rng.choice((f"turn sharply {side}", f"turn sharply to the {side}"))
    if size < 60.0:
        return rng.choice((f"turn slightly {side}", f"bear {side}", f"veer {side}"))
    return rng.choice((f"turn {side}", f"take a {side}", f"make a {side}", f"turn {side}"))


class _Writer:
    """Chooses names and sentence forms: a form is used at most once per instruction while
    another one fits, names take a synonym now and then, a label is named at most twice."""

    def __init__(self, rng: random.Random) -> None:
        self.rng = rng
        self.used_forms: set[str] = set()
        self.used_labels: dict[str, int] = {}

    def form(self, forms: Sequence[str], **values: str) -> str:
        fresh = [f for f in forms if f not in self.used_forms] or list(forms)
        chosen = self.rng.choice(fresh)
        self.used_forms.add(chosen)
        text = chosen.format(**values)
        return text[0].upper() + text[1:]

    def room(self, room: Room) -> str:
        names = (room.type, *ROOM_SYNONYMS.get(room.type, ()))
        return names[0] if self.rng.random() < 0.7 else self.rng.choice(names[1:] or names)

    def thing(self, piece: Box, room: Room | None, tie: bool) -> str:
        self.used_labels[piece.label] = self.used_labels.get(piece.label, 0) + 1
        names = (piece.label, *SYNONYMS.get(piece.label, ()))
        name = names[0] if self.rng.random() < 0.7 else self.rng.choice(names[1:] or names)
        return f"the {name} in the {self.room(room)}" if tie and room is not None else f"the {name}"


_OPEN_TURN = ("{turn}.", "{turn} and walk forward.", "First {turn}.", "To begin, {turn}.")
_OPEN_STRAIGHT = ("Walk forward.", "Go straight ahead.", "Head straight.", "Walk straight ahead.")
_OPEN_ROOM = ("Walk straight through the {room}.", "Head forward across the {room}.")
_ENTER = (
    "walk out of the {left} into the {room}.", "leave the {left} and go into the {room}.",
    "exit the {left} and enter the {room}.", "go through the doorway into the {room}.",
    "continue into the {room}.", "head into the {room}.", "walk out of the {left} and into the {room}.",
)  # fmt: skip
_ENTER_TURN = (
    "walk into the {room} and {turn}{at}.", "enter the {room}, then {turn}{at}.",
    "leave the {left}; in the {room}, {turn}{at}.", "once in the {room}, {turn}{at}.",
)  # fmt: skip
_TURN_AT = (
    "{turn} at {thing}.", "{turn} near {thing}.", "when you reach {thing}, {turn}.",
    "{turn} once you get to {thing}.", "walk to {thing} and {turn}.", "{turn} by {thing}.",
    "go up to {thing} and {turn} there.",
)  # fmt: skip
_TURN_BARE = ("{turn}.", "then {turn}.", "after that, {turn}.", "{turn} and keep walking.")
_GOAL_AT = (
    "stop next to {thing} in the {room}.", "wait by {thing} in the {room}.",
    "stop in the {room} near {thing}.", "wait in the {room} beside {thing}.",
    "stop once you reach {thing} in the {room}.", "wait in the {room} next to {thing}.",
)  # fmt: skip
_GOAL_ROOM = ("stop in the {room}.", "wait in the {room}.", "stop when you are in the {room}.",
              "stop there, in the {room}.")  # fmt: skip


def _room_at_along(facts: RouteFacts, along: float) -> Room | None:
    for visit in facts.visits:
        if visit.start_m - 0.05 <= along <= visit.end_m + 0.05:
            return visit.room
    return None


def compose_instruction(
    scene: Scene, waypoints: Sequence[Point], start_yaw_deg: float, rng: random.Random
) -> Instruction:
    """An instruction for the route, clause by clause, in route order (docs/simulator.md,
    "Instructions")."""
    facts = route_facts(scene, waypoints, start_yaw_deg)
    writer = _Writer(rng)
    clauses: list[Clause] = [_opening(facts, writer)]
    events: list[tuple[float, Turn | tuple[RoomVisit, RoomVisit]]] = [
        (v.start_m, (u, v)) for u, v in itertools.pairwise(facts.visits)
    ]
    events += [(t.along_m, t) for t in facts.turns]
    events.sort(key=lambda e: (e[0], isinstance(e[1], Turn)))  # an entry before a turn there
    k = 0
    while k < len(events):
        along, item = events[k]
        k += 1
        if isinstance(item, Turn):
            clauses.append(_turn_clause(scene, facts, writer, item, None))
            continue
        left, visit = item
        after = events[k][1] if k < len(events) else None
        if isinstance(after, Turn) and after.along_m - along <= 1.5:  # entering, then turning
            clauses.append(_turn_clause(scene, facts, writer, after, (left.room, visit.room)))
            k += 1
            continue
        text = writer.form(_ENTER, left=writer.room(left.room), room=writer.room(visit.room))
        clauses.append(Clause(text, rooms=(left.room.type, visit.room.type)))
    clauses.append(_goal_clause(facts, writer, waypoints[-1]))
    return Instruction(tuple(clauses), facts)


def _opening(facts: RouteFacts, writer: _Writer) -> Clause:
    if facts.opening_deg is not None:
        turn = Turn(0.0, facts.start, facts.opening_deg)
        text = writer.form(_OPEN_TURN, turn=turn_phrase(facts.opening_deg, writer.rng))
        return Clause(text, turn=turn, opening=True)
    if facts.visits and len(facts.visits) > 1 and writer.rng.random() < 0.5:
        room = facts.visits[0].room
        return Clause(writer.form(_OPEN_ROOM, room=writer.room(room)), rooms=(room.type,),
                      opening=True)  # fmt: skip
    return Clause(writer.form(_OPEN_STRAIGHT), opening=True)


def _turn_clause(
    scene: Scene,
    facts: RouteFacts,
    writer: _Writer,
    turn: Turn,
    entering: tuple[Room, Room] | None,
) -> Clause:
    room = entering[1] if entering else _room_at_along(facts, turn.along_m)
    room = scene.room_at(*turn.point) or room
    piece = _landmark(scene, turn.point, room, TURN_LANDMARK_M, writer.used_labels)
    phrase = turn_phrase(turn.angle_deg, writer.rng)
    if entering is not None:
        at = f" at {writer.thing(piece, room, False)}" if piece is not None else ""
        text = writer.form(_ENTER_TURN, room=writer.room(entering[1]),
                           left=writer.room(entering[0]), turn=phrase, at=at)  # fmt: skip
        return Clause(text, turn=turn, landmark=piece, seen_from=turn.point,
                      rooms=(entering[0].type, entering[1].type))  # fmt: skip
    if piece is None:
        return Clause(writer.form(_TURN_BARE, turn=phrase), turn=turn)
    tie = writer.rng.random() < 0.35
    text = writer.form(_TURN_AT, turn=phrase, thing=writer.thing(piece, room, tie))
    named = (room.type,) if tie and room is not None else ()
    return Clause(text, turn=turn, landmark=piece, seen_from=turn.point, rooms=named)


def _goal_clause(facts: RouteFacts, writer: _Writer, goal: Point) -> Clause:
    room = facts.goal_room
    if room is None:  # the goal on a room's edge: the last room the path was in
        room = facts.visits[-1].room if facts.visits else None
    if room is None:
        return Clause("Stop there.", goal=True)
    piece = facts.goal_landmark
    if piece is not None and writer.used_labels.get(piece.label, 0) < 2:
        text = writer.form(_GOAL_AT, thing=writer.thing(piece, room, False), room=writer.room(room))
        return Clause(text, landmark=piece, seen_from=tuple(goal), rooms=(room.type,), goal=True)  # type: ignore[arg-type]
    return Clause(writer.form(_GOAL_ROOM, room=writer.room(room)), rooms=(room.type,), goal=True)
