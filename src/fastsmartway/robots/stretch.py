"""Hello Robot Stretch (the paper's platform) as the navigator's Sensor, Robot and PoseReporter.

Every call to the robot goes through a small seam, :class:`StretchBody`, which
``stretch_body.robot.Robot`` satisfies as it is (the calls and their signatures are those of
stretch_body's own source: ``base.translate_by(x_m, v_m=None, a_m=None, ...)``,
``base.rotate_by(x_r, v_r=None, a_r=None, ...)``, ``base.wait_until_at_setpoint(timeout=15.0)``,
``base.status['x' | 'y' | 'theta']``, ``head.move_to(joint, x_r, v_r=None, a_r=None)``,
``head.get_joint(name).wait_until_at_setpoint(timeout=15.0)``, ``push_command()``,
``pull_status()``). The camera is any ``capture(yaw_deg) -> View`` (a RealSense on the head:
:class:`~fastsmartway.robots.realsense.RealSenseCamera`). See ``docs/robots.md``; this adapter
has only been run against a stand-in of the seam, never on a robot.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Any, Protocol

from .._checks import non_negative
from ..camera import View, wrap_deg
from ..clearance import MotionGuard
from ..errors import InvalidInputError
from ..protocols import Command, MotionResult, Pose, Stop

__all__ = ["StretchBody", "StretchRobot", "open_stretch"]

PAN_LIMITS_DEG = (-231.0, 99.0)
"""stretch_body's default head_pan range (-4.04 .. 1.73 rad); yaws beyond it turn the base."""


class StretchBody(Protocol):
    """The part of ``stretch_body.robot.Robot`` the adapter uses (``base``, ``head`` and these)."""

    base: Any
    head: Any

    def push_command(self) -> None: ...

    def pull_status(self) -> None: ...


def open_stretch() -> StretchBody:
    """``stretch_body.robot.Robot()``, started.

    Raises:
        InvalidInputError: stretch_body is not installed, or the robot does not start.
    """
    try:
        import stretch_body.robot
    except ImportError as err:
        raise InvalidInputError(
            "the Stretch adapter needs hello-robot-stretch-body on the robot's computer "
            "(pip install hello-robot-stretch-body)"
        ) from err
    robot = stretch_body.robot.Robot()
    if robot.startup() is False:
        raise InvalidInputError(
            "stretch_body: the robot did not start (is another process using it?)"
        )
    body: StretchBody = robot
    return body


class StretchRobot:
    """The Stretch base and head camera behind the Sensor, Robot and PoseReporter protocols.

    Args:
        body: the robot (:func:`open_stretch`, or a stand-in with the same calls).
        capture: ``capture(yaw_deg) -> View`` from the head camera, the view labelled with the
            yaw it looks along (relative to the base).
        guard: re-checks the corridor on each frame while translating.
        pan_sign: +1 when a positive head_pan turns the camera to the robot's left (CCW);
            check it on your robot with a dry run before driving.
        tilt_deg: the head tilt for every view (positive down: the views' pitch).
        dry_run: observe, describe and ask, but never move the base (the head still pans).
        timeout_s: the longest wait for one motion.
        clock, sleep: time sources (tests inject fakes).
    """

    def __init__(
        self,
        body: StretchBody,
        capture: Callable[[float], View],
        *,
        guard: MotionGuard | None = None,
        pan_sign: float = 1.0,
        tilt_deg: float = 0.0,
        dry_run: bool = False,
        timeout_s: float = 30.0,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if pan_sign not in (1.0, -1.0, 1, -1):
            raise InvalidInputError(f"pan_sign: expected +1 or -1, got {pan_sign!r}")
        self.body, self.capture = body, capture
        self.guard = MotionGuard() if guard is None else guard
        self.pan_sign, self.tilt_deg = float(pan_sign), float(tilt_deg)
        self.dry_run = bool(dry_run)
        self.timeout_s = non_negative("timeout_s", timeout_s, "seconds")
        self.clock, self.sleep = clock, sleep
        self.log: list[str] = []

    # -- the head ----------------------------------------------------------------------------

    def _pan(self, yaw_deg: float) -> None:
        head = self.body.head
        head.move_to("head_pan", math.radians(self.pan_sign * yaw_deg))
        head.move_to("head_tilt", -math.radians(self.tilt_deg))
        self.body.push_command()
        head.get_joint("head_pan").wait_until_at_setpoint(timeout=self.timeout_s)

    def _turn_base(self, turn_deg: float) -> None:
        if not turn_deg:
            return
        self.body.base.rotate_by(math.radians(turn_deg))
        self.body.push_command()
        self.body.base.wait_until_at_setpoint(timeout=self.timeout_s)

    @staticmethod
    def _head_pan_for(yaw_deg: float) -> float | None:
        """The head pan (degrees) that looks along ``yaw_deg``, or None beyond the pan range."""
        low, high = PAN_LIMITS_DEG
        for pan in (wrap_deg(yaw_deg), wrap_deg(yaw_deg) - 360.0):
            if low <= pan <= high:
                return pan
        return None

    def observe(self, yaws_deg: Sequence[float]) -> list[View]:
        """Views at ``yaws_deg`` (CCW from the base's heading).

        When the head's pan range holds every yaw (the three frontal views), only the head
        pans. Otherwise (a 12-view panorama: 120 degrees is beyond stretch_body's pan range)
        the base turns to each yaw with the head straight, and turns back at the end, so the
        heading is the same after the call; a dry run refuses that, as it never moves the base.
        """
        yaws = [float(y) for y in yaws_deg]
        pans = [self._head_pan_for(y) for y in yaws]
        views: list[View] = []
        if all(p is not None for p in pans):
            try:
                for yaw, pan in zip(yaws, pans, strict=True):
                    assert pan is not None
                    self._pan(pan)
                    views.append(self.capture(yaw))
            finally:
                self._pan(0.0)
            return views
        if self.dry_run:
            raise InvalidInputError(
                f"yaws {yaws}: beyond the head's pan range, and a dry run does not turn the base"
            )
        heading = 0.0
        try:
            self._pan(0.0)
            for yaw in yaws:
                self._turn_base(wrap_deg(yaw - heading))
                heading = yaw
                views.append(self.capture(yaw))
        finally:
            if wrap_deg(heading):
                self._turn_base(wrap_deg(-heading))
        return views

    # -- the base ----------------------------------------------------------------------------

    def pose(self) -> Pose:
        """The base's odometry: x, y (metres) and theta (as degrees, CCW)."""
        self.body.pull_status()
        status = self.body.base.status
        return Pose(float(status["x"]), float(status["y"]), math.degrees(float(status["theta"])))

    def execute(self, command: Command) -> MotionResult:
        """Turn by ``rotate_by`` and wait; then ``translate_by`` with the motion guard checking
        every camera frame, stopping the base when the corridor closes. A Stop (or a guard
        stop) sends zero increments, which end the base's motion where it is. In a dry run
        nothing moves and the result says so (0 turned, 0 moved)."""
        if self.dry_run:
            self.log.append(f"dry run: would execute {command}")
            return MotionResult(0.0, 0.0)
        if isinstance(command, Stop):
            self._halt()
            return MotionResult(0.0, 0.0)
        start = self.pose()
        if command.turn_deg:
            self._turn_base(command.turn_deg)
        turned = wrap_deg(self.pose().yaw_deg - start.yaw_deg)
        moved, stopped = 0.0, False
        if command.forward_m > 0:
            self._pan(0.0)
            origin = self.pose()
            self.body.base.translate_by(command.forward_m)
            self.body.push_command()
            deadline = self.clock() + self.timeout_s
            while True:
                now = self.pose()
                moved = math.hypot(now.x - origin.x, now.y - origin.y)
                if moved >= command.forward_m - 0.01 or self.clock() > deadline:
                    break
                decision = self.guard.check(command.forward_m, self.capture(0.0), moved)
                if decision.stop:
                    self._halt()
                    stopped = True
                    self.log.append(f"guard stop after {moved:.2f} m: {decision.limit}")
                    moved = math.hypot(self.pose().x - origin.x, self.pose().y - origin.y)
                    break
        return MotionResult(turned, moved, False, stopped)

    def _halt(self) -> None:
        self.body.base.translate_by(0.0)
        self.body.base.rotate_by(0.0)
        self.body.push_command()
