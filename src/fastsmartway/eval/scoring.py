"""How an episode is scored, as one object: the success rule, the DTW mode and the distance,
and the one function that turns positions into VLN-CE's metrics (``docs/evaluation.md``)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from ..errors import InvalidInputError
from . import metrics
from .metrics import SuccessRule

__all__ = ["DistanceKind", "Scores", "Scoring", "score_path"]

DistanceKind = Literal["geodesic", "euclidean"]
Position = Sequence[float]


@dataclass(frozen=True, slots=True)
class Scoring:
    """Everything that decides an episode's numbers.

    Attributes:
        rule: the success rule (a named preset of ``metrics.PROTOCOLS`` or a custom one,
            ``name`` None).
        dtw: ``"exact"`` or ``"fastdtw"`` (VLN-CE's, an optional extra).
        distance: ``"geodesic"`` (the environment's) or ``"euclidean"`` (explicit fallback).
    """

    rule: SuccessRule
    dtw: str = "exact"
    distance: DistanceKind = "geodesic"

    def __post_init__(self) -> None:
        if not isinstance(self.rule, SuccessRule):
            raise InvalidInputError(f"rule: expected a SuccessRule, got {type(self.rule).__name__}")
        if self.dtw not in metrics.DTW_MODES:
            raise InvalidInputError(f"dtw: expected one of {metrics.DTW_MODES}, got {self.dtw!r}")
        if self.distance not in ("geodesic", "euclidean"):
            raise InvalidInputError(
                f"distance: expected 'geodesic' or 'euclidean', got {self.distance!r}"
            )

    @classmethod
    def make(
        cls,
        protocol: str | None = None,
        *,
        success_distance: float = metrics.SUCCESS_DISTANCE_M,
        require_stop: bool = True,
        inclusive: bool = False,
        dtw: str = "exact",
        distance: DistanceKind = "geodesic",
    ) -> Scoring:
        """A scoring from a named protocol, or from a custom success rule when ``protocol`` is
        None. A custom rule that is VLN-CE's (the keywords' defaults) is the ``vlnce`` preset,
        so a report says which rule it used (docs/evaluation.md, "Success presets").

        Raises:
            InvalidInputError: an unknown protocol, DTW mode or distance.
        """
        if protocol is not None:
            rule = metrics.PROTOCOLS.get(protocol)
            if rule is None:
                raise InvalidInputError(
                    f"protocol: expected one of {', '.join(metrics.PROTOCOLS)}, got {protocol!r}"
                )
        else:
            rule = SuccessRule("custom", success_distance, require_stop, inclusive, "custom")
            vlnce = metrics.PROTOCOLS["vlnce"]
            if dataclasses.replace(rule, name=vlnce.name, source=vlnce.source) == vlnce:
                rule = vlnce
        return cls(rule, dtw, distance)

    @property
    def protocol(self) -> str | None:
        """The preset's name, None for a custom rule."""
        return None if self.rule.name == "custom" else self.rule.name

    def to_dict(self) -> dict[str, Any]:
        """The settings a results file records (and compares on resume)."""
        return {
            "protocol": self.protocol,
            "dtw": self.dtw,
            "distance": self.distance,
            "success_distance": self.rule.success_distance,
            "require_stop": self.rule.require_stop,
            "inclusive": self.rule.inclusive,
            "deduplicate": self.rule.deduplicate,
            "oracle_at": self.rule.oracle_at,
        }


@dataclass(frozen=True, slots=True)
class Scores:
    """One episode's metrics (fractions for SR, SPL, nDTW, SDTW, OSR; metres for the rest)."""

    success: float
    spl: float
    ndtw: float
    sdtw: float
    oracle_success: float
    navigation_error: float
    path_length: float
    start_goal_distance: float


def score_path(
    positions: Sequence[Position],
    reference: Sequence[Position],
    goal: Position,
    stop_called: bool,
    shortest_m: float,
    measure: Callable[[Any, Any], float],
    scoring: Scoring,
    endpoints: Sequence[Position] | None = None,
) -> Scores:
    """The metrics of one episode's path (every position it passed through), VLN-CE's way.

    Args:
        positions: the agent's positions, start first.
        reference: the reference path (dense ground truth when the dataset has it).
        goal: the goal position.
        stop_called: the agent called stop.
        shortest_m: the shortest start-goal distance, SPL's denominator.
        measure: distance between two positions (geodesic or euclidean).
        scoring: the rule.
        endpoints: the positions where each decision's motion ended (start first), for a
            rule whose OSR is taken there (``oracle_at="decisions"``); None: ``positions``.
    """
    rule = scoring.rule
    ne = metrics.navigation_error(positions[-1], goal, measure)
    sr = metrics.success(
        ne, stop_called, success_distance=rule.success_distance,
        require_stop=rule.require_stop, inclusive=rule.inclusive,
    )  # fmt: skip
    tl = metrics.path_length(positions)
    ndtw = metrics.ndtw(
        positions, reference, success_distance=rule.success_distance, mode=scoring.dtw,
        deduplicate=rule.deduplicate,
    )  # fmt: skip
    visited = endpoints if rule.oracle_at == "decisions" and endpoints else positions
    osr = metrics.oracle_success(
        visited, goal, measure, success_distance=rule.success_distance, inclusive=rule.inclusive
    )
    return Scores(sr, metrics.spl(sr, shortest_m, tl), ndtw, metrics.sdtw(sr, ndtw), osr, ne, tl,
                  shortest_m)  # fmt: skip
