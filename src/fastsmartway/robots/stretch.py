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

import itertools
import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any, Protocol

from .._checks import non_negative
from ..camera import View, wrap_deg
from ..clearance import MotionGuard
from ..errors import InvalidInputError, RobotError
from ..protocols import Command, MotionResult, Pose, Stop

__all__ = ["StretchBody", "StretchRobot", "open_stretch"]

PAN_LIMITS_DEG = (-226.5, 109.9)
"""stretch_body's head_pan range on RE2 and SE3 robots (RE1: -234.0, +102.4), used when the
head joint does not report its own (``get_soft_motion_limits()``); yaws beyond it turn the base."""

DEFAULT_MOTION = {"vel_m": 0.12, "accel_m": 0.12}
"""stretch_body's default base motion profile (``params['motion']['default']``), used when the
base does not report its params."""


DEFAULT_HEAD_MOTION = {"vel": 3.0, "accel": 8.0}
"""stretch_body's default head_pan profile (``params['motion']['default']``, rad/s and rad/s^2,
RE2 and SE3), used when the joint does not report its params."""

SETTLE_S = 0.1
"""Assumed time from reaching a pan setpoint to a still image (servo settling); a model
assumption, not measured on a robot."""


def pan_seconds(degrees: float, vel: float, accel: float) -> float:
    """The time of a pan move of ``degrees`` under a trapezoidal profile (``vel`` rad/s,
    ``accel`` rad/s^2): triangular below ``vel^2 / accel`` radians."""
    d = abs(math.radians(degrees))
    if d == 0.0:
        return 0.0
    if d >= vel * vel / accel:
        return d / vel + vel / accel
    return 2.0 * math.sqrt(d / accel)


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
        frame_rate_hz: the camera's frame rate: the guard loop checks one frame per period
            (on a real Stretch, status is refreshed by stretch_body's background thread at
            its own rate; ``pull_status()`` there does nothing, so the loop only waits).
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
        frame_rate_hz: float = 15.0,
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
        self.frame_period_s = 1.0 / non_negative("frame_rate_hz", frame_rate_hz, "Hz")
        self.clock, self.sleep = clock, sleep
        self.log: list[str] = []
        self._stop_requested = threading.Event()

    # -- the head ----------------------------------------------------------------------------

    def request_stop(self) -> None:
        """Make the motion in progress (or the next to start) end within one control period:
        the base is halted where it is and the call reports what it did. From any thread;
        returns at once; held until the next ``execute(Stop())`` (:class:`~fastsmartway.Interruptible`)."""
        self._stop_requested.set()

    def _wait_for(self, joint: Any, what: str) -> bool:
        """Wait until ``joint`` is at its setpoint, asking one frame period at a time (stretch_body
        polls status every 0.1 s and says False at its timeout) so that a stop request ends the
        wait; False when a stop was requested.

        Raises:
            RobotError: not at the setpoint within ``timeout_s``.
        """
        deadline = self.clock() + self.timeout_s
        while not self._stop_requested.is_set():
            if joint.wait_until_at_setpoint(timeout=self.frame_period_s) is not False:
                return True
            if self.clock() > deadline:
                raise RobotError(f"the {what} did not reach its setpoint in {self.timeout_s:g} s")
        return False

    def _pan(self, yaw_deg: float) -> None:
        head = self.body.head
        head.move_to("head_pan", math.radians(self.pan_sign * yaw_deg))
        head.move_to("head_tilt", -math.radians(self.tilt_deg))
        self.body.push_command()
        self._wait_for(head.get_joint("head_pan"), "head pan")

    def _turn_base(self, turn_deg: float) -> bool:
        """Rotate the base by ``turn_deg``; False when a stop request cut it short."""
        if not turn_deg:
            return True
        self.body.base.rotate_by(math.radians(turn_deg))
        self.body.push_command()
        return self._wait_for(self.body.base, "base rotation")

    def pan_limits_deg(self) -> tuple[float, float]:
        """The head's pan range as yaws (CCW, degrees; ``pan_sign`` applied), from the joint's
        own soft motion limits (stretch_body's ``get_soft_motion_limits()``, radians), else
        :data:`PAN_LIMITS_DEG`."""
        joint = self.body.head.get_joint("head_pan")
        limits = getattr(joint, "get_soft_motion_limits", None)
        ends_deg = PAN_LIMITS_DEG
        if callable(limits):
            low, high = limits()
            if low is not None and high is not None:
                ends_deg = (math.degrees(float(low)), math.degrees(float(high)))
        ends = sorted(self.pan_sign * x for x in ends_deg)
        return ends[0], ends[1]

    def braking_m(self) -> float:
        """The base's braking distance at its configured speed and acceleration,
        v^2 / (2 a), from ``base.params['motion']['default']`` (stretch_body's), else
        :data:`DEFAULT_MOTION`."""
        params = getattr(self.body.base, "params", None)
        motion = DEFAULT_MOTION
        if isinstance(params, dict) and isinstance(params.get("motion"), dict):
            motion = params["motion"].get("default", DEFAULT_MOTION)
        v, a = float(motion["vel_m"]), float(motion["accel_m"])
        return v * v / (2.0 * a) if a > 0 else 0.0

    def _in_contact(self) -> bool:
        """stretch_body's guarded-contact event on either wheel (``in_guarded_event``)."""
        base = self.body.base
        return any(
            bool(getattr(base, wheel, None) and getattr(base, wheel).status.get("in_guarded_event"))
            for wheel in ("left_wheel", "right_wheel")
        )

    def _head_pan_for(self, yaw_deg: float) -> float | None:
        """The head pan (degrees) that looks along ``yaw_deg``, or None beyond the pan range."""
        low, high = self.pan_limits_deg()
        for pan in (wrap_deg(yaw_deg), wrap_deg(yaw_deg) - 360.0, wrap_deg(yaw_deg) + 360.0):
            if low <= pan <= high:
                return pan
        return None

    def head_reachable(self, yaws_deg: Sequence[float]) -> tuple[list[float], list[float]]:
        """``yaws_deg`` split into those the head alone can look along (within its pan range)
        and those it cannot (a panorama turns the base for them; a dry run skips them)."""
        reachable: list[float] = []
        beyond: list[float] = []
        for yaw in yaws_deg:
            (reachable if self._head_pan_for(float(yaw)) is not None else beyond).append(float(yaw))
        return reachable, beyond

    def head_motion(self) -> tuple[float, float]:
        """The head pan's (vel rad/s, accel rad/s^2), from the joint's
        ``params['motion']['default']`` (stretch_body's), else :data:`DEFAULT_HEAD_MOTION`."""
        joint = self.body.head.get_joint("head_pan")
        params = getattr(joint, "params", None)
        motion = DEFAULT_HEAD_MOTION
        if isinstance(params, dict) and isinstance(params.get("motion"), dict):
            motion = params["motion"].get("default", DEFAULT_HEAD_MOTION)
        return float(motion["vel"]), float(motion["accel"])

    def capture_plan(self, pans_deg: Sequence[float]) -> tuple[list[int], float]:
        """The order to pan to ``pans_deg`` from the head's straight-ahead rest and back that
        takes least time, and that time in seconds (the head's profile, one settle and one
        frame period per view): every order of up to five views is tried; more are swept
        once, in whichever direction is faster."""
        vel, accel = self.head_motion()
        per_view = SETTLE_S + self.frame_period_s
        best: tuple[float, list[int]] | None = None
        n = len(pans_deg)
        ascending = sorted(range(n), key=lambda i: pans_deg[i])
        orders = itertools.permutations(range(n)) if n <= 5 else (ascending, ascending[::-1])
        for order in orders:
            path = [0.0, *(pans_deg[i] for i in order), 0.0]
            moves = sum(pan_seconds(b - a, vel, accel) for a, b in itertools.pairwise(path))
            total = moves + per_view * len(order)
            if best is None or total < best[0] - 1e-12:
                best = (total, list(order))
        if best is None:
            return [], 0.0
        return best[1], best[0]

    def observe(self, yaws_deg: Sequence[float]) -> list[View]:
        """Views at ``yaws_deg`` (CCW from the base's heading).

        When the head's pan range holds every yaw (the three frontal views), only the head
        pans, visiting the yaws in the order that takes least time (:meth:`capture_plan`:
        from straight ahead, 0 then one side then the other, not left-to-right); the views
        come back in the order asked. Otherwise (a 12-view panorama: 120 degrees is beyond stretch_body's pan range)
        the base turns to each yaw with the head straight, and turns back at the end, so the
        heading is the same after the call; a dry run refuses that, as it never moves the base.
        """
        yaws = [float(y) for y in yaws_deg]
        pans = [self._head_pan_for(y) for y in yaws]
        views: list[View] = []
        if all(p is not None for p in pans):
            reachable = [float(p) for p in pans if p is not None]
            order, _ = self.capture_plan(reachable)
            taken: dict[int, View] = {}
            try:
                for i in order:
                    self._pan(reachable[i])  # at once when the head is there already
                    taken[i] = self.capture(yaws[i])
            finally:
                self._pan(0.0)
            return [taken[i] for i in range(len(yaws))]
        if self.dry_run:
            raise InvalidInputError(
                f"yaws {yaws}: beyond the head's pan range, and a dry run does not turn the base"
            )
        heading = 0.0
        try:
            self._pan(0.0)
            for yaw in yaws:
                if not self._turn_base(wrap_deg(yaw - heading)):
                    raise RobotError("observe() ended by a stop request while the base turned")
                heading = yaw
                views.append(self.capture(yaw))
        finally:
            if wrap_deg(heading) and not self._stop_requested.is_set():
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
        one camera frame per frame period, stopping the base when the corridor closes within
        its braking distance, or at once on a guarded contact (``collided``). A Stop (or a
        guard stop) sends zero increments, which end the base's motion where it is. Every exit
        from a rotation or translation halts the base (an exception, a timeout, an interrupt
        included). A stop request (:meth:`request_stop`, from another thread) ends the motion
        at the next control period, halted, and holds until the next Stop, which clears it. In
        a dry run nothing moves and the result says so (0 turned, 0 moved).

        Raises:
            RobotError: the base did not reach its target within ``timeout_s`` (halted).
        """
        if self.dry_run:
            self.log.append(f"dry run: would execute {command}")
            if isinstance(command, Stop):
                self._stop_requested.clear()
            return MotionResult(0.0, 0.0)
        if isinstance(command, Stop):
            self._halt()
            self._stop_requested.clear()
            return MotionResult(0.0, 0.0)
        try:
            start = self.pose()
            turning = not self._stop_requested.is_set()
            if command.turn_deg and turning:
                turning = self._turn_base(command.turn_deg)
            turned = wrap_deg(self.pose().yaw_deg - start.yaw_deg)
            moved, stopped, collided = 0.0, False, False
            if command.forward_m > 0 and turning:
                moved, stopped, collided = self._translate(command.forward_m)
            return MotionResult(turned, moved, collided, stopped)
        finally:
            self._halt()  # whatever ended the motion, the base is not left commanded to move

    def _translate(self, forward_m: float) -> tuple[float, bool, bool]:
        """Drive ``forward_m`` under the guard; (moved, guard stopped, collided)."""
        self._pan(0.0)
        origin = self.pose()
        braking = self.braking_m()
        self.body.base.translate_by(forward_m)
        self.body.push_command()
        deadline = self.clock() + self.timeout_s

        def moved() -> float:
            now = self.pose()
            return math.hypot(now.x - origin.x, now.y - origin.y)

        while True:
            done = moved()
            if done >= forward_m - 0.01:
                return done, False, False
            if self._stop_requested.is_set():
                self.log.append(f"stop requested after {done:.2f} m: the base halted")
                return done, False, False
            if self._in_contact():
                self.log.append(f"contact after {done:.2f} m: the base stopped at once")
                return moved(), False, True
            if self.clock() > deadline:
                raise RobotError(
                    f"the base moved {done:.2f} m of {forward_m:.2f} m in {self.timeout_s:g} s "
                    "(odometry stalled or the base is blocked); halted"
                )
            decision = self.guard.check(forward_m, self.capture(0.0), done)
            closing = decision.stop or decision.allowed_m <= braking + self.guard.stop_within_m
            if closing and decision.allowed_m < forward_m - done:
                self.log.append(
                    f"guard stop after {done:.2f} m ({braking:.3f} m braking): {decision.limit}"
                )
                return moved(), True, False
            self.sleep(self.frame_period_s)

    def _halt(self) -> None:
        self.body.base.translate_by(0.0)
        self.body.base.rotate_by(0.0)
        self.body.push_command()
