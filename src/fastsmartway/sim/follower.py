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

from ..chat import Prompt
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


class FollowerMLLM:
    """Follows the instruction from the prompt's text alone (no privileged state).

    Each episode starts with its initial prompt; what it keeps between prompts is its plan
    (the instruction's subgoals), which subgoal it is on, whether that subgoal's turn is done
    and how many decisions it has made.
    """

    def __init__(self) -> None:
        self._plan: list[Subgoal] = []
        self._k = 0
        self._turned = False
        self._decisions = 0
        self._moves = 0
        self._asked = False
        self._last_free: dict[float, float] = {}
        self._last_forward = False
        self._heading = 0.0
        self._route = 0.0

    # -- state -----------------------------------------------------------------------------

    def _start(self, instruction: str) -> None:
        self._plan = parse_instruction(instruction)
        self._k, self._turned, self._decisions, self._moves = 0, False, 0, 0
        self._asked = False

    @property
    def _current(self) -> Subgoal:
        return self._plan[min(self._k, len(self._plan) - 1)]

    def _advance(self) -> None:
        self._k = min(self._k + 1, len(self._plan) - 1)
        self._turned = False
        self._moves = 0
        self._asked = False

    # -- answers ---------------------------------------------------------------------------

    def complete(
        self, prompt: Prompt, *, response_schema: Mapping[str, Any] | None = None
    ) -> Completion:
        spec, rules = phase_of(prompt)
        if spec is None:
            return Completion(
                json.dumps({f"Image {i}": [] for i in range(1, rules.n_images + 1)}), "follower"
            )
        instruction, views, free = _read(prompt)
        if prompt.phase == "initial" or not self._plan:
            self._start(instruction)
        self._decisions += 1
        yaws = {v.index: v.yaw_deg for v in views}
        if spec.panorama:
            image, distance, thought = self._choose_view(views, free)
            self._heading += yaws.get(image, 0.0)
            text = reply_for(spec, rules, thought=thought, image=image, safe=distance)
        else:
            option, image, degree, distance, confuse, thought = self._step(
                views, free, rules.disambiguation
            )
            if not confuse:
                self._heading += {"A": yaws.get(image, 0.0), "B": float(degree or 0),
                                  "C": -float(degree or 0), "D": 180.0}.get(option, 0.0)  # fmt: skip
            text = reply_for(spec, rules, thought=thought, image=image, option=option, degree=degree,
                             safe=distance, confuse=confuse)  # fmt: skip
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
        if goal.turn_deg is not None and not self._turned and goal.landmark is None:
            self._route += goal.turn_deg
            self._turned = True
            if goal.room is None:
                self._advance()
        aim = _gap(self._route, self._heading)
        view = max(
            views,
            key=lambda v: min(free.get(v.yaw_deg, 0.0), 4.0) - 0.03 * abs(_gap(v.yaw_deg, aim)),
        )
        return (
            view.index,
            _drive(free.get(view.yaw_deg, 1.0)),
            f"Heading {aim:+.0f} degrees as the instruction says.",
        )

    def _step(self, views: list[_View], free: dict[float, float], may_confuse: bool) -> _Answer:
        final = self._plan[-1]
        stuck = free == self._last_free and self._last_forward
        self._last_free = dict(free)
        answer = self._unstick(free) if stuck else None
        answer = answer or self._decide(final, views, free, may_confuse)
        self._last_forward = answer[0] == "A" and answer[3] > 0.0 and not answer[4]
        return answer

    def _unstick(self, free: dict[float, float]) -> _Answer | None:
        """The last forward motion went nowhere (the same sentences again): turn toward the
        more open side instead of asking for it again."""
        if self._decisions >= 20:
            return None
        side = max((60.0, -60.0), key=lambda yaw: free.get(yaw, 0.0))
        option, image = ("B", 1) if side > 0 else ("C", 3)
        return (
            option,
            image,
            60,
            0.0,
            False,
            "The last move went nowhere; turning toward the open side.",
        )

    def _decide(
        self, final: Subgoal, views: list[_View], free: dict[float, float], may_confuse: bool
    ) -> _Answer:
        shortcut = self._toward_goal(final, views, free)
        if shortcut is not None:
            return shortcut
        for _ in range(len(self._plan)):  # a subgoal found done hands on to the next one
            answer = self._try(self._current, final, views, free, may_confuse)
            if answer is not None:
                if answer[0] == "A" and answer[3] > 0.0:
                    self._moves += 1
                return answer
        return self._explore(views, free)

    def _toward_goal(
        self, final: Subgoal, views: list[_View], free: dict[float, float]
    ) -> _Answer | None:
        """The goal's landmark in view, where it can only be the goal's (its kind belongs to the
        goal room, or the robot is on the last subgoals): go there, or stop beside it."""
        hit = _find(views, final.landmark)
        if hit is None or final.landmark is None:
            return None
        own = _TYPICAL.get(final.landmark)
        trusted = (own is not None and own == final.room) or self._k >= len(self._plan) - 2
        if not trusted:
            return None
        self._k = len(self._plan) - 1
        ahead = free.get(hit.yaw_deg, 1.0)
        if ahead <= 1.6:
            return "E", 2, None, 0.0, False, f"I am at the {final.landmark}."
        self._moves += 1
        return (
            "A",
            hit.index,
            None,
            _drive(ahead),
            False,
            f"The {final.landmark} is in Image {hit.index}.",
        )

    def _try(
        self,
        goal: Subgoal,
        final: Subgoal,
        views: list[_View],
        free: dict[float, float],
        may_confuse: bool,
    ) -> _Answer | None:
        seen_room = _room_seen(views)
        last = goal is final
        if self._decisions >= 20:
            return "E", 2, None, 0.0, False, "I have used most of my moves; stopping here."
        hit = _find(views, goal.landmark)
        if hit is not None:
            ahead = free.get(hit.yaw_deg, 1.0)
            if ahead > 2.0:
                return (
                    "A",
                    hit.index,
                    None,
                    _drive(ahead),
                    False,
                    f"The {goal.landmark} is in Image {hit.index}.",
                )
            if last:
                return "E", 2, None, 0.0, False, f"I am at the {goal.landmark}."
            if goal.turn_deg is not None:
                return self._take_turn(goal, free, f"I reached the {goal.landmark}.")
            self._advance()
            return None
        if goal.landmark is None and goal.room is not None and not last:
            if seen_room == goal.room or self._moves >= 2:
                if goal.turn_deg is not None and not self._turned:
                    return self._take_turn(goal, free, f"I am in the {goal.room}.")
                self._advance()
                return None
            return self._explore(views, free, goal.room)
        if goal.turn_deg is not None and goal.landmark is None and not self._turned:
            return self._take_turn(goal, free, "The instruction turns here.")
        if last and goal.landmark is None:
            if goal.room is None or seen_room == goal.room or self._moves >= 3:
                return "E", 2, None, 0.0, False, f"I am in the {goal.room or 'place described'}."
            return self._explore(views, free, goal.room)
        if goal.landmark is not None:
            if may_confuse and not self._asked:
                self._asked = True
                return "A", 2, None, 0.0, True, f"I cannot see the {goal.landmark}."
            if self._moves >= 3:
                if last:
                    return "E", 2, None, 0.0, False, f"No {goal.landmark} in sight; stopping here."
                if goal.turn_deg is not None and not self._turned:
                    return self._take_turn(
                        goal, free, f"No {goal.landmark} in sight; turning as told."
                    )
                self._advance()
                return None
        if not last and goal.landmark is None and goal.turn_deg is None and goal.room is None:
            self._advance()
            return None
        return self._explore(views, free, goal.room)

    def _explore(
        self, views: list[_View], free: dict[float, float], room: str | None = None
    ) -> _Answer:
        """Toward the room's objects when an image shows them, else the most open direction
        (straight on preferred); turn away when everything is blocked."""
        if room is not None:
            for view in views:
                if (
                    any(_TYPICAL.get(t) == room for t in view.tags)
                    and free.get(view.yaw_deg, 0.0) > 1.0
                ):
                    return (
                        "A",
                        view.index,
                        None,
                        _drive(free[view.yaw_deg]),
                        False,
                        f"The {room} is that way.",
                    )
        frontal = [v for v in views if abs(v.yaw_deg) <= 30.0 and free.get(v.yaw_deg, 0.0) >= 1.0]
        aim = _gap(self._route, self._heading)
        if abs(aim) > 120.0:  # the route lies well to one side: turn to it first
            return self._face(aim, free, "Turning back toward the way the instruction goes.")
        pick = max(
            frontal,
            key=lambda v: min(free.get(v.yaw_deg, 0.0), 4.0) - 0.03 * abs(_gap(v.yaw_deg, aim)),
            default=None,
        )
        if pick is not None:
            return (
                "A",
                pick.index,
                None,
                _drive(free[pick.yaw_deg]),
                False,
                "Going on where it is open.",
            )
        # blocked in front: turn (only) toward the most open side, or around
        side = max((60.0, -60.0), key=lambda yaw: free.get(yaw, 0.0))
        if free.get(side, 0.0) < 1.0:
            return "D", 2, None, 0.0, False, "Blocked all round in front; turning around."
        option, image = ("B", 1) if side > 0 else ("C", 3)
        return option, image, 60, 0.0, False, "Blocked ahead; turning toward the open side."

    def _take_turn(self, goal: Subgoal, free: dict[float, float], why: str) -> _Answer:
        assert goal.turn_deg is not None
        self._route += goal.turn_deg
        self._turned = True
        self._advance()
        return self._face(goal.turn_deg, free, why)

    def _face(self, turn: float, free: dict[float, float], why: str) -> _Answer:
        """Turn by ``turn`` degrees (left positive), driving on only where the views cover it."""
        if abs(turn) <= 15.0:
            return "A", 2, None, _drive(free.get(0.0, 1.0)), False, why
        if abs(turn) >= 165.0:
            return "D", 2, None, 0.0, False, why + " Turning around."
        option, image = ("B", 1) if turn > 0 else ("C", 3)
        ahead = free.get(30.0 if turn > 0 else -30.0, 0.0) if abs(turn) <= 30.0 else 0.0
        return (
            option,
            image,
            round(abs(turn)),
            _drive(ahead),
            False,
            why + f" Turning {turn:+.0f} degrees.",
        )


_Answer = tuple[str, int, "int | None", float, bool, str]


def _gap(a: float, b: float) -> float:
    return (a - b + 180.0) % 360.0 - 180.0


def _drive(free_m: float) -> float:
    return round(max(0.0, min(2.5, free_m - 0.6)), 2)


def _find(views: list[_View], name: str | None) -> _View | None:
    if name is None:
        return None
    showing = [v for v in views if name in v.tags]
    return min(showing, key=lambda v: (v.tags.index(name), abs(v.yaw_deg))) if showing else None
