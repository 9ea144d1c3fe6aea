"""How far the robot may drive: the free length of its corridor, and a guard for while it moves.

Pure functions over depth views (``docs/safety.md``). :func:`scan_obstacles`
pools the per-column nearest obstacles of all views of a step (one numba
call); :func:`corridor_clearance` gives the free travel of a disc robot of
radius ``robot_radius_m`` along a heading, and which obstacle limits it.
:class:`MotionGuard` re-checks the corridor on each new depth frame while a
forward motion runs. Frames and units are those of ``docs/conventions.md``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from . import _checks, _kernels
from .camera import View, wrap_deg
from .describe import DescriberConfig, ViewsScan, scan_views
from .errors import InvalidInputError

__all__ = [
    "NEAR_RING_M",
    "CorridorLimit",
    "GuardDecision",
    "MotionGuard",
    "ObstacleScan",
    "corridor_clearance",
    "merge_scans",
    "remember_obstacles",
    "remembered",
    "scan_obstacles",
    "warm_clearance",
]

CorridorStatus = Literal["obstacle", "range", "uncovered", "no_data"]


@dataclass(frozen=True, slots=True, eq=False)
class ObstacleScan:
    """The nearest obstacle along every image column of a step's views, pooled.

    Made by :func:`scan_obstacles` from depth views, or directly from any
    sensor that measures the nearest obstacle per azimuth (a 2-D laser scan:
    ``azimuth_deg`` from ``angle_min`` in steps of ``angle_increment``,
    ``distance_m`` its ranges with NaN for invalid returns).

    Attributes:
        azimuth_deg: float64 ``(N,)``, the azimuth of each column in the robot
            frame, degrees in (-180, 180], CCW positive; views concatenated.
        distance_m: float64 ``(N,)``, the nearest obstacle's ground distance
            in metres, ``max_range_m`` where the column saw only free space,
            NaN where it had no valid pixel.
        column_spacing_deg: the widest angle between neighbouring columns of
            any one view (the resolution of the scan).
        max_range_m: the describer's range (distances are clipped to it).
        covers: bool ``(N,)``: the column was observed now and counts toward
            the corridor's coverage; False for obstacle points remembered from
            earlier views (:func:`remember_obstacles`), which only limit. All
            True when omitted.
    """

    azimuth_deg: npt.NDArray[np.float64]
    distance_m: npt.NDArray[np.float64]
    column_spacing_deg: float
    max_range_m: float = 10.0
    covers: npt.NDArray[np.bool_] | None = None
    _azimuth_rad: npt.NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        azimuth = np.asarray(self.azimuth_deg, dtype=np.float64)
        distance = np.asarray(self.distance_m, dtype=np.float64)
        if azimuth.ndim != 1 or azimuth.shape != distance.shape or azimuth.size == 0:
            raise InvalidInputError(
                "ObstacleScan: expected non-empty 1-D azimuth_deg and distance_m of one length, "
                f"got shapes {azimuth.shape} and {distance.shape}"
            )
        if not np.all(np.isfinite(azimuth)):
            raise InvalidInputError("ObstacleScan.azimuth_deg: expected finite degrees")
        if np.any(distance[~np.isnan(distance)] < 0.0):
            raise InvalidInputError("ObstacleScan.distance_m: expected distances >= 0 or NaN")
        spacing = _checks.finite("ObstacleScan.column_spacing_deg", self.column_spacing_deg)
        if not 0.0 < spacing <= 180.0:
            raise InvalidInputError(
                f"ObstacleScan.column_spacing_deg: expected an angle in (0, 180], got {spacing!r}"
            )
        max_range = _checks.finite("ObstacleScan.max_range_m", self.max_range_m)
        if max_range <= 0.0:
            raise InvalidInputError(f"ObstacleScan.max_range_m: expected > 0, got {max_range!r}")
        distance = np.minimum(distance, max_range)  # NaN stays NaN; +inf is free up to the range
        if np.any(np.abs(azimuth) > 180.0):  # into (-180, 180], as wrap_deg does
            azimuth = azimuth - 360.0 * np.ceil((azimuth - 180.0) / 360.0)
        radians = np.radians(azimuth)
        if self.covers is None:
            covers = np.ones(azimuth.shape, np.bool_)
        else:
            covers = np.asarray(self.covers)
            if covers.dtype != np.bool_ or covers.shape != azimuth.shape:
                raise InvalidInputError(
                    f"ObstacleScan.covers: expected a bool array of shape {azimuth.shape}, "
                    f"got {covers.dtype} {covers.shape}"
                )
        object.__setattr__(self, "covers", covers)
        for array in (azimuth, distance, radians, covers):
            if array.flags.writeable:
                array.flags.writeable = False
        object.__setattr__(self, "azimuth_deg", azimuth)
        object.__setattr__(self, "distance_m", distance)
        object.__setattr__(self, "column_spacing_deg", spacing)
        object.__setattr__(self, "max_range_m", max_range)
        object.__setattr__(self, "_azimuth_rad", radians)

    def __len__(self) -> int:
        return int(self.distance_m.shape[0])


def scan_obstacles(
    views: Sequence[View] | ViewsScan, config: DescriberConfig | None = None
) -> ObstacleScan:
    """The per-column nearest obstacles of ``views`` (or of their :func:`scan_views` scan, the
    one the describer used), pooled in the robot frame.

    The same column values the describer bins (obstacle band, bottom half,
    ``max_range_m`` of ``config``), over each view's whole width.

    Raises:
        InvalidInputError: ``views`` is empty, holds a non-View or a View
            without depth, a camera too low for the obstacle band, or
            ``config`` is not a DescriberConfig.
    """
    scan = views if isinstance(views, ViewsScan) else scan_views(views, config)
    return ObstacleScan(
        np.degrees(scan.azimuth_rad),
        scan.distance_m,
        scan.column_spacing_deg,
        scan.config.max_range_m,
    )


def remembered(scans: Sequence[ObstacleScan], motion: Any, keep: int) -> list[ObstacleScan]:
    """The first ``keep`` of ``scans`` (newest first), moved into the robot's frame after
    ``motion`` (a :class:`~fastsmartway.MotionResult`, or None when nothing moved)."""
    turned, moved = (0.0, 0.0) if motion is None else (motion.turned_deg, motion.moved_m)
    return [remember_obstacles(scan, turned, moved) for scan in list(scans)[:keep]]


def remember_obstacles(
    scan: ObstacleScan, turned_deg: float, moved_m: float, *, within_m: float = 4.0
) -> ObstacleScan:
    """The obstacle points of ``scan`` seen from where the robot is after a move.

    The robot turned ``turned_deg`` (CCW) on the spot, then drove ``moved_m``
    straight ahead (a :class:`~fastsmartway.MotionResult`). Only obstacle
    points are kept (columns that saw free space or nothing say nothing
    about the new place), those within ``within_m`` of the new position;
    they do not count toward coverage (``covers`` False). A camera whose
    field of view misses the floor near the robot cannot see a low obstacle
    it stands next to: remembering what the earlier views saw keeps the
    corridor check honest there (``docs/safety.md``).

    Raises:
        InvalidInputError: a value is not finite.
    """
    turn = math.radians(_checks.finite("turned_deg", turned_deg))
    moved = _checks.finite("moved_m", moved_m)
    within = _checks.non_negative("within_m", within_m)
    keep = ~np.isnan(scan.distance_m) & (scan.distance_m < scan.max_range_m)
    g = scan.distance_m[keep]
    a = scan._azimuth_rad[keep] - turn
    x = g * np.cos(a) - moved
    y = g * np.sin(a)
    distance = np.hypot(x, y)
    near = distance <= within
    azimuth = np.degrees(np.arctan2(y[near], x[near]))
    if azimuth.size == 0:
        azimuth, distance = np.zeros(1), np.full(1, scan.max_range_m)  # one harmless point
    else:
        distance = distance[near]
    return ObstacleScan(
        azimuth,
        distance,
        scan.column_spacing_deg,
        scan.max_range_m,
        np.zeros(azimuth.shape, np.bool_),
    )


def merge_scans(*scans: ObstacleScan) -> ObstacleScan:
    """One scan of all the columns and points of ``scans`` (coverage from those that cover).

    Raises:
        InvalidInputError: no scan given.
    """
    if not scans:
        raise InvalidInputError("scans: expected at least one ObstacleScan, got none")
    if len(scans) == 1:
        return scans[0]
    return ObstacleScan(
        np.concatenate([s.azimuth_deg for s in scans]),
        np.concatenate([s.distance_m for s in scans]),
        max(s.column_spacing_deg for s in scans),
        max(s.max_range_m for s in scans),
        np.concatenate([s.covers for s in scans]),
    )


@dataclass(frozen=True, slots=True)
class CorridorLimit:
    """The free travel along one heading and what limits it.

    Attributes:
        heading_deg: the drive direction, robot frame, degrees in (-180, 180].
        free_m: how far the robot's centre may travel, metres (0 when the
            corridor is uncovered or blind; +inf only for an empty corridor).
        status: ``"obstacle"`` (an obstacle column limits it), ``"range"``
            (free as far as the sensor sees), ``"uncovered"`` (part of the
            corridor lies outside the views) or ``"no_data"`` (a column in it
            had no valid depth).
        azimuth_deg, distance_m: the limiting (or blind) column's azimuth and
            ground distance, None when no column is to blame.
    """

    heading_deg: float
    free_m: float
    status: CorridorStatus
    azimuth_deg: float | None = None
    distance_m: float | None = None


NEAR_RING_M = 0.45
"""Radius of the near ring around the robot's centre, metres (``docs/safety.md``): corridor
points closer than this at azimuths the views do not cover are assumed free."""


def corridor_window_deg(robot_radius_m: float, near_ring_m: float = NEAR_RING_M) -> float:
    """Half the angle the corridor spans beyond the near ring: ``asin(radius / ring)``."""
    if near_ring_m <= robot_radius_m:
        return 90.0
    return math.degrees(math.asin(robot_radius_m / near_ring_m))


def corridor_clearance(
    scan: ObstacleScan,
    heading_deg: float,
    *,
    robot_radius_m: float = 0.18,
    safety_margin_m: float = 0.25,
    side_margin_m: float = 0.05,
    near_ring_m: float = NEAR_RING_M,
) -> CorridorLimit:
    """How far a disc robot may drive along ``heading_deg`` without touching a scanned obstacle.

    A column's obstacle at ground distance ``g`` and angle ``d`` off the
    heading is in the corridor when ``g |sin d| < robot_radius_m +
    side_margin_m`` (widened by the scan's column spacing); the free travel
    is the minimum over those columns of ``g cos d`` minus that inflated
    disc's extent toward the point, minus the rest of ``safety_margin_m``: the
    robot's edge stops ``safety_margin_m`` short of an obstacle dead ahead and
    passes every other at least ``side_margin_m`` away. The corridor beyond ``near_ring_m`` from the robot's centre
    must lie within the scanned columns, and every column there must have
    data; otherwise the free travel is 0.

    Args:
        scan: the step's columns (:func:`scan_obstacles`).
        heading_deg: the drive direction relative to the robot, CCW positive.
        robot_radius_m: the robot's footprint radius, metres (> 0).
        safety_margin_m: the gap kept between the robot's edge and an
            obstacle ahead, metres (>= 0).
        side_margin_m: the gap kept beside the robot while it passes an
            obstacle, metres (0 <= side <= ``safety_margin_m`` is sensible).
        near_ring_m: the near ring's radius (> ``robot_radius_m`` for any
            coverage short of 180 degrees).

    Raises:
        InvalidInputError: a value is not finite or out of range.
    """
    heading = wrap_deg(_checks.finite("heading_deg", heading_deg))
    radius = _checks.non_negative("robot_radius_m", robot_radius_m)
    if radius <= 0.0:
        raise InvalidInputError(
            f"robot_radius_m: expected a radius > 0 metres, got {robot_radius_m!r}"
        )
    margin = _checks.non_negative("safety_margin_m", safety_margin_m)
    side = _checks.non_negative("side_margin_m", side_margin_m)
    ring = _checks.non_negative("near_ring_m", near_ring_m)
    window = math.radians(corridor_window_deg(radius + side, ring))
    spacing = math.radians(scan.column_spacing_deg)
    free, index, status = _kernels.corridor(
        scan._azimuth_rad,
        scan.distance_m,
        scan.covers,
        math.radians(heading),
        radius,
        margin,
        side,
        window,
        max(1.5 * spacing, 1e-6),
        spacing,
    )
    if status == 1:
        return CorridorLimit(heading, 0.0, "uncovered")
    azimuth = None if index < 0 else float(scan.azimuth_deg[index])
    distance = None if index < 0 else float(scan.distance_m[index])
    if status == 2:
        return CorridorLimit(heading, 0.0, "no_data", azimuth, None)
    if distance is not None and distance >= scan.max_range_m:
        return CorridorLimit(heading, float(free), "range", azimuth, distance)
    return CorridorLimit(heading, float(free), "obstacle", azimuth, distance)


@dataclass(frozen=True, slots=True)
class GuardDecision:
    """What the guard allows from now on.

    Attributes:
        stop: stop now: the corridor closed before the commanded distance.
        allowed_m: metres the robot may still drive from where it is (never
            more than what remains of the command; 0 when ``stop``).
        limit: the corridor check it was decided on.
    """

    stop: bool
    allowed_m: float
    limit: CorridorLimit


@dataclass(frozen=True, slots=True)
class MotionGuard:
    """Re-checks the drive corridor on each depth frame while a forward motion runs.

    Pure and stateless: give it the command, the newest frame(s) and how far
    the robot has come; it answers how much further it may go. A robot
    adapter calls :meth:`check` at camera rate from its control loop, with
    or without a :class:`~fastsmartway.Navigator` (``docs/safety.md``).

    Args:
        robot_radius_m: the robot's footprint radius, metres.
        safety_margin_m: the gap kept between the robot's edge and obstacles
            while moving, metres; smaller than the planner's (the guard is the
            last line of defence, and stops only for what the plan missed).
        side_margin_m: the gap kept beside the robot while it passes obstacles.
        stop_within_m: an allowance below this (with more of the command
            left) is a stop.
        describer: the obstacle band and range the frames are scanned with.
    """

    robot_radius_m: float = 0.18
    safety_margin_m: float = 0.05
    side_margin_m: float = 0.02
    stop_within_m: float = 0.02
    describer: DescriberConfig = field(default_factory=DescriberConfig)

    def __post_init__(self) -> None:
        radius = _checks.non_negative("MotionGuard.robot_radius_m", self.robot_radius_m)
        if radius <= 0.0:
            raise InvalidInputError(
                f"MotionGuard.robot_radius_m: expected a radius > 0 metres, got {radius!r}"
            )
        for name in ("safety_margin_m", "side_margin_m", "stop_within_m"):
            _checks.non_negative(f"MotionGuard.{name}", getattr(self, name))
        if not isinstance(self.describer, DescriberConfig):
            raise InvalidInputError(
                "MotionGuard.describer: expected a DescriberConfig, "
                f"got {type(self.describer).__name__}"
            )

    def check(
        self,
        forward_m: float,
        views: View | Sequence[View],
        moved_m: float,
        *,
        heading_deg: float = 0.0,
    ) -> GuardDecision:
        """The allowance for the rest of a forward motion, from the newest depth frame(s).

        Args:
            forward_m: the commanded forward distance, metres.
            views: the newest depth view(s), yaws relative to the robot now.
            moved_m: metres driven since the command started.
            heading_deg: the drive line relative to the robot's current
                heading (minus the yaw drift since the turn; 0 for none).

        Raises:
            InvalidInputError: bad distances, or views the describer rejects.
        """
        forward = _checks.non_negative("forward_m", forward_m)
        moved = _checks.non_negative("moved_m", moved_m)
        remaining = max(0.0, forward - moved)
        frames = [views] if isinstance(views, View) else list(views)
        limit = corridor_clearance(
            scan_obstacles(frames, self.describer),
            heading_deg,
            robot_radius_m=self.robot_radius_m,
            safety_margin_m=self.safety_margin_m,
            side_margin_m=self.side_margin_m,
        )
        allowed = min(remaining, limit.free_m)
        stop = remaining > self.stop_within_m and allowed < self.stop_within_m
        return GuardDecision(stop, 0.0 if stop else allowed, limit)


def warm_clearance(config: DescriberConfig | None = None) -> None:
    """Compile the clearance's kernels (the corridor and the column scan the motion guard uses),
    or load them from numba's disk cache. :func:`fastsmartway.warmup` calls it."""
    from .camera import Intrinsics

    intrinsics = Intrinsics.from_hfov(4, 4, 90.0)
    depth = np.ones((4, 4), np.float32)
    frames = [View(depth=depth, intrinsics=intrinsics, yaw_deg=yaw) for yaw in (30.0, 0.0, -30.0)]
    config = DescriberConfig() if config is None else config
    corridor_clearance(scan_obstacles(frames, config), 0.0)
    MotionGuard(describer=config).check(1.0, frames[1], 0.0)


def __getattr__(name: str) -> Any:  # 0.2's scan-taking name, for one release
    return _checks.renamed(__name__, name, {"obstacles_of": scan_obstacles})
