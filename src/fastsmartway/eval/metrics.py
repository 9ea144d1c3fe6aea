"""VLN-CE's navigation metrics as pure functions of plain sequences of 3-D positions.

Definitions follow VLN-CE (``habitat_extensions/measures.py``); see
``docs/evaluation.md`` for where peers differ and how to select their variant.
Distances to the goal come through an injected function (the simulator's
geodesic distance); :func:`euclidean_distance` is the explicit fallback.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import InvalidInputError
from . import _dtw

__all__ = [
    "DTW_MODES",
    "PROTOCOLS",
    "SUCCESS_DISTANCE_M",
    "Distance",
    "SuccessRule",
    "dtw",
    "euclidean_distance",
    "navigation_error",
    "ndtw",
    "oracle_success",
    "path_length",
    "sdtw",
    "spl",
    "success",
]

SUCCESS_DISTANCE_M = 3.0
Position = Sequence[float] | npt.NDArray[np.float64]
Distance = Callable[[Any, Any], float]


def _points(positions: Any, name: str) -> npt.NDArray[np.float64]:
    try:
        array = np.asarray(positions, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InvalidInputError(
            f"{name}: expected a sequence of 3-D positions, got {positions!r:.80}"
        ) from err
    if array.ndim != 2 or array.shape[1] != 3 or array.shape[0] == 0:
        raise InvalidInputError(
            f"{name}: expected a non-empty (n, 3) sequence of positions, got shape {array.shape}"
        )
    if not np.all(np.isfinite(array)):
        raise InvalidInputError(f"{name}: positions must be finite")
    return array


def _point(position: Any, name: str) -> npt.NDArray[np.float64]:
    point: npt.NDArray[np.float64] = _points([position], name)[0]
    return point


def euclidean_distance(a: Position, b: Position) -> float:
    """Straight-line distance between two 3-D positions (metres)."""
    return float(np.linalg.norm(_point(a, "a") - _point(b, "b")))


def navigation_error(position: Position, goal: Position, distance: Distance) -> float:
    """NE: the distance from the final ``position`` to the ``goal``, by ``distance``
    (the simulator's geodesic distance; :func:`euclidean_distance` when chosen explicitly)."""
    if not callable(distance):
        raise InvalidInputError(f"distance: expected a function (a, b) -> metres, got {distance!r}")
    return float(distance(_point(position, "position"), _point(goal, "goal")))


def _within(value: float, threshold: float, inclusive: bool) -> bool:
    return value <= threshold if inclusive else value < threshold


def success(
    navigation_error_m: float,
    stop_called: bool,
    *,
    success_distance: float = SUCCESS_DISTANCE_M,
    require_stop: bool = True,
    inclusive: bool = False,
) -> float:
    """SR of one episode: 1.0 when the agent called stop and NE < 3.0 (VLN-CE), else 0.0.

    ``require_stop=False, inclusive=True`` gives the ``<= 3.0`` without-stop
    variant some peers use (see docs/evaluation.md).
    """
    if require_stop and not stop_called:
        return 0.0
    return 1.0 if _within(float(navigation_error_m), success_distance, inclusive) else 0.0


def oracle_success(
    positions: Sequence[Position],
    goal: Position,
    distance: Distance,
    *,
    success_distance: float = SUCCESS_DISTANCE_M,
    inclusive: bool = False,
) -> float:
    """OSR: 1.0 when any visited position came within ``success_distance`` of the goal."""
    points = _points(positions, "positions")
    target = _point(goal, "goal")
    return (
        1.0
        if any(_within(float(distance(p, target)), success_distance, inclusive) for p in points)
        else 0.0
    )


def path_length(positions: Sequence[Position]) -> float:
    """TL: the sum of Euclidean steps between consecutive positions (metres)."""
    points = _points(positions, "positions")
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum()) if len(points) > 1 else 0.0


def spl(success_value: float, start_goal_distance: float, trajectory_length: float) -> float:
    """SPL = SR * d0 / max(d0, TL), with d0 the start-goal geodesic distance."""
    d0 = float(start_goal_distance)
    if not (math.isfinite(d0) and d0 >= 0.0):
        raise InvalidInputError(
            f"start_goal_distance: expected a distance >= 0, got {start_goal_distance!r}"
        )
    longest = max(d0, float(trajectory_length))
    if longest == 0.0:
        return float(success_value)
    return float(success_value) * d0 / longest


def _deduplicated(points: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = np.any(points[1:] != points[:-1], axis=1)
    return points[keep]


DTW_MODES = ("exact", "fastdtw")


def _euclidean(a: Any, b: Any) -> float:
    return float(np.linalg.norm(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)))


def dtw(
    path: Sequence[Position] | npt.NDArray[np.float64],
    reference: Sequence[Position] | npt.NDArray[np.float64],
    *,
    mode: str = "exact",
) -> float:
    """Dynamic time warping distance with Euclidean cost.

    ``mode="exact"`` (the default): exact DTW (numba, O(n*m) time, O(m)
    memory). ``mode="fastdtw"``: VLN-CE's call, ``fastdtw(path, reference,
    dist=euclidean)`` with fastdtw's default radius 1, an approximation that
    never underestimates (the optional extra ``fastsmartway[fastdtw]``).

    Raises:
        InvalidInputError: bad positions, an unknown mode, or fastdtw missing.
    """
    points, ref = _points(path, "path"), _points(reference, "reference")
    if mode == "exact":
        return float(_dtw.dtw_distance(points, ref))
    if mode == "fastdtw":
        try:
            from fastdtw import fastdtw
        except ImportError as err:
            raise InvalidInputError(
                "dtw mode 'fastdtw' needs the optional package: pip install 'fastsmartway[fastdtw]'"
            ) from err
        distance, _ = fastdtw(points, ref, dist=_euclidean)
        return float(distance)
    raise InvalidInputError(f"mode: expected one of {DTW_MODES}, got {mode!r}")


def ndtw(
    path: Sequence[Position],
    reference: Sequence[Position],
    *,
    success_distance: float = SUCCESS_DISTANCE_M,
    mode: str = "exact",
    deduplicate: bool = True,
) -> float:
    """nDTW = exp(-DTW(P, R) / (len(R) * success_distance)).

    ``path`` (the agent's positions) has consecutive duplicates removed first
    (turning in place adds none), as VLN-CE does, unless ``deduplicate`` is False (Open-Nav);
    ``reference`` is the dense ground-truth locations. ``mode`` is the DTW of :func:`dtw`.
    """
    points = _points(path, "path")
    if deduplicate:
        points = _deduplicated(points)
    ref = _points(reference, "reference")
    return float(math.exp(-dtw(points, ref, mode=mode) / (len(ref) * success_distance)))


@dataclass(frozen=True, slots=True)
class SuccessRule:
    """A protocol's metric rules: NE threshold, whether stop must be called, < or <=, and
    the rules of nDTW and OSR it implies.

    Attributes:
        deduplicate: nDTW drops consecutive duplicate positions first (VLN-CE's measures);
            Open-Nav's evaluation does not.
        oracle_at: OSR over every position the agent passed (``"path"``, VLN-CE) or only the
            positions where a decision ended (``"decisions"``, Open-Nav's).
    """

    name: str
    success_distance: float
    require_stop: bool
    inclusive: bool
    source: str
    deduplicate: bool = True
    oracle_at: str = "path"

    def describe(self) -> str:
        comparison = "<=" if self.inclusive else "<"
        stop = "stop called and " if self.require_stop else ""
        extra = ("" if self.deduplicate else "; nDTW without de-duplication") + (
            "" if self.oracle_at == "path" else "; OSR at decision endpoints"
        )
        return (
            f"{self.name}: {stop}NE {comparison} {self.success_distance:g} m{extra} ({self.source})"
        )


PROTOCOLS: dict[str, SuccessRule] = {
    rule.name: rule
    for rule in (
        SuccessRule("vlnce", 3.0, True, False, "VLN-CE's measures.py, geodesic NE"),
        SuccessRule(
            "smartway", 3.0, True, True, "SmartWay's evaluation, unverified: no public code"
        ),
        SuccessRule(
            "opennav",
            3.0,
            False,
            True,
            "Open-Nav's evaluation: no stop needed",
            deduplicate=False,
            oracle_at="decisions",
        ),
        SuccessRule("real_robot", 2.0, True, False, "the paper's real-robot runs"),
    )
}
"""The success presets by name (``docs/evaluation.md``)."""


def sdtw(success_value: float, ndtw_value: float) -> float:
    """SDTW = SR * nDTW."""
    return float(success_value) * float(ndtw_value)
