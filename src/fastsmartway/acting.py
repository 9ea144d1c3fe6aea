"""Executing one command through the robot's owner, and what a decision's step did.

A robot failure is returned as data (the episode then ends, recorded); nothing here decides
what the command is (``agent.transition`` does) or when it runs (the navigator does).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from .agent import Transition
from .asking import Answer, error_text
from .errors import InvalidInputError
from .hardware import Hardware, HardwareClosedError
from .protocols import Command, MotionResult, Move, Pose, PoseReporter

__all__ = ["Acted", "Decided", "act"]


@dataclass(frozen=True, slots=True)
class Acted:
    """What executing a command gave: the robot's report and pose, notes, seconds; ``error``
    when the robot failed (the episode then ends), ``error_type`` its exception's class."""

    motion: MotionResult | None = None
    pose: Pose | None = None
    notes: tuple[str, ...] = ()
    actuation_s: float = 0.0
    error: str | None = None
    error_type: str | None = None


@dataclass(frozen=True, slots=True)
class Decided:
    """A decision's whole effect: the answer, the transition, what the robot did."""

    answer: Answer
    step: Transition
    acted: Acted
    notes: tuple[str, ...] = ()


def _notes_of(command: Command, result: MotionResult) -> list[str]:
    notes = []
    if result.collided:
        notes.append("the robot reported a collision")
    if result.guard_stopped:
        notes.append("the motion guard stopped the robot early")
    if (
        isinstance(command, Move)
        and result.moved_m + 1e-6 < command.forward_m
        and not result.collided
    ):
        notes.append(
            f"the robot moved {result.moved_m:.2f} m of the {command.forward_m:.2f} m asked"
        )
    return notes


def act(hardware: Hardware, command: Command | None, clock: Callable[[], float]) -> Acted:
    """Execute ``command`` (None: nothing to do) through ``hardware``, and read the pose.

    Raises:
        HardwareClosedError: the episode halted the robot first (the command was not sent).
    """
    if command is None:
        return Acted()
    t = clock()
    try:
        result = hardware.execute(command)
    except HardwareClosedError:
        raise
    except Exception as err:  # a robot failure ends the episode, recorded
        return Acted(actuation_s=clock() - t, error=f"robot error: {error_text(err)}",
                     error_type=type(err).__name__)  # fmt: skip
    actuation = clock() - t
    if not isinstance(result, MotionResult):
        return Acted(
            actuation_s=actuation,
            error=f"robot error: execute() returned {type(result).__name__}, not a MotionResult",
            error_type="TypeError",
        )
    notes = _notes_of(command, result)
    pose = None
    if isinstance(hardware.robot, PoseReporter):
        try:
            pose = hardware.pose()
            if not isinstance(pose, Pose):
                raise InvalidInputError(f"pose(): expected a Pose, got {type(pose).__name__}")
        except Exception as err:  # the pose is optional (a halt may refuse it); noted
            pose = None
            notes.append(f"pose unavailable: {error_text(err)}")
    return Acted(motion=result, pose=pose, notes=tuple(notes), actuation_s=actuation)
