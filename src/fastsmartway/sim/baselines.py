"""Baselines that implement ``MLLM`` and answer the real prompts with valid JSON.

* :class:`RandomMLLM`: random choices (the paper's Random row).
* :class:`OracleMLLM`: privileged; reads the simulator's pose and geodesic field and follows the
  shortest path, stopping near the goal. It checks that the whole pipeline (prompt, parse,
  transition, safety clamp, simulator) works end to end.
* :class:`GroundTruthTagger`: object names from the simulator's label images.
"""

from __future__ import annotations

import itertools
import json
import math
import random
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from ..agent import AgentConfig
from ..camera import wrap_deg
from ..chat import Prompt
from ..episode import habitat_to_world
from ..errors import InvalidInputError
from ..phases import PHASES, TAGGING, PhaseSpec, ReplyRules, phase_named
from ..protocols import Completion, Usage
from .episodes import clear_line, planned_points
from .scene import FURNITURE
from .simulator import Simulator, label_name

__all__ = ["GroundTruthTagger", "OracleMLLM", "RandomMLLM", "phase_of", "reply_for"]

_PROGRESS = [{"Subgoal": "Follow the instruction to the goal", "Status": "In Progress"}]


def phase_of(prompt: Prompt) -> tuple[PhaseSpec | None, ReplyRules]:
    """The phase of a rendered prompt (None for the tagger's prompt) and the rules its reply
    follows, from the prompt's metadata (its phase and reply keys) through the phase table.

    Raises:
        InvalidInputError: the prompt was not rendered by a :class:`~fastsmartway.PromptLibrary`
            (it carries no phase).
    """
    if prompt.phase is None:
        raise InvalidInputError(
            "prompt: expected a prompt rendered by PromptLibrary (with a phase), got one without"
        )
    keys = prompt.reply_keys
    rules = ReplyRules(
        max(1, prompt.image_count), fpbr="Prediction" in keys, disambiguation="Confuse" in keys
    )
    return (None if prompt.phase == TAGGING else PHASES[phase_named(prompt.phase)]), rules


def reply_for(
    spec: PhaseSpec,
    rules: ReplyRules,
    *,
    thought: str,
    image: int,
    option: str = "A",
    degree: int | None = None,
    safe: float = 1.0,
    summary: str = "Moving toward the goal.",
    confuse: bool = False,
) -> str:
    """A valid reply of ``spec``'s phase: every key the phase asks for, from one table of
    values (the baselines' shared reply writer)."""
    history = {"Trajectory Summary": summary, "Instruction Progress": _PROGRESS}
    values: dict[str, Any] = {
        "Thought": thought,
        "Prediction": "The way toward the goal continues ahead.",
        "Selected Image": image,
        "Action Option": option,
        "Degree": degree,
        "Safe Distance": round(max(0.0, safe), 2),
        "Confuse": confuse,
        "Updated History": history,
        **history,
    }
    return json.dumps({key: values[key] for key in spec.reply_keys(rules)})


def _tags(images: int) -> str:
    return json.dumps({f"Image {i}": [] for i in range(1, images + 1)})


class RandomMLLM:
    """Valid replies with uniformly random choices (image, option, degree, safe distance)."""

    def __init__(self, seed: int = 0) -> None:
        self.rng = random.Random(seed)

    def complete(
        self, prompt: Prompt, *, response_schema: Mapping[str, Any] | None = None
    ) -> Completion:
        spec, rules = phase_of(prompt)
        rng = self.rng
        if spec is None:
            return Completion(_tags(rules.n_images), "random")
        option = rng.choice("ABCDE")
        text = reply_for(
            spec, rules, thought="A random choice.", image=rng.randint(1, rules.n_images),
            option=option, degree=rng.randint(15, 90) if option in "BC" else None, safe=rng.uniform(0.5, 3.0),
        )  # fmt: skip
        return Completion(text, "random", Usage(0, 0, 0))


class OracleMLLM:
    """Privileged answers from the simulator's geodesic field.

    Args:
        simulator: the simulator whose episode is running.
        stop_within_m: stop (E) when the geodesic distance to the goal is below this.
        lookahead_m: aim at the point this far along the shortest path.
        panorama_yaws_deg, frontal_yaws_deg: the yaws of the prompt's images (the agent's defaults).
    """

    def __init__(
        self,
        simulator: Simulator,
        *,
        stop_within_m: float = 1.0,
        lookahead_m: float = 1.5,
        panorama_yaws_deg: Sequence[float] | None = None,
        frontal_yaws_deg: Sequence[float] | None = None,
    ) -> None:
        defaults = AgentConfig()
        self.sim = simulator
        self.stop_within_m = stop_within_m
        self.lookahead_m = lookahead_m
        self.panorama_yaws_deg = tuple(panorama_yaws_deg or defaults.panorama_yaws_deg)
        self.frontal_yaws_deg = tuple(frontal_yaws_deg or defaults.frontal_yaws_deg)

    def _aim(self) -> tuple[float, float, float]:
        """(turn to the target in degrees, distance to it, geodesic to the goal).

        The target is the farthest point along the planned path, at most ``lookahead_m`` on,
        that the robot can reach in a straight line keeping 0.25 m beyond its radius (or,
        when none can, the point six cells on).
        """
        sim = self.sim
        assert sim.episode is not None, "the oracle needs a running episode"
        gx, gy, _ = habitat_to_world(sim.episode.goal_position)
        here = (sim.x, sim.y)
        remaining = sim.grid.geodesic(here, (gx, gy))
        points = planned_points(sim.grid, here, (gx, gy))
        target, travelled = points[min(len(points) - 1, 6)], 0.0
        for a, b in itertools.pairwise(points):
            travelled += math.dist(a, b)
            if travelled > self.lookahead_m:
                break
            if clear_line(sim.grid, here, b, 0.25):
                target = b
        bearing = math.degrees(math.atan2(target[1] - sim.y, target[0] - sim.x))
        turn = wrap_deg(bearing - sim.yaw_deg)
        return turn, math.dist(here, target), remaining

    def complete(
        self, prompt: Prompt, *, response_schema: Mapping[str, Any] | None = None
    ) -> Completion:
        spec, rules = phase_of(prompt)
        if spec is None:
            return Completion(_tags(rules.n_images), "oracle")
        turn, ahead, remaining = self._aim()
        thought = f"The goal is {remaining:.1f} m away along the shortest path; it lies {turn:+.0f} degrees from my heading."
        if spec.panorama:
            yaws = self.panorama_yaws_deg[: rules.n_images]
            image = 1 + min(range(len(yaws)), key=lambda i: abs(wrap_deg(yaws[i] - turn)))
            text = reply_for(spec, rules, thought=thought, image=image, safe=min(ahead, 2.5))
        elif remaining < self.stop_within_m:
            text = reply_for(spec, rules, thought=thought + " I have arrived.", image=2,
                          option="E", safe=0.0)  # fmt: skip
        elif abs(turn) < 8.0:
            text = reply_for(
                spec, rules, thought=thought, image=2, option="A", safe=min(ahead, 2.5)
            )
        elif abs(turn) > 172.0:
            text = reply_for(spec, rules, thought=thought, image=2, option="D", safe=0.0)
        else:
            option, image = ("B", 1) if turn > 0 else ("C", 3)
            text = reply_for(spec, rules, thought=thought, image=image, option=option,
                          degree=max(1, min(180, round(abs(turn)))), safe=min(ahead, 2.5))  # fmt: skip
        return Completion(text, "oracle", Usage(0, 0, 0))


class GroundTruthTagger:
    """Object names from the simulator's label images: furniture covering at least
    ``min_share`` of an image, most visible first, at most ``max_tags``."""

    def __init__(
        self, simulator: Simulator, *, min_share: float = 0.01, max_tags: int = 10
    ) -> None:
        self.sim = simulator
        self.min_share = min_share
        self.max_tags = max_tags

    def tag(self, images: Sequence[npt.NDArray[np.uint8] | bytes]) -> list[list[str]]:
        out = []
        for image in images:
            labels = self.sim.labels_for(image)
            if labels is None:
                raise LookupError(
                    "GroundTruthTagger: the image is not from the simulator's latest observation"
                )
            values, counts = np.unique(labels, return_counts=True)
            order = np.argsort(-counts, kind="stable")
            names = []
            for k in order:
                name = label_name(int(values[k]))
                if (
                    name in FURNITURE
                    and counts[k] >= self.min_share * labels.size
                    and name not in names
                ):
                    names.append(name)
            out.append(names[: self.max_tags])
        return out
