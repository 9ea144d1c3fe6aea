"""How the navigator schedules its work, apart from what the agent decides (``AgentConfig``,
the policy): streaming and early action, the schema sent, where tagging runs, the look-ahead,
and every deadline (``docs/navigator.md``, "Policy and scheduling").

Two runs with the same ``AgentConfig`` and different ``Scheduling`` ask the same questions and
decide the same way; only when the robot moves, how long a step takes, and what the server is
told about the reply's shape differ.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from . import _checks
from .errors import InvalidInputError

__all__ = ["SCHEDULING_KEYS", "Scheduling"]

SCHEDULING_KEYS = ("structured_output", "tagging", "look_ahead")
"""The settings that used to live in ``AgentConfig`` (trace headers and results files before
format 5 carry them in their ``config``; :meth:`Scheduling.split_legacy` takes them out)."""


def _seconds(name: str, value: float | None) -> float | None:
    return None if value is None else _checks.non_negative(f"Scheduling.{name}", value, "seconds")


@dataclass(frozen=True, slots=True)
class Scheduling:
    """The navigator's own settings.

    Attributes:
        structured_output: pass the decision's JSON Schema to the MLLM (strict structured
            output); off: free text, parsed just as strictly, never acted on early.
        tagging: ``"inline"`` (tags before the prompt, shown with each image, the paper's
            O^(3)) or ``"beside"`` (the tagger runs while the model decides; the tags join the
            next step's observed objects; docs/latency.md).
        look_ahead: with early action, start the next frontal step's capture as the motion ends.
        early_action: with a streaming MLLM, act on the reply's action keys (docs/latency.md).
        decision_timeout_s: the longest a decision's MLLM calls may take (None: no limit).
        tagging_timeout_s: the longest wait for a step's tags (None: ``decision_timeout_s``).
        halt_timeout_s: how long a halt waits for the robot's call in progress to return.
        join_timeout_s: how long the end of an episode waits for its background tasks.
        motion_timeout_s: the longest the step waits for an early motion (a background task)
            to return once its reply has ended (None: the robot adapter's own timeout bounds
            it); past it the episode ends as a robot error and the robot is halted.
        perception_timeout_s: the longest the next step waits for the look-ahead's views
            (None: no limit); past it the episode ends as a sensor error.
    """

    structured_output: bool = True
    tagging: str = "inline"
    look_ahead: bool = True
    early_action: bool = True
    decision_timeout_s: float | None = None
    tagging_timeout_s: float | None = None
    halt_timeout_s: float = 2.0
    join_timeout_s: float = 1.0
    motion_timeout_s: float | None = None
    perception_timeout_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("structured_output", "look_ahead", "early_action"):
            _checks.boolean(f"Scheduling.{name}", getattr(self, name))
        if self.tagging not in ("inline", "beside"):
            raise InvalidInputError(
                f"Scheduling.tagging: expected 'inline' or 'beside', got {self.tagging!r}"
            )
        for name in ("decision_timeout_s", "tagging_timeout_s", "motion_timeout_s",
                     "perception_timeout_s"):  # fmt: skip
            object.__setattr__(self, name, _seconds(name, getattr(self, name)))
        for name in ("halt_timeout_s", "join_timeout_s"):
            value = _checks.non_negative(f"Scheduling.{name}", getattr(self, name), "seconds")
            object.__setattr__(self, name, value)

    @property
    def tags_within_s(self) -> float | None:
        """The tagging deadline in force: its own, else the decision's."""
        return self.decision_timeout_s if self.tagging_timeout_s is None else self.tagging_timeout_s

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready settings (trace headers, results files)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Scheduling:
        """The settings :meth:`to_dict` wrote.

        Raises:
            InvalidInputError: an unknown setting or a bad value.
        """
        if not isinstance(data, dict):
            raise InvalidInputError(f"scheduling: expected a settings object, got {data!r:.80}")
        unknown = sorted(set(data) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise InvalidInputError(f"scheduling: unknown settings {unknown}")
        return cls(**data)

    @staticmethod
    def split_legacy(config: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
        """An older file's ``config`` (with :data:`SCHEDULING_KEYS` in it) as (the agent's
        settings, the scheduling settings it carried)."""
        agent = {k: v for k, v in config.items() if k not in SCHEDULING_KEYS}
        return agent, {k: config[k] for k in SCHEDULING_KEYS if k in config}
