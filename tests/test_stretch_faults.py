"""The Stretch adapter against an unkind stand-in of stretch_body, as the real one behaves:
status is refreshed by a background thread in time (``pull_status()`` does nothing), the base
moves with its configured speed and acceleration and brakes after a stop, a guarded contact is
a flag on the wheels' status, the head reports its own pan limits. Time is a fake clock that
only the adapter's ``sleep`` advances, so a loop that never sleeps never sees the base move."""

from __future__ import annotations

import math

import pytest

from fastsmartway import Move, RobotError
from fastsmartway.robots.stretch import StretchRobot
from fastsmartway.testing import make_view

WALL_X = 2.0


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t

    def sleep(self, seconds):
        self.t += seconds


class Wheel:
    def __init__(self):
        self.status = {"in_guarded_event": False}


class TimedBase:
    """stretch_body's base, its status advanced in time by a trapezoidal profile; a zero
    increment (the adapter's halt) decelerates at ``accel_m`` from the speed it has."""

    def __init__(self, clock, vel_m=0.12, accel_m=0.12, frozen=False, contact_at_m=None):
        self.clock, self.frozen, self.contact_at_m = clock, frozen, contact_at_m
        self.params = {"motion": {"default": {"vel_m": vel_m, "accel_m": accel_m}}}
        self.v_max, self.a = vel_m, accel_m
        self.x = self.v = 0.0
        self.target = None  # the x the current increment ends at; None: braking to a halt
        self.updated = 0.0
        self.pending = []
        self.reads = 0
        self.left_wheel, self.right_wheel = Wheel(), Wheel()

    def _advance(self):
        now = self.clock()
        while self.updated < now - 1e-12:
            dt = min(0.001, now - self.updated)
            self.updated += dt
            if self.frozen:
                continue
            if self.target is not None:
                left = self.target - self.x
                stopping = self.v * self.v / (2 * self.a)
                if left <= stopping or left <= 1e-6:
                    self.v = max(0.0, self.v - self.a * dt)
                else:
                    self.v = min(self.v_max, self.v + self.a * dt)
            else:
                self.v = max(0.0, self.v - self.a * dt)
            self.x += self.v * dt
            if self.contact_at_m is not None and self.x >= self.contact_at_m:
                self.left_wheel.status["in_guarded_event"] = True
                self.v = 0.0

    @property
    def status(self):
        self._advance()
        self.reads += 1
        return {"x": self.x, "y": 0.0, "theta": 0.0}

    def translate_by(self, x_m, v_m=None, a_m=None, stiffness=None, contact_thresh_N=None,
                     contact_thresh=None):  # fmt: skip
        self.pending.append(("translate", x_m))

    def rotate_by(self, x_r, v_r=None, a_r=None, stiffness=None, contact_thresh_N=None,
                  contact_thresh=None):  # fmt: skip
        self.pending.append(("rotate", x_r))

    def wait_until_at_setpoint(self, timeout=15.0):
        return True

    def pull_status(self):
        pass  # on a real Stretch the background thread refreshes status; this does nothing


class Joint:
    def wait_until_at_setpoint(self, timeout=15.0):
        return True

    def get_soft_motion_limits(self):
        return [math.radians(-226.5), math.radians(109.9)]  # RE2 / SE3


class Head:
    def move_to(self, joint, x_r, v_r=None, a_r=None):
        pass

    def get_joint(self, name):
        return Joint()


class Body:
    def __init__(self, base):
        self.base, self.head = base, Head()
        self.commands = []

    def push_command(self):
        self.base._advance()
        for kind, value in self.base.pending:
            self.commands.append((kind, value))
            if kind == "translate":
                self.base.target = None if value == 0.0 else self.base.x + value
        self.base.pending = []

    def pull_status(self):
        pass


def wall_camera(base):
    def capture(yaw_deg):
        return make_view(yaw_deg, max(0.05, WALL_X - base.status["x"]))

    return capture


def robot(base, clock, **kwargs):
    return StretchRobot(Body(base), wall_camera(base), clock=clock, sleep=clock.sleep, **kwargs)


def halted(body):
    return body.commands[-2:] == [("translate", 0.0), ("rotate", 0.0)]


def test_odometry_that_never_changes_halts_the_base_and_says_why():
    """The base never moves: after timeout_s the base is halted and a RobotError says so (it
    returned `moved 0` with the base still commanded to go 1 m)."""
    clock = Clock()
    base = TimedBase(clock, frozen=True)
    r = robot(base, clock, timeout_s=2.0)
    with pytest.raises(RobotError, match=r"moved 0.00 m of 1.00 m in 2 s"):
        r.execute(Move(0.0, 1.0))
    assert halted(r.body)


def test_a_camera_failure_during_the_motion_halts_the_base():
    """Any exception while the base drives (here the camera's): the base is halted first."""
    clock = Clock()
    base = TimedBase(clock)
    calls = []

    def failing(yaw_deg):
        calls.append(yaw_deg)
        if len(calls) > 3:
            raise OSError("the camera's USB link dropped")
        return make_view(yaw_deg, 8.0)

    r = StretchRobot(Body(base), failing, clock=clock, sleep=clock.sleep)
    with pytest.raises(OSError, match="USB"):
        r.execute(Move(0.0, 1.0))
    assert halted(r.body)


def test_a_contact_ends_the_motion_at_once_as_a_collision():
    """A guarded contact (a kerb) after 0.3 m: the motion ends within a frame period of it,
    reported as collided (it ran on for 24 s and said collided=False)."""
    clock = Clock()
    base = TimedBase(clock, contact_at_m=0.3)
    result = robot(base, clock).execute(Move(0.0, 1.5))
    assert result.collided
    assert result.moved_m == pytest.approx(0.3, abs=0.02)
    contact_time = 0.3 / 0.12 + 0.5  # roughly when the base reached it
    assert clock.t < contact_time + 2.0


def test_the_guard_loop_is_paced_at_the_camera_rate():
    """One frame per period: the loop sleeps, and reads status a few times a frame, not
    thousands of times a second."""
    clock = Clock()
    base = TimedBase(clock)
    r = robot(base, clock, frame_rate_hz=15.0)
    r.execute(Move(0.0, 0.5))
    assert clock.t > 0.5 / 0.12  # it took the time the base takes
    assert base.reads / clock.t < 15.0 * 6


@pytest.mark.parametrize(("speed", "accel"), [(0.12, 0.12), (0.25, 0.25), (0.3, 0.3)])
def test_the_guard_stops_the_base_short_of_the_wall_at_every_profile(speed, accel):
    """stretch_body's default, fast and max profiles: braking after the stop takes v^2 / 2a
    (6 to 15 cm); the guard accounts for it, so the base's front edge stays short of the wall
    (a model of the base ended 5.7 and 8.0 cm into it at the two faster profiles)."""
    clock = Clock()
    base = TimedBase(clock, vel_m=speed, accel_m=accel)
    r = robot(base, clock)
    result = r.execute(Move(0.0, 3.0))
    assert result.guard_stopped
    clock.sleep(5.0)  # let the base finish braking
    front_edge = base.status["x"] + r.guard.robot_radius_m
    assert front_edge < WALL_X
    assert r.braking_m() == pytest.approx(speed * speed / (2 * accel))


def test_pan_limits_come_from_the_head_joint():
    """The head's own soft motion limits (RE2 / SE3: -226.5, +109.9 degrees), not a guess."""
    clock = Clock()
    r = robot(TimedBase(clock), clock)
    assert r.pan_limits_deg() == pytest.approx((-226.5, 109.9))
    assert r._head_pan_for(105.0) == pytest.approx(105.0)  # within +109.9
    assert r._head_pan_for(115.0) == pytest.approx(-245.0) or r._head_pan_for(115.0) is None


class TimedHead:
    """stretch_body's head: ``move_to`` starts a trapezoidal pan at the joint's
    ``params['motion']['default']`` (SE3's: 3.0 rad/s, 8.0 rad/s^2), and the joint's
    ``wait_until_at_setpoint`` blocks (advances the clock) until the move has ended, integrated
    in 1 ms steps, as the servo would."""

    def __init__(self, clock, vel=3.0, accel=8.0):
        self.clock, self.vel, self.accel = clock, vel, accel
        self.pos = self.v = 0.0
        self.target = 0.0
        self.moves = []

    def move_to(self, joint, x_r, v_r=None, a_r=None):
        if joint == "head_pan":
            self.target = x_r
            self.moves.append(math.degrees(x_r))

    def get_joint(self, name):
        head = self

        class PanJoint(Joint):
            def __init__(self):
                self.params = {"motion": {"default": {"vel": head.vel, "accel": head.accel}}}

            def wait_until_at_setpoint(self, timeout=15.0):
                dt = 0.001
                for _ in range(int(timeout / dt)):
                    left = head.target - head.pos
                    if abs(left) < 1e-4 and abs(head.v) < head.accel * dt:
                        head.pos, head.v = head.target, 0.0
                        return True
                    # the fastest speed from which the servo can still stop at the target
                    want = math.copysign(min(head.vel, math.sqrt(2 * head.accel * abs(left))), left)
                    step = head.accel * dt
                    head.v += max(-step, min(step, want - head.v))
                    head.pos += head.v * dt
                    head.clock.sleep(dt)
                return False

        return PanJoint()


def test_the_frontal_capture_takes_the_modelled_time_in_the_fastest_order():
    """Against a head that pans in time and a camera that delivers a frame every 1/15 s: the
    capture takes what capture_plan predicts, less the settling and frame waits it budgets, and
    the chosen order is faster than left-to-right."""
    clock = Clock()
    head = TimedHead(clock)
    body = Body(TimedBase(clock))
    body.head = head

    def camera(yaw_deg):
        clock.sleep((math.floor(clock() * 15.0) + 1) / 15.0 - clock())  # the next frame
        return make_view(yaw_deg, 3.0)

    robot = StretchRobot(body, camera, clock=clock, sleep=clock.sleep, frame_rate_hz=15.0)
    _, predicted = robot.capture_plan([30.0, 0.0, -30.0])
    start = clock()
    robot.observe([30.0, 0.0, -30.0])
    measured = clock() - start
    assert measured <= predicted
    assert predicted - measured <= 3 * (0.1 + 1 / 15.0) + 1e-6
    # the same three views left to right, as the adapter pans without a plan
    robot.capture_plan = lambda pans: ([0, 1, 2], 0.0)
    start = clock()
    robot.observe([30.0, 0.0, -30.0])
    assert clock() - start > measured + 0.15
