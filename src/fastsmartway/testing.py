"""Fakes of the navigator's protocols, and contract checks for real adapters.

The fakes implement the real protocols, so tests use them instead of
patching the package's internals::

    from fastsmartway.testing import FixedSensor, RecordingRobot, ScriptedMLLM, check_robot

    check_robot(MyRobotAdapter())   # an adapter proves itself in one line
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from .camera import Intrinsics, View, wrap_deg
from .chat import Message, Prompt, TextPart
from .errors import MLLMError
from .protocols import Command, Completion, MotionResult, Move, Pose, Stop, Usage

__all__ = [
    "ContractError",
    "FailingTagger",
    "FixedSensor",
    "FixedTagger",
    "RecordingRobot",
    "ScriptedMLLM",
    "check_mllm",
    "check_robot",
    "check_sensor",
    "check_tagger",
    "make_view",
]


class ContractError(AssertionError):
    """An adapter does not do what its protocol says."""


def make_view(
    yaw_deg: float,
    depth_m: float = 3.0,
    *,
    depth_size: int = 256,
    rgb_size: int = 224,
    seed: int = 0,
    height_m: float = 1.25,
) -> View:
    """A VLN-CE-like view (90 degree HFOV) facing a flat wall ``depth_m`` away, with a random RGB image."""
    rng = np.random.default_rng(seed)
    depth = np.full((depth_size, depth_size), depth_m, np.float32)
    rgb = rng.integers(0, 256, (rgb_size, rgb_size, 3), dtype=np.uint8)
    return View(
        depth=depth,
        intrinsics=Intrinsics.from_hfov(depth_size, depth_size, 90.0),
        yaw_deg=yaw_deg,
        height_m=height_m,
        rgb=rgb,
    )


class ScriptedMLLM:
    """Answers from a script: each entry a reply text, a :class:`Completion`, or an
    exception to raise. Records every prompt and schema it was given.

    Raises:
        MLLMError: when asked more often than the script has entries.
    """

    def __init__(
        self, script: Sequence[str | Completion | BaseException], model: str = "scripted"
    ) -> None:
        self.script = list(script)
        self.model = model
        self.prompts: list[Prompt] = []
        self.schemas: list[Mapping[str, Any] | None] = []

    def complete(
        self, prompt: Prompt, *, response_schema: Mapping[str, Any] | None = None
    ) -> Completion:
        self.prompts.append(prompt)
        self.schemas.append(response_schema)
        index = len(self.prompts) - 1
        if index >= len(self.script):
            raise MLLMError(
                f"ScriptedMLLM: the script has {len(self.script)} replies, asked for reply {index + 1}"
            )
        entry = self.script[index]
        if isinstance(entry, BaseException):
            raise entry
        if isinstance(entry, Completion):
            return entry
        return Completion(entry, self.model, Usage(100, 20, 120))

    @property
    def calls(self) -> int:
        return len(self.prompts)


class FixedSensor:
    """Serves the same views every time: for each requested yaw, the view with that yaw
    (compared modulo 360). Builds missing yaws with :func:`make_view` when
    ``default_depth_m`` is given.

    Args:
        views: the views to serve.
        default_depth_m: the wall distance of views made on demand (None: a
            requested yaw without a view is an error).
        fail_at_call: raise ``RuntimeError`` on this call (1-based), to test failures.
    """

    def __init__(
        self,
        views: Sequence[View] = (),
        *,
        default_depth_m: float | None = 3.0,
        fail_at_call: int | None = None,
    ) -> None:
        self.views = list(views)
        self.default_depth_m = default_depth_m
        self.fail_at_call = fail_at_call
        self.calls: list[list[float]] = []

    def observe(self, yaws_deg: Sequence[float]) -> list[View]:
        self.calls.append([float(y) for y in yaws_deg])
        if self.fail_at_call is not None and len(self.calls) == self.fail_at_call:
            raise RuntimeError(f"FixedSensor: told to fail at call {self.fail_at_call}")
        out = []
        for yaw in yaws_deg:
            match = [v for v in self.views if abs(wrap_deg(v.yaw_deg - yaw)) < 1e-6]
            if match:
                out.append(match[0])
            elif self.default_depth_m is not None:
                out.append(make_view(yaw, self.default_depth_m, seed=int(yaw) % 360))
            else:
                raise LookupError(f"FixedSensor: no view at yaw {yaw}")
        return out


class RecordingRobot:
    """Records every command and integrates a planar pose (implements ``Robot`` and ``pose()``).

    Args:
        collide_at: 1-based indices of Move commands that collide halfway.
        fail_at: 1-based indices of commands (Move or Stop) that raise ``RuntimeError``.
    """

    def __init__(self, *, collide_at: Collection[int] = (), fail_at: Collection[int] = ()) -> None:
        self.collide_at = set(collide_at)
        self.fail_at = set(fail_at)
        self.commands: list[Command] = []
        self.x = 0.0
        self.y = 0.0
        self.yaw_deg = 0.0
        self._moves = 0

    def execute(self, command: Command) -> MotionResult:
        self.commands.append(command)
        if len(self.commands) in self.fail_at:
            raise RuntimeError(f"RecordingRobot: told to fail at command {len(self.commands)}")
        if isinstance(command, Stop):
            return MotionResult(0.0, 0.0, False)
        self._moves += 1
        collided = self._moves in self.collide_at
        moved = command.forward_m / 2.0 if collided else command.forward_m
        turned = self.yaw_deg + command.turn_deg
        self.yaw_deg = wrap_deg(turned)
        self.x += moved * math.cos(math.radians(self.yaw_deg))
        self.y += moved * math.sin(math.radians(self.yaw_deg))
        return MotionResult(command.turn_deg, moved, collided)

    def pose(self) -> Pose:
        return Pose(self.x, self.y, self.yaw_deg)

    @property
    def moves(self) -> list[Move]:
        return [c for c in self.commands if isinstance(c, Move)]


class FixedTagger:
    """Tags every image with the same names."""

    def __init__(self, names: Sequence[str]) -> None:
        self.names = list(names)

    def tag(self, images: Sequence[npt.NDArray[np.uint8] | bytes]) -> list[list[str]]:
        return [list(self.names) for _ in images]


class FailingTagger:
    """A tagger that always raises (to test that tagging failures are recorded)."""

    def tag(self, images: Sequence[npt.NDArray[np.uint8] | bytes]) -> list[list[str]]:
        raise RuntimeError("FailingTagger: the tagger is down")


# ---------------------------------------------------------------------------- contracts


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ContractError(message)


def check_mllm(mllm: Any) -> None:
    """Run an MLLM adapter against its protocol: two calls, with and without a schema."""
    from .decisions import step_schema

    prompt = Prompt(
        (Message("system", (TextPart("Reply with {}."),)), Message("user", (TextPart("Go."),)))
    )
    for schema in (None, step_schema()):
        completion = mllm.complete(prompt, response_schema=schema)
        _require(
            isinstance(completion, Completion),
            f"complete() returned {type(completion).__name__}, not a Completion",
        )
        _require(isinstance(completion.text, str), "Completion.text is not a str")
        _require(isinstance(completion.model, str), "Completion.model is not a str")
        _require(
            completion.usage is None or isinstance(completion.usage, Usage),
            "Completion.usage is not a Usage",
        )


def check_sensor(sensor: Any) -> None:
    """Run a Sensor adapter against its protocol: frontal and panorama requests, each answer
    judged by the rule the navigator applies (:func:`fastsmartway.perception.view_problems`)."""
    from .perception import view_problems

    for yaws in ([30.0, 0.0, -30.0], [30.0 * i for i in range(12)]):
        problems = view_problems(sensor.observe(yaws), yaws)
        _require(not problems, "; ".join(problems))


def check_robot(robot: Any) -> None:
    """Run a Robot adapter against its protocol: a zero move and a stop."""
    for command in (Move(0.0, 0.0), Stop()):
        result = robot.execute(command)
        _require(
            isinstance(result, MotionResult),
            f"execute() returned {type(result).__name__}, not a MotionResult",
        )
        _require(
            math.isfinite(result.turned_deg) and math.isfinite(result.moved_m),
            "non-finite MotionResult",
        )
        _require(result.moved_m >= 0, "MotionResult.moved_m is negative")
    if hasattr(robot, "pose"):
        pose = robot.pose()
        _require(isinstance(pose, Pose), f"pose() returned {type(pose).__name__}, not a Pose")


def check_tagger(tagger: Any) -> None:
    """Run a Tagger adapter against its protocol: two images in, two lists of names out."""
    images = [np.zeros((8, 8, 3), np.uint8), np.full((8, 8, 3), 255, np.uint8)]
    tags = tagger.tag(images)
    _require(isinstance(tags, list) and len(tags) == 2, f"tag(2 images) returned {tags!r:.80}")
    for names in tags:
        _require(
            isinstance(names, list) and all(isinstance(n, str) for n in names),
            f"not a list of str: {names!r}",
        )
