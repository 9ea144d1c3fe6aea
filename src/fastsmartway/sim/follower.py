"""A rule-based follower that reads only what a model reads (docs/simulator.md, "Baselines").

:class:`FollowerMLLM` implements ``MLLM`` and is built with no arguments: all it knows of an
episode is the text of the prompts it is sent (the instruction, each image's label and object
tags, the spatial sentences) and the history it keeps itself. It splits the instruction into
subgoals, looks for each subgoal's landmark or room among the tagged images, moves by the free
distance the sentences give and stops at the goal clause's landmark or room. It is the evidence
that the built-in world's instructions can be followed from the agent's inputs alone.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ..camera import wrap_deg
from ..chat import Prompt
from ..errors import InvalidInputError
from ..protocols import Completion, Usage
from .baselines import phase_of, reply_for
from .instructions import ROOM_SYNONYMS, SYNONYMS
from .scene import FURNITURE, ROOM_TYPES

__all__ = ["FollowerMLLM", "Subgoal", "parse_instruction"]

_NAMES: dict[str, str] = {name: name for name in FURNITURE}
_NAMES.update({syn: name for name, syns in SYNONYMS.items() for syn in syns})
_ROOMS: dict[str, str] = {kind: kind for kind in ROOM_TYPES}
_ROOMS.update({syn: kind for kind, syns in ROOM_SYNONYMS.items() for syn in syns})
_NAME_RE = re.compile(
    r"\b(" + "|".join(sorted(map(re.escape, _NAMES), key=len, reverse=True)) + r")\b"
)
_ROOM_RE = re.compile(
    r"\b(" + "|".join(sorted(map(re.escape, _ROOMS), key=len, reverse=True)) + r")\b"
)
_TURN_RE = re.compile(
    r"\b(?:turn (?:(slightly|sharply) (?:to the )?)?(left|right|around)|"
    r"(?:take|make) a (?:(sharp) )?(left|right)|(bear|veer) (left|right))\b"
)
# what a reader knows of where things stand: the objects that say which room one is in
_TYPICAL = {
    "bed": "bedroom", "wardrobe": "bedroom", "fridge": "kitchen", "oven": "kitchen",
    "sofa": "living room", "tv": "living room", "armchair": "living room",
    "toilet": "bathroom", "bathtub": "bathroom",
}  # fmt: skip


@dataclass
class Subgoal:
    """One clause of the instruction: a turn (signed degrees, left positive), a landmark, the
    room it leads into, whether it ends the route."""

    text: str
    turn_deg: float | None = None
    landmark: str | None = None
    room: str | None = None
    goal: bool = False


def _turn_deg(match: re.Match[str]) -> float:
    size, side, sharp, side2, bear, side3 = match.groups()
    side = side or side2 or side3
    if side == "around":
        return 180.0
    degrees = 90.0
    if size == "slightly" or bear:
        degrees = 45.0
    elif size == "sharply" or sharp:
        degrees = 135.0
    return degrees if side == "left" else -degrees


def parse_instruction(instruction: str) -> list[Subgoal]:
    """The instruction's sentences as subgoals, in order."""
    out = []
    for sentence in re.split(r"(?<=[.!?])\s+", instruction.strip()):
        text = sentence.lower()
        if not text:
            continue
        turn = _TURN_RE.search(text)
        things = [_NAMES[m.group(1)] for m in _NAME_RE.finditer(text)]
        rooms = [_ROOMS[m.group(1)] for m in _ROOM_RE.finditer(text)]
        left = re.search(r"\b(?:out of|leave|exit) the (" + _ROOM_RE.pattern[3:-3] + r")\b", text)
        targets = [r for r in rooms if not left or r != _ROOMS[left.group(1)]]
        out.append(
            Subgoal(
                sentence,
                _turn_deg(turn) if turn else None,
                things[0] if things else None,
                targets[-1]
                if targets
                and (left or "into" in text or "enter" in text or " in the " in f" {text}")
                else None,
                bool(re.match(r"(stop|wait)\b", text)) or " stop " in f" {text} ",
            )
        )
    return out


@dataclass(frozen=True)
class _View:
    index: int
    yaw_deg: float
    tags: tuple[str, ...]


def _yaw_of(label: str) -> float:
    if label == "go forward":
        return 0.0
    if label == "turn around":
        return 180.0
    m = re.match(r"turn (left|right) (\d+) degrees", label)
    if m is None:
        return 0.0
    return float(m.group(2)) * (1.0 if m.group(1) == "left" else -1.0)


def _read(prompt: Prompt) -> tuple[str, list[_View], dict[float, float]]:
    """The prompt's instruction, its images (number, yaw, tags) and the free distance of each
    direction its sentences describe."""
    text = "\n".join(m.text for m in prompt.messages if m.role == "user")
    found = re.search(r"^Instruction: (.*)$", text, re.M)
    instruction = found.group(1) if found else ""
    labels = {
        int(n): _yaw_of(label) for n, label in re.findall(r"^Image (\d+) \(([^)]*)\):", text, re.M)
    }
    views = []
    for n, tags in re.findall(r"^Objects in Image (\d+): (.*)$", text, re.M):
        names = (
            ()
            if tags.strip() == "none recognised"
            else tuple(t.strip().lower() for t in tags.split(","))
        )
        views.append(_View(int(n), labels.get(int(n), 0.0), tuple(_NAMES.get(t, t) for t in names)))
    free: dict[float, float] = {}
    for direction, rest in re.findall(r"^- If you ([^,]*), (.*)\.$", text, re.M):
        number = re.search(r"([\d.]+) meters", rest)
        free[_yaw_of(direction)] = (
            0.3 if "very close" in rest else float(number.group(1)) if number else 0.0
        )
    return instruction, views, free


def _room_seen(views: list[_View]) -> str | None:
    """The room the typical objects of the front image (else any image) say."""
    for group in (views[len(views) // 2 : len(views) // 2 + 1], views):
        kinds = [_TYPICAL[t] for v in group for t in v.tags[:2] if t in _TYPICAL]
        if kinds:
            return max(set(kinds), key=kinds.count)
    return None


@dataclass(frozen=True)
class _Act:
    """One answer: the action option, the image it goes toward, the turn for B/C, the safe
    distance, whether it asks for a panorama (Confuse), and why."""

    option: str
    image: int
    degree: int | None
    safe: float
    thought: str
    confuse: bool = False

    @property
    def drives(self) -> bool:
        return self.option == "A" and self.safe > 0.0 and not self.confuse


def _stop(why: str) -> _Act:
    return _Act("E", 2, None, 0.0, why)


def _toward(view: _View, free: dict[float, float], why: str) -> _Act:
    return _Act("A", view.index, None, _drive(free.get(view.yaw_deg, 1.0)), why)


def _turn(degrees: float, free: dict[float, float], why: str) -> _Act:
    """Turn by ``degrees`` (left positive); the drive after it only where the frontal views
    cover the heading (beyond 30 degrees the safe profile turns without moving)."""
    if abs(degrees) >= 165.0:
        return _Act("D", 2, None, 0.0, f"{why} Turning around.")
    left = degrees > 0
    ahead = free.get(30.0 if left else -30.0, 0.0) if abs(degrees) <= 30.0 else 0.0
    return _Act("B" if left else "C", 1 if left else 3, round(abs(degrees)), _drive(ahead),
                f"{why} Turning {degrees:+.0f} degrees.")  # fmt: skip


def _open_side(free: dict[float, float]) -> float:
    """The more open of the two sides the sentences describe (+60 or -60 degrees)."""
    return max((60.0, -60.0), key=lambda yaw: free.get(yaw, 0.0))


STUCK_SHARE = 0.5
"""A drive that shortened the distance ahead by less than this share of the distance it asked
for went nowhere (the robot's clamp stopped it at an obstacle beside the way)."""
SIDESTEP_M = 1.2
"""How far the step aside after a drive that went nowhere asks to go, at most."""


class FollowerMLLM:
    """Follows the instruction from the prompt's text alone (no privileged state).

    Each episode starts with its initial prompt; what it keeps between prompts is its plan
    (the instruction's subgoals), which subgoal it is on, whether that subgoal's turn is done,
    how many decisions and moves it has made and what it saw last.

    Raises (from ``complete``):
        InvalidInputError: a decision prompt without an ``Instruction:`` line.
    """

    MAX_DECISIONS = 20
    """It stops at its 20th decision (the agent's default ``max_steps``) wherever it is."""

    def __init__(self) -> None:
        self._start("")

    def _start(self, instruction: str) -> None:
        self._plan = parse_instruction(instruction)
        self._k = 0
        self._turned = False
        self._decisions = 0
        self._moves = 0
        self._asked = False
        self._entered = False
        self._last_free: dict[float, float] = {}
        self._last_drove = False
        self._last_drive: tuple[float, float] | None = None

    @property
    def _current(self) -> Subgoal:
        return self._plan[self._k]

    def _advance(self) -> None:
        self._k = min(self._k + 1, len(self._plan) - 1)
        self._turned = False
        self._moves = 0
        self._asked = False

    def complete(
        self, prompt: Prompt, *, response_schema: Mapping[str, Any] | None = None
    ) -> Completion:
        spec, rules = phase_of(prompt)
        if spec is None:
            tags: dict[str, list[str]] = {
                f"Image {i}": [] for i in range(1, rules.n_images + 1)
            }  # it tags nothing
            return Completion(json.dumps(tags), "follower")
        instruction, views, free = _read(prompt)
        if not instruction.strip():
            raise InvalidInputError(
                f"FollowerMLLM: expected an 'Instruction:' line in the {prompt.phase} prompt"
            )
        if prompt.phase == "initial" or not self._plan:
            self._start(instruction)
        self._decisions += 1
        if spec.panorama:
            index, safe, thought = self._choose_view(views, free)
            self._last_drive = None  # a panorama's drive is not checked (its views are 30 apart)
            text = reply_for(spec, rules, thought=thought, image=index, safe=safe)
        else:
            act = self._step(views, free, rules.disambiguation)
            text = reply_for(spec, rules, thought=act.thought, image=act.image, option=act.option,
                             degree=act.degree, safe=act.safe, confuse=act.confuse)  # fmt: skip
        return Completion(text, "follower", Usage(0, 0, 0))

    def _choose_view(self, views: list[_View], free: dict[float, float]) -> tuple[int, float, str]:
        """A panorama: the image showing the current landmark (or the goal's), else the image
        toward the current turn (or straight on) with the most free space."""
        goal = self._current
        for want in (goal.landmark, self._plan[-1].landmark):
            hit = _find(views, want)
            if hit is not None:
                return (
                    hit.index,
                    _drive(free.get(hit.yaw_deg, 1.0)),
                    f"I see the {want} in Image {hit.index}.",
                )
        aim = 0.0
        if goal.turn_deg is not None and not self._turned and goal.landmark is None:
            aim, self._turned = goal.turn_deg, True
            if goal.room is None:
                self._advance()
        view = max(
            views,
            key=lambda v: (
                min(free.get(v.yaw_deg, 0.0), 4.0) - 0.03 * abs(wrap_deg(v.yaw_deg - aim))
            ),
        )
        return (
            view.index,
            _drive(free.get(view.yaw_deg, 1.0)),
            f"Heading {aim:+.0f} degrees as the instruction says.",
        )

    def _step(self, views: list[_View], free: dict[float, float], may_confuse: bool) -> _Act:
        """A frontal step. After a drive that went nowhere (the sentences are the same, or the
        distance ahead shrank by less than ``STUCK_SHARE`` of the drive asked: the robot's
        safety clamp stopped it short), a step aside toward the more open of the two 30-degree
        views, or a turn toward the open side when both are blocked, rather than the same ask."""
        stuck = self._last_drove and free == self._last_free
        if self._last_drive is not None and 0.0 in free:
            before, asked = self._last_drive
            stuck = stuck or before - free[0.0] < STUCK_SHARE * asked
        self._last_free = dict(free)
        if stuck and self._decisions < self.MAX_DECISIONS:
            act = self._step_aside(views, free)
        else:
            act = self._decide(views, free, may_confuse)
        self._last_drove = act.drives
        # what the next step checks this drive against: the free distance the way it goes and
        # how far it asks to go (a drive under 0.3 m is not checked)
        yaw = next((v.yaw_deg for v in views if v.index == act.image), None)
        checked = act.drives and act.safe > 0.3 and yaw is not None and yaw in free
        self._last_drive = (free[yaw], act.safe) if checked and yaw is not None else None
        if act.drives:
            self._moves += 1
        return act

    def _step_aside(self, views: list[_View], free: dict[float, float]) -> _Act:
        side = max((30.0, -30.0), key=lambda yaw: free.get(yaw, 0.0))
        view = next((v for v in views if v.yaw_deg == side), None)
        if view is not None and free.get(side, 0.0) >= 1.0:
            return _Act("A", view.index, None, min(SIDESTEP_M, _drive(free[side])),
                        "The last move went nowhere; stepping aside.")  # fmt: skip
        return _turn(60.0 if _open_side(free) > 0 else -60.0, free, "The last move went nowhere.")

    def _decide(self, views: list[_View], free: dict[float, float], may_confuse: bool) -> _Act:
        if self._decisions >= self.MAX_DECISIONS:
            return _stop("This is my last decision; stopping here.")
        shortcut = self._toward_goal(views, free)
        if shortcut is not None:
            return shortcut
        for _ in range(len(self._plan)):  # a subgoal found done hands on to the next one
            act = self._try(self._current, views, free, may_confuse)
            if act is not None:
                return act
        return self._explore(views, free)

    def _toward_goal(self, views: list[_View], free: dict[float, float]) -> _Act | None:
        """The goal's landmark in view, where it can only be the goal's (its kind belongs to the
        goal room, or the robot is on the last subgoals): go there, or stop beside it."""
        final = self._plan[-1]
        hit = _find(views, final.landmark)
        if hit is None:
            return None
        own = _TYPICAL.get(final.landmark or "")
        if not ((own is not None and own == final.room) or self._k >= len(self._plan) - 2):
            return None
        self._k = len(self._plan) - 1
        if free.get(hit.yaw_deg, 1.0) <= 1.6 and hit.tags[0] == final.landmark:
            return _stop(f"I am at the {final.landmark}.")
        return _toward(hit, free, f"The {final.landmark} is in Image {hit.index}.")

    def _try(
        self, goal: Subgoal, views: list[_View], free: dict[float, float], may_confuse: bool
    ) -> _Act | None:
        """What the current subgoal asks for now, or None when it turns out done (the caller
        goes on to the next)."""
        last = goal is self._plan[-1]
        hit = _find(views, goal.landmark)
        if hit is not None:  # its landmark in view: go there; once it fills the view, turn
            if free.get(hit.yaw_deg, 1.0) > 2.0 or hit.tags[0] != goal.landmark:
                return _toward(hit, free, f"The {goal.landmark} is in Image {hit.index}.")
            if last:
                return _stop(f"I am at the {goal.landmark}.")
            if goal.turn_deg is not None:
                return self._take_turn(goal, free, f"I reached the {goal.landmark}.")
            self._advance()
            return None
        if goal.landmark is not None:  # not in view: look around once, then go on without it
            if may_confuse and not self._asked:
                self._asked = True
                return _Act("A", 2, None, 0.0, f"I cannot see the {goal.landmark}.", confuse=True)
            if self._moves < 3 or last:  # the goal's landmark: searched for to the end
                return self._explore(views, free, goal.room)
            if goal.turn_deg is not None and not self._turned:
                return self._take_turn(goal, free, f"No {goal.landmark} in sight; turning as told.")
            self._advance()
            return None
        # a room known by its objects is entered when they are seen; any other after two moves
        known = goal.room in _TYPICAL.values()
        in_room = (
            goal.room is None
            or _room_seen(views) == goal.room
            or (not known and self._moves >= (3 if last else 2))
        )
        if last:
            if in_room and known and not self._entered:  # seen, perhaps through a doorway:
                self._entered = True  # one move into it before stopping
                return self._explore(views, free, goal.room)
            if in_room:
                return _stop(f"I am in the {goal.room or 'place described'}.")
            return self._explore(views, free, goal.room)
        if goal.room is not None and not in_room:
            return self._explore(views, free, goal.room)
        if goal.turn_deg is not None and not self._turned:
            return self._take_turn(
                goal,
                free,
                f"I am in the {goal.room}." if goal.room else "The instruction turns here.",
            )
        self._advance()
        return None

    def _explore(
        self, views: list[_View], free: dict[float, float], room: str | None = None
    ) -> _Act:
        """Toward the room's typical objects when an image shows them, else the most open of the
        frontal directions; when all are blocked, a turn toward the more open side."""
        for view in views if room is not None else ():
            if (
                any(_TYPICAL.get(t) == room for t in view.tags)
                and free.get(view.yaw_deg, 0.0) > 1.0
            ):
                return _toward(view, free, f"The {room} is that way.")
        frontal = [v for v in views if abs(v.yaw_deg) <= 30.0 and free.get(v.yaw_deg, 0.0) >= 1.0]
        if frontal:
            return _toward(
                max(frontal, key=lambda v: min(free[v.yaw_deg], 4.0)),
                free,
                "Going on where it is open.",
            )
        side = _open_side(free)
        return _turn(
            side if free.get(side, 0.0) >= 1.0 else 90.0 * side / 60.0, free, "Blocked ahead."
        )

    def _take_turn(self, goal: Subgoal, free: dict[float, float], why: str) -> _Act:
        assert goal.turn_deg is not None
        self._turned = True
        self._advance()
        return _turn(goal.turn_deg, free, why)


def _drive(free_m: float) -> float:
    """A safe distance from a sentence's free distance: 0.6 m short of it, 2.5 m at most."""
    return round(max(0.0, min(2.5, free_m - 0.6)), 2)


def _find(views: list[_View], name: str | None) -> _View | None:
    """The view showing ``name`` most prominently (nearest straight ahead on a tie)."""
    if name is None:
        return None
    showing = [v for v in views if name in v.tags]
    return min(showing, key=lambda v: (v.tags.index(name), abs(v.yaw_deg))) if showing else None
