"""The seams to the outside world: the MLLM, the sensor, the robot and the tagger.

Each is a :class:`typing.Protocol`; anything with the right methods fits.
Frames and units are those of ``docs/conventions.md``: degrees, CCW positive
(+30 is left), metres. ``fastsmartway.testing`` has fakes of each and
contract checks an adapter can run against itself.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from ._checks import boolean, finite, integer, non_negative
from .camera import View
from .chat import Prompt
from .errors import InvalidInputError

__all__ = [
    "MLLM",
    "Command",
    "Completion",
    "CompletionStream",
    "DensePath",
    "Environment",
    "Interruptible",
    "MotionResult",
    "Move",
    "NoTagger",
    "Pose",
    "PoseReporter",
    "Robot",
    "Sensor",
    "Stop",
    "StreamingMLLM",
    "Tagger",
    "TopDownViewer",
    "Usage",
    "Vec3",
]

Image = npt.NDArray[np.uint8] | bytes
Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Usage:
    """Token counts of one completion, as the server reported them.

    ``cached_tokens`` is the part of ``prompt_tokens`` the server served from
    its prompt cache (OpenAI's and vLLM's ``prompt_tokens_details.cached_tokens``;
    0 when not reported).
    """

    prompt_tokens: int = 0
    completion_tokens: int = 0
    total_tokens: int = 0
    cached_tokens: int = 0

    def __post_init__(self) -> None:
        for name in ("prompt_tokens", "completion_tokens", "total_tokens", "cached_tokens"):
            object.__setattr__(self, name, integer(f"Usage.{name}", getattr(self, name)))

    def __add__(self, other: Usage) -> Usage:
        return Usage(
            self.prompt_tokens + other.prompt_tokens,
            self.completion_tokens + other.completion_tokens,
            self.total_tokens + other.total_tokens,
            self.cached_tokens + other.cached_tokens,
        )


@dataclass(frozen=True, slots=True)
class Completion:
    """What an MLLM answered: the text, the model that answered, token usage and the
    finish reason when known; ``notes`` on what the answer lacks (a usage the server did not
    report, or reported in a form that cannot be trusted), which the step's record keeps."""

    text: str
    model: str = ""
    usage: Usage | None = None
    finish_reason: str | None = None
    notes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for name in ("text", "model"):
            if not isinstance(getattr(self, name), str):
                raise InvalidInputError(
                    f"Completion.{name}: expected a str, got {type(getattr(self, name)).__name__}"
                )
        if self.usage is not None and not isinstance(self.usage, Usage):
            raise InvalidInputError(
                f"Completion.usage: expected a Usage or None, got {type(self.usage).__name__}"
            )
        if self.finish_reason is not None and not isinstance(self.finish_reason, str):
            raise InvalidInputError(
                f"Completion.finish_reason: expected a str or None, got {self.finish_reason!r}"
            )


@runtime_checkable
class MLLM(Protocol):
    """A multimodal LLM.

    ``complete`` sends the prompt (text and images, in order) and returns the
    first choice's text. ``response_schema``, when given, is the ``json_schema``
    entry of a structured-output ``response_format`` (see
    :func:`fastsmartway.step_schema`); a model that cannot honour it may ignore
    it, since every reply is parsed strictly anyway. It raises
    :class:`~fastsmartway.MLLMError` (or any exception: the navigator records
    it as a failed step) when no answer can be had.
    """

    def complete(
        self, prompt: Prompt, *, response_schema: Mapping[str, Any] | None = None
    ) -> Completion: ...


class CompletionStream(Protocol):
    """A reply arriving in pieces: iterate it for the text deltas, in order; once the
    iteration ends, :attr:`completion` holds the whole reply (text, model, usage from the
    server's final chunk where it sends one, finish reason). ``close()`` abandons it."""

    def __iter__(self) -> Iterator[str]: ...

    @property
    def completion(self) -> Completion: ...

    def close(self) -> None: ...


@runtime_checkable
class StreamingMLLM(Protocol):
    """Optional for an :class:`MLLM`: the reply as a stream of text deltas.

    ``stream(prompt, response_schema=...)`` sends the request like ``complete``
    and returns a :class:`CompletionStream`. Errors before the first delta are
    raised by ``stream()`` (and retried as ``complete`` would); errors after it
    are raised while iterating, typed (:class:`~fastsmartway.MLLMError`), and
    not retried: the caller may already have acted on the first part. The
    navigator acts on a step as soon as its action keys are complete
    (``docs/latency.md``).
    """

    def stream(
        self, prompt: Prompt, *, response_schema: Mapping[str, Any] | None = None
    ) -> CompletionStream: ...


@runtime_checkable
class Sensor(Protocol):
    """Cameras that return RGB-D views at requested headings.

    ``observe(yaws_deg)`` returns one :class:`~fastsmartway.View` per requested
    yaw, in the same order, each with ``yaw_deg`` equal to the request
    (degrees relative to the robot's current heading, CCW positive; compared
    modulo 360), depth, intrinsics and RGB. A rig of three fixed cameras and a
    robot that turns its one camera (and back) both fit; the robot's heading
    must be the same before and after the call.
    """

    def observe(self, yaws_deg: Sequence[float]) -> list[View]: ...


@dataclass(frozen=True, slots=True)
class Move:
    """Turn on the spot by ``turn_deg`` (CCW positive, in (-180, 180]), then drive
    straight ``forward_m`` metres (>= 0)."""

    turn_deg: float
    forward_m: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "turn_deg", finite("Move.turn_deg", self.turn_deg))
        object.__setattr__(self, "forward_m", non_negative("Move.forward_m", self.forward_m))


@dataclass(frozen=True, slots=True)
class Stop:
    """End the episode here: the robot believes it has arrived."""


Command = Move | Stop


@dataclass(frozen=True, slots=True)
class MotionResult:
    """What the robot did: degrees actually turned, metres actually moved, whether it collided,
    and whether a motion guard (:class:`~fastsmartway.MotionGuard`) stopped it short."""

    turned_deg: float
    moved_m: float
    collided: bool = False
    guard_stopped: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "turned_deg", finite("MotionResult.turned_deg", self.turned_deg))
        object.__setattr__(self, "moved_m", non_negative("MotionResult.moved_m", self.moved_m))
        boolean("MotionResult.collided", self.collided)
        boolean("MotionResult.guard_stopped", self.guard_stopped)


@dataclass(frozen=True, slots=True)
class Pose:
    """A planar pose in the robot's odometry frame: metres and degrees (CCW positive)."""

    x: float
    y: float
    yaw_deg: float

    def __post_init__(self) -> None:
        for name in ("x", "y", "yaw_deg"):
            object.__setattr__(self, name, finite(f"Pose.{name}", getattr(self, name)))


@runtime_checkable
class Robot(Protocol):
    """The mobile base. ``execute(Move(...))`` turns first, then drives straight, and
    reports what happened; it stops short on a collision and says so.
    ``execute(Stop())`` halts the robot (and ends an episode)."""

    def execute(self, command: Command) -> MotionResult: ...


@runtime_checkable
class Interruptible(Protocol):
    """Optional for a :class:`Robot` whose ``execute()`` blocks while the base moves: how a
    halt reaches that call (``docs/navigator.md``, "One owner of the robot").

    ``request_stop()`` is called from another thread while ``execute()`` (or, for a robot that
    is also the sensor, ``observe()``) runs, or just before it starts. It must return at once,
    never command the hardware itself, and make the call in progress, or the next one to
    start, return within one control period: the control loop polls the request, halts the
    base and reports what was done (a Move cut short: ``moved_m`` below the distance asked).
    The request holds until ``execute(Stop())``, which clears it; the navigator always sends
    that Stop once the interrupted call has returned.
    """

    def request_stop(self) -> None: ...


@runtime_checkable
class PoseReporter(Protocol):
    """Optional for a :class:`Robot`: its pose, recorded in traces."""

    def pose(self) -> Pose: ...


@runtime_checkable
class Tagger(Protocol):
    """Object recognition: one list of object names per RGB image, in image order."""

    def tag(self, images: Sequence[Image]) -> list[list[str]]: ...


class NoTagger:
    """A tagger that recognises nothing (the prompt then says "none recognised")."""

    def tag(self, images: Sequence[Image]) -> list[list[str]]:
        return [[] for _ in images]

    def __repr__(self) -> str:
        return "NoTagger()"


@runtime_checkable
class Environment(Protocol):
    """What an evaluation runs episodes in, one at a time: a simulator, or a real building with
    a position tracker.

    ``reset(episode)`` places the agent at the episode's start (a
    :class:`~fastsmartway.Episode`); ``sensor`` and ``robot`` are what the navigator drives;
    ``position()`` is the agent's position in the episode's coordinates (habitat coordinates for
    R2R-CE), read after every step; ``geodesic_distance(a, b)`` is the shortest walkable
    distance between two positions (metres). Optional parts: :class:`DensePath` and
    :class:`TopDownViewer`.
    """

    @property
    def sensor(self) -> Sensor: ...

    @property
    def robot(self) -> Robot: ...

    def reset(self, episode: Any) -> None: ...

    def position(self) -> Vec3: ...

    def geodesic_distance(self, a: Vec3, b: Vec3) -> float: ...


@runtime_checkable
class DensePath(Protocol):
    """Optional for an :class:`Environment`: every position the agent passed through since the
    reset, at most 0.25 m apart, as VLN-CE records low-level steps (the metrics then score this
    dense path rather than the positions after each decision)."""

    def path(self) -> list[Vec3]: ...


@runtime_checkable
class TopDownViewer(Protocol):
    """Optional for an :class:`Environment`: the navigable area as a
    :class:`fastsmartway.topdown.TopDownView` (the episode map's background)."""

    def top_down_view(self) -> Any: ...
