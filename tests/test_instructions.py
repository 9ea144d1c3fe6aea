"""The built-in world's instructions are grounded in the route (docs/simulator.md, "Instructions").

Every rule is checked over many seeds with the test's own reading of the text (a vocabulary of
category and room names with their common synonyms) and its own geometry (rooms along the
polyline, heading changes around a turn, walls between two points), not the generator's.
"""

from __future__ import annotations

import collections
import functools
import itertools
import math
import random
import re

import pytest

from fastsmartway import sim
from fastsmartway.episode import habitat_to_world, habitat_yaw_deg
from fastsmartway.sim.instructions import compose_instruction

SEEDS = range(150)

THINGS = {
    "bed": "bed", "sofa": "sofa", "couch": "sofa", "table": "table", "chair": "chair",
    "fridge": "fridge", "refrigerator": "fridge", "sink": "sink", "toilet": "toilet",
    "desk": "desk", "tv": "tv", "television": "tv", "shelf": "shelf", "bookshelf": "shelf",
    "plant": "plant", "potted plant": "plant", "bathtub": "bathtub", "tub": "bathtub",
    "oven": "oven", "stove": "oven", "armchair": "armchair", "easy chair": "armchair",
    "wardrobe": "wardrobe",
}  # fmt: skip
ROOMS = {
    "bedroom": "bedroom", "kitchen": "kitchen", "living room": "living room", "lounge": "living room",
    "bathroom": "bathroom", "hallway": "hallway", "hall": "hallway", "corridor": "hallway",
    "office": "office", "study": "office", "dining room": "dining room",
}  # fmt: skip
TURN = re.compile(
    r"\b(turn (?:slightly |sharply )?(?:to the )?(left|right|around)|(?:take|make) a (left|right)"
    r"|(?:bear|veer) (left|right))\b"
)


def _words(table: dict[str, str]) -> re.Pattern[str]:
    return re.compile(
        r"\b(" + "|".join(sorted(map(re.escape, table), key=len, reverse=True)) + r")\b"
    )


THING_RE, ROOM_RE = _words(THINGS), _words(ROOMS)


@functools.cache
def case(seed: int):
    scene = sim.generate_scene(seed)
    episode = sim.generate_episode(scene, seed)
    points = [habitat_to_world(p)[:2] for p in episode.reference_path]
    return scene, episode, points, habitat_yaw_deg(episode.start_rotation)


def rooms_along(scene, points, spacing=0.05):
    """The room types the polyline passes through, in order (each stretch once)."""
    out: list[str] = []
    for a, b in itertools.pairwise(points):
        n = max(1, int(math.dist(a, b) / spacing))
        for k in range(n + 1):
            room = scene.room_at(a[0] + (b[0] - a[0]) * k / n, a[1] + (b[1] - a[1]) * k / n)
            if room is not None and (not out or out[-1] != room.type):
                out.append(room.type)
    return out


def point_at(points, s):
    walked = 0.0
    for a, b in itertools.pairwise(points):
        length = math.dist(a, b)
        if length and walked + length >= s:
            t = (s - walked) / length
            return (a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t)
        walked += length
    return points[-1]


def heading_change(points, along, window=1.5):
    """The heading of the chord from the turn to ``window`` m on, minus that of the chord from
    ``window`` m before it (degrees): wiggles shorter than the window do not count."""
    before, here, after = (point_at(points, max(0.0, along - window)), point_at(points, along),
                           point_at(points, along + window))  # fmt: skip

    def heading(a, b):
        return math.degrees(math.atan2(b[1] - a[1], b[0] - a[0]))

    change = heading(here, after) - heading(before, here)
    return (change + 180.0) % 360.0 - 180.0


def wall_between(scene, a, b):
    n = max(2, int(math.dist(a, b) / 0.02))
    for k in range(1, n):
        x, y = a[0] + (b[0] - a[0]) * k / n, a[1] + (b[1] - a[1]) * k / n
        if any(w.x0 <= x <= w.x1 and w.y0 <= y <= w.y1 for w in scene.walls):
            return True
    return False


def footprint_distance(piece, p):
    return math.hypot(
        max(piece.x0 - p[0], 0.0, p[0] - piece.x1), max(piece.y0 - p[1], 0.0, p[1] - piece.y1)
    )


def sentences(text):
    return [s for s in re.split(r"(?<=\.)\s+", text) if s]


def test_rooms_are_named_in_the_order_the_path_enters_them_and_only_those():
    checked = 0
    for seed in SEEDS:
        scene, episode, points, _ = case(seed)
        entered = rooms_along(scene, points)
        named = [ROOMS[m.group(1)] for m in ROOM_RE.finditer(episode.instruction.lower())]
        assert set(named) <= set(entered), (seed, episode.instruction, entered)
        # in order: each named room at or after the previous one's position in the route
        at = 0
        for room in named:
            positions = [i for i, r in enumerate(entered) if r == room and i >= at]
            assert positions, (seed, room, named, entered, episode.instruction)
            at = positions[0]
        checked += len(named)
    assert checked > 300


def test_the_last_sentence_stops_in_the_goal_room():
    for seed in SEEDS:
        scene, episode, points, _ = case(seed)
        last = sentences(episode.instruction)[-1].lower()
        assert re.match(r"(stop|wait)\b", last), (seed, last)
        goal_room = scene.room_at(*points[-1])
        rooms = [ROOMS[m.group(1)] for m in ROOM_RE.finditer(last)]
        assert goal_room is not None, seed
        assert rooms == [goal_room.type], (seed, last)
        assert re.search(r"\bin the (" + ROOM_RE.pattern[3:-3] + r")\b", last), last


def test_no_stutter_no_landmark_more_than_twice():
    for seed in SEEDS:
        _, episode, _, _ = case(seed)
        parts = sentences(episode.instruction)
        assert len(parts) == len(set(parts)), (seed, episode.instruction)
        counts = collections.Counter(
            THINGS[m.group(1)] for m in THING_RE.finditer(episode.instruction.lower())
        )
        assert max(counts.values(), default=0) <= 2, (seed, episode.instruction)


def test_an_opening_turn_is_a_turn_from_the_start_heading():
    opened = 0
    for seed in SEEDS:
        _, episode, points, yaw = case(seed)
        first = sentences(episode.instruction)[0].lower()
        ahead = point_at(points, 1.0)
        change = math.degrees(math.atan2(ahead[1] - points[0][1], ahead[0] - points[0][0])) - yaw
        change = (change + 180.0) % 360.0 - 180.0
        turn = TURN.search(first)
        if turn is None:
            assert abs(change) < 30.0, (seed, first, change)
            continue
        opened += 1
        side = next(g for g in turn.groups()[1:] if g)
        if side == "around" or abs(change) >= 150.0:  # near 180 degrees either side will do
            assert abs(change) >= 120.0, (seed, first, change)
        else:
            assert (change > 0) == (side == "left"), (seed, first, change)
            assert abs(change) >= 29.9, (seed, first, change)
    assert opened > 50


def clauses_over_seeds():
    for seed in SEEDS:
        scene, _, points, yaw = case(seed)
        yield seed, scene, points, compose_instruction(scene, points, yaw, random.Random(seed))


def test_named_turns_are_real_turns_of_the_path_in_that_direction():
    turns = sharp = 0
    for seed, _, points, instruction in clauses_over_seeds():
        for clause in instruction.clauses:
            if clause.turn is None or clause.opening:
                continue
            turns += 1
            found = TURN.search(clause.text.lower())
            assert found, clause.text
            side = next(g for g in found.groups()[1:] if g)
            change = heading_change(points, clause.turn.along_m)
            # the chords see a merged bend a little flatter than the generator's sum of bends
            assert abs(change) >= 15.0, (seed, clause.text, change)
            sharp += abs(change) >= 25.0
            if side != "around":
                assert (change > 0) == (side == "left"), (seed, clause.text, change)
    assert turns > 150
    assert sharp / turns >= 0.95, (sharp, turns)


def test_landmarks_are_in_the_room_in_sight_and_near_where_they_are_named():
    named = 0
    for seed, scene, points, instruction in clauses_over_seeds():
        for clause in instruction.clauses:
            if clause.landmark is None:
                continue
            named += 1
            piece, seen_from = clause.landmark, clause.seen_from
            words = [THINGS[m.group(1)] for m in THING_RE.finditer(clause.text.lower())]
            assert words == [piece.label], (seed, clause.text)
            room = scene.room_at(*seen_from)
            assert room is not None, (seed, clause.text)
            assert room.contains(*piece.centre), (seed, clause.text)
            assert not wall_between(scene, seen_from, (
                min(max(seen_from[0], piece.x0), piece.x1), min(max(seen_from[1], piece.y0), piece.y1)
            )), (seed, clause.text)  # fmt: skip
            limit = 1.5 if clause.goal else 2.0
            assert footprint_distance(piece, seen_from) <= limit + 1e-9, (seed, clause.text)
            if clause.goal:
                assert seen_from == tuple(points[-1])
    assert named > 200


def test_the_composed_text_is_the_episodes_instruction_writer():
    """generate_episode writes with compose_instruction: same scene, route and heading, same
    sentence structure (the draws differ only in the generator's random state)."""
    for seed in range(10):
        scene, episode, points, yaw = case(seed)
        facts = compose_instruction(scene, points, yaw, random.Random(0)).facts
        turns = len(TURN.findall(episode.instruction.lower()))
        assert turns == len(facts.turns) + (facts.opening_deg is not None), (
            seed,
            episode.instruction,
        )


def form_of(sentence):
    text = sentence.lower()
    text = THING_RE.sub("X", text)
    text = ROOM_RE.sub("R", text)
    return re.sub(r"\b(left|right|slightly|sharply)\b", "D", text)


def test_many_sentence_forms_none_dominating():
    forms = collections.Counter(
        form_of(s) for seed in SEEDS for s in sentences(case(seed)[1].instruction)
    )
    total = sum(forms.values())
    top, top_count = forms.most_common(1)[0]
    assert len(forms) >= 40, forms.most_common(10)
    assert top_count / total < 0.12, (top, top_count, total)


@pytest.mark.parametrize("seed", [1, 3])
def test_the_issue_examples_no_longer_say_what_the_route_does_not_show(seed):
    """Seed 1 once named a bed in the kitchen; seed 3 named the sink four times."""
    _scene, episode, _points, _ = case(seed)
    counts = collections.Counter(
        THINGS[m.group(1)] for m in THING_RE.finditer(episode.instruction.lower())
    )
    assert max(counts.values()) <= 2
    if seed == 1:
        assert "bed" not in counts or "bedroom" in episode.instruction
