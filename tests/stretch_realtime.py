"""A real-time stand-in of stretch_body's robot for the interrupt tests: the base and the head pan
move in wall-clock time under trapezoidal profiles, as stretch_body's firmware runs them.

What is copied from stretch_body's source (body/stretch_body/base.py, stepper.py, head.py):
``translate_by``/``rotate_by`` only queue an increment that ``push_command()`` sends; a zero
increment ends the motion, decelerating from the speed the base has (it does not stop dead);
``wait_until_at_setpoint(timeout)`` polls status every 0.1 s and returns False at its timeout;
``pull_status()`` does nothing (a background thread refreshes status); the head's joint reports
its soft motion limits. Every command pushed is logged with the time and thread that pushed it.
"""

from __future__ import annotations

import math
import threading
import time

from fastsmartway.testing import make_view


class _Axis:
    """One trapezoidal axis: position, speed, the increment's target (None: braking)."""

    def __init__(self, vel, accel):
        self.vel, self.accel = vel, accel
        self.x = self.v = 0.0
        self.target = None

    def advance(self, dt):
        if self.target is None:  # braking from the speed it has
            self.v -= math.copysign(min(abs(self.v), self.accel * dt), self.v)
            self.x += self.v * dt
            return
        left = self.target - self.x
        direction = 1.0 if left >= 0 else -1.0
        if abs(left) < 1e-4 and abs(self.v) <= 2 * self.accel * dt:
            self.x, self.v, self.target = self.target, 0.0, None
            return
        if self.v * direction > 0 and abs(left) <= self.v * self.v / (2 * self.accel):
            self.v -= math.copysign(min(abs(self.v), self.accel * dt), self.v)
        else:
            self.v = max(-self.vel, min(self.vel, self.v + direction * self.accel * dt))
        step = self.v * dt
        if (self.x + step - self.target) * direction >= 0:
            self.x, self.v, self.target = self.target, 0.0, None
            return
        self.x += step

    @property
    def at_setpoint(self):
        return self.target is None and abs(self.v) < 1e-3


class RealTimeStretch:
    """The body: ``base``, ``head``, ``push_command()``, ``pull_status()`` in wall-clock time."""

    def __init__(self, vel_m=0.5, accel_m=1.0, vel_r=2.0, accel_r=6.0, pan_limits_rad=(-4.0, 1.92)):
        self.lock = threading.RLock()
        self.updated = time.monotonic()
        self.base = _Base(self, vel_m, accel_m, vel_r, accel_r)
        self.head = _Head(self, pan_limits_rad)
        self.pushes = []  # (time, thread name, [(what, value), ...])

    def advance(self):
        with self.lock:
            now = time.monotonic()
            while self.updated < now:
                dt = min(0.001, now - self.updated)
                self.updated += dt
                for axis in (self.base.forward, self.base.turn, self.head.pan):
                    axis.advance(dt)
                heading = self.base.turn.x
                self.base.px += self.base.forward.v * dt * math.cos(heading)
                self.base.py += self.base.forward.v * dt * math.sin(heading)

    def push_command(self):
        with self.lock:
            self.advance()
            sent = self.base.pending + self.head.pending
            self.base.pending, self.head.pending = [], []
            for what, value in sent:
                if what == "translate":
                    axis = self.base.forward
                    axis.target = None if value == 0.0 else axis.x + value
                elif what == "rotate":
                    axis = self.base.turn
                    axis.target = None if value == 0.0 else axis.x + value
                elif what == "head_pan":
                    self.head.pan.target = value
            self.pushes.append((time.monotonic(), threading.current_thread().name, sent))

    def pull_status(self):
        pass  # stretch_body's background thread refreshes status; this does nothing

    def travelled_m(self):
        """The base's odometer: metres driven along its heading so far."""
        with self.lock:
            self.advance()
            return self.base.forward.x

    def moving(self):
        with self.lock:
            self.advance()
            return not (self.base.forward.at_setpoint and self.base.turn.at_setpoint)


def _wait(body, still, timeout):
    """stretch_body's wait: poll every 0.1 s until ``still()``; False at the timeout."""
    start = time.monotonic()
    while True:
        with body.lock:
            body.advance()
            if still():
                return True
        if time.monotonic() - start >= timeout:
            return False
        time.sleep(0.1)


class _Base:
    def __init__(self, body, vel_m, accel_m, vel_r, accel_r):
        self.body = body
        self.params = {"motion": {"default": {"vel_m": vel_m, "accel_m": accel_m}}}
        self.forward = _Axis(vel_m, accel_m)
        self.turn = _Axis(vel_r, accel_r)
        self.px = self.py = 0.0
        self.pending = []

    @property
    def status(self):
        with self.body.lock:
            self.body.advance()
            return {"x": self.px, "y": self.py, "theta": self.turn.x}

    def translate_by(self, x_m, v_m=None, a_m=None, stiffness=None, contact_thresh_N=None,
                     contact_thresh=None):  # fmt: skip
        self.pending.append(("translate", float(x_m)))

    def rotate_by(self, x_r, v_r=None, a_r=None, stiffness=None, contact_thresh_N=None,
                  contact_thresh=None):  # fmt: skip
        self.pending.append(("rotate", float(x_r)))

    def wait_until_at_setpoint(self, timeout=15.0):
        return _wait(self.body, lambda: self.forward.at_setpoint and self.turn.at_setpoint, timeout)


class _Joint:
    def __init__(self, head, limits):
        self.head, self.limits = head, limits
        self.params = {"motion": {"default": {"vel": 3.0, "accel": 8.0}}}

    def wait_until_at_setpoint(self, timeout=15.0):
        return _wait(self.head.body, lambda: self.head.pan.at_setpoint, timeout)

    def get_soft_motion_limits(self):
        return list(self.limits)


class _Head:
    def __init__(self, body, limits):
        self.body = body
        self.pan = _Axis(6.0, 30.0)  # brisker than a real head (3 rad/s), to keep tests short
        self.pending = []
        self.joint = _Joint(self, limits)

    def move_to(self, joint, x_r, v_r=None, a_r=None):
        if joint == "head_pan":
            self.pending.append(("head_pan", float(x_r)))

    def get_joint(self, name):
        return self.joint


def camera(body, wall_m=20.0, capture_s=0.01):
    """A head camera facing a far wall (the guard never stops the base), taking ``capture_s``."""

    def capture(yaw_deg):
        time.sleep(capture_s)
        return make_view(yaw_deg, max(0.3, wall_m - body.travelled_m()), depth_size=64, rgb_size=32)

    return capture
