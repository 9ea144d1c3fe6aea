"""The step's action options A-E, in one table: letter, the words offered, and the motion.

Templates (the words), the parser (which letters need a ``Degree``) and the
agent (how a letter becomes a :class:`~fastsmartway.Move`) all read this
table; nothing else spells the options out (``docs/design.md``, "Actions").
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Literal

__all__ = ["ACTION_OPTIONS", "OPTIONS", "ActionOption", "Motion"]

Motion = Literal["toward_image", "turn_left", "turn_right", "turn_around", "stop"]


@dataclass(frozen=True, slots=True)
class ActionOption:
    """One action option of a frontal step.

    Attributes:
        letter: ``"A"`` .. ``"E"``, the value of the reply's ``Action Option``.
        meaning: the words the step prompt offers for it.
        motion: how the agent executes it: turn to the selected image's yaw
            then drive (``toward_image``), turn by +``Degree`` / -``Degree``
            then drive (``turn_left`` / ``turn_right``), turn 180 degrees
            without driving (``turn_around``), or end the episode (``stop``).
        needs_degree: the reply must carry a ``Degree`` (and must not otherwise).
        drives: the option may move the robot forward (its Safe Distance is used).
    """

    letter: str
    meaning: str
    motion: Motion
    needs_degree: bool = False
    drives: bool = False


ACTION_OPTIONS: Mapping[str, ActionOption] = MappingProxyType(
    {
        option.letter: option
        for option in (
            ActionOption(
                "A",
                "go toward the selected image (turn to face it, then go forward)",
                "toward_image",
                drives=True,
            ),
            ActionOption(
                "B",
                "turn left by Degree degrees, then go forward",
                "turn_left",
                needs_degree=True,
                drives=True,
            ),
            ActionOption(
                "C",
                "turn right by Degree degrees, then go forward",
                "turn_right",
                needs_degree=True,
                drives=True,
            ),
            ActionOption("D", "turn around (180 degrees) without moving forward", "turn_around"),
            ActionOption("E", "stop: the destination is reached", "stop"),
        )
    }
)
"""Every action option, by letter, in the order offered."""

OPTIONS = "".join(ACTION_OPTIONS)
"""All option letters, ``"ABCDE"``."""
