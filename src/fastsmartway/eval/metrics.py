"""VLN-CE's navigation metrics as pure functions of plain sequences of 3-D positions.

Definitions follow VLN-CE (``habitat_extensions/measures.py``); see
``docs/evaluation.md`` for where peers differ and how to select their variant.
Distances to the goal come through an injected function (the simulator's
geodesic distance); :func:`euclidean_distance` is the explicit fallback.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import InvalidInputError
from . import _dtw

__all__ = [
    "SUCCESS_DISTANCE_M",
    "Distance",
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


def dtw(path: Sequence[Position], reference: Sequence[Position]) -> float:
    """Exact dynamic time warping distance with Euclidean cost (numba, O(n*m) time, O(m) memory)."""
    return float(_dtw.dtw_distance(_points(path, "path"), _points(reference, "reference")))


def ndtw(
    path: Sequence[Position],
    reference: Sequence[Position],
    *,
    success_distance: float = SUCCESS_DISTANCE_M,
) -> float:
    """nDTW = exp(-DTW(P, R) / (len(R) * success_distance)).

    ``path`` (the agent's positions) has consecutive duplicates removed first
    (turning in place adds none), as VLN-CE does; ``reference`` is the dense
    ground-truth locations.
    """
    points = _deduplicated(_points(path, "path"))
    ref = _points(reference, "reference")
    return float(math.exp(-_dtw.dtw_distance(points, ref) / (len(ref) * success_distance)))


def sdtw(success_value: float, ndtw_value: float) -> float:
    """SDTW = SR * nDTW."""
    return float(success_value) * float(ndtw_value)
