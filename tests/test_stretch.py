"""The Stretch adapter against a stand-in of its seam: stretch_body's calls, with their signatures
(read from stretch_body's source), over a simple planar base and head."""

from __future__ import annotations

import math
import typing

import pytest

import replies
from fastsmartway import AgentConfig, InvalidInputError, Move, Navigator, Stop
from fastsmartway.robots.stretch import StretchRobot, open_stretch
from fastsmartway.testing import ScriptedMLLM, make_view

WALL_X = 2.0  # a wall across the robot's way, 2 m ahead of where it starts


class FakeJoint:
    def __init__(self, head, name):
        self.head, self.name = head, name

    def wait_until_at_setpoint(self, timeout=15.0):
        self.head.status[self.name]["pos"] = self.head.targets.get(self.name, 0.0)
        return True


class FakeHead:
    def __init__(self):
        self.status = {"head_pan": {"pos": 0.0}, "head_tilt": {"pos": 0.0}}
        self.targets = {}
        self.moves = []

    def move_to(self, joint, x_r, v_r=None, a_r=None):
        self.targets[joint] = x_r
        self.moves.append((joint, x_r))

    def get_joint(self, name):
        return FakeJoint(self, name)


class FakeBase:
    """Odometry in x, y, theta; a translation advances 0.05 m per status pull."""

    def __init__(self):
        self.status = {"x": 0.0, "y": 0.0, "theta": 0.0}
        self.pending = []
        self.remaining = 0.0
        self.rotations = []
        self.translations = []

    def translate_by(
        self, x_m, v_m=None, a_m=None, stiffness=None, contact_thresh_N=None, contact_thresh=None
    ):
        self.pending.append(("translate", x_m))

    def rotate_by(
        self, x_r, v_r=None, a_r=None, stiffness=None, contact_thresh_N=None, contact_thresh=None
    ):
        self.pending.append(("rotate", x_r))

    def wait_until_at_setpoint(self, timeout=15.0):
        while self.remaining > 1e-9:
            self.pull_status()
        return True

    def pull_status(self):
        step = min(0.05, self.remaining)
        self.status["x"] += step * math.cos(self.status["theta"])
        self.status["y"] += step * math.sin(self.status["theta"])
        self.remaining -= step


class FakeStretch:
    """stretch_body.robot.Robot's surface as the adapter uses it."""

    def __init__(self):
        self.base, self.head = FakeBase(), FakeHead()
        self.pushes = 0

    def push_command(self):
        self.pushes += 1
        for kind, value in self.base.pending:
            if kind == "rotate":
                self.base.status["theta"] += value
                self.base.rotations.append(value)
            elif value == 0.0:
                self.base.remaining = 0.0  # a zero increment ends the motion where it is
                self.base.translations.append(0.0)
            else:
                self.base.remaining = value
                self.base.translations.append(value)
        self.base.pending = []

    def pull_status(self):
        self.base.pull_status()


def camera(body, wall=True):
    """The head camera: a wall WALL_X ahead of the start (along world x), seen from the base."""

    def capture(yaw_deg):
        heading = body.base.status["theta"] + math.radians(yaw_deg)
        if wall and abs(math.cos(heading)) > 0.5:
            distance = (WALL_X - body.base.status["x"]) / math.cos(heading)
            if distance > 0:
                return make_view(yaw_deg, distance)
        return make_view(yaw_deg, 8.0)

    return capture


def test_frontal_views_pan_the_head_only():
    """Yaws +30, 0, -30: the head pans to each, straight ahead first (the order that takes
    least time: 0, +30, -30 and back is three moves, not four), and back to 0; the views come
    back in the order asked; the base never turns."""
    body = FakeStretch()
    robot = StretchRobot(body, camera(body))
    views = robot.observe([30.0, 0.0, -30.0])
    assert [v.yaw_deg for v in views] == [30.0, 0.0, -30.0]
    pans = [math.degrees(x) for joint, x in body.head.moves if joint == "head_pan"]
    assert sorted(pans[:3]) == pytest.approx([-30.0, 0.0, 30.0])  # each view once
    travel = sum(abs(b - a) for a, b in zip([0.0, *pans], pans, strict=False))
    assert travel == pytest.approx(120.0)  # one sweep: no view is visited twice
    assert pans[-1] == 0.0
    assert robot.capture_plan([30.0, 0.0, -30.0])[0] != [0, 1, 2]  # left-to-right is slower
    assert body.base.rotations == []


def test_the_panorama_turns_the_base_and_back():
    """Twelve yaws (120 degrees is beyond the pan range): the base turns to each, then back."""
    body = FakeStretch()
    views = StretchRobot(body, camera(body)).observe([30.0 * i for i in range(12)])
    assert len(views) == 12
    assert len(body.base.rotations) == 12  # eleven 30-degree turns, then the shortest way back
    heading = math.degrees(body.base.status["theta"]) % 360.0
    assert min(heading, 360.0 - heading) == pytest.approx(0.0, abs=1e-9)


def test_a_move_turns_then_translates_from_odometry():
    """Move(20, 1.0) in the open: rotate_by then translate_by; the result comes from odometry."""
    body = FakeStretch()
    result = StretchRobot(body, camera(body, wall=False)).execute(Move(20.0, 1.0))
    # the turn, then the halt every motion ends with (a zero increment)
    assert body.base.rotations == pytest.approx([math.radians(20.0), 0.0])
    assert body.base.translations == [1.0, 0.0]
    assert result.turned_deg == pytest.approx(20.0)
    assert result.moved_m == pytest.approx(1.0, abs=0.02)
    assert not result.guard_stopped


def test_the_guard_stops_the_base_when_the_corridor_closes():
    """A 3 m command toward the wall 2 m away: the guard stops the base short of it."""
    body = FakeStretch()
    robot = StretchRobot(body, camera(body))
    result = robot.execute(Move(0.0, 3.0))
    assert result.guard_stopped
    assert 0.0 in body.base.translations  # the zero increment that stops the base
    front_edge = body.base.status["x"] + robot.guard.robot_radius_m
    assert front_edge < WALL_X
    assert front_edge > WALL_X - 0.2


def test_stop_really_stops_and_a_dry_run_never_moves():
    """Stop sends zero increments; a dry run observes but never moves the base."""
    body = FakeStretch()
    StretchRobot(body, camera(body)).execute(Stop())
    assert body.base.translations == [0.0]
    dry = FakeStretch()
    robot = StretchRobot(dry, camera(dry), dry_run=True)
    assert robot.execute(Move(30.0, 2.0)).moved_m == 0.0
    assert dry.base.rotations == dry.base.translations == []
    assert "would execute" in robot.log[0]
    with pytest.raises(InvalidInputError, match="dry run"):
        robot.observe([30.0 * i for i in range(12)])


def test_a_dry_run_episode_with_the_navigator():
    """The navigator over a dry-run Stretch: frontal steps observe and decide; the base stays put."""
    body = FakeStretch()
    robot = StretchRobot(body, camera(body), dry_run=True)
    config = AgentConfig(panorama_yaws_deg=(0.0, 60.0, -60.0, 90.0), obstacle_memory_steps=0)
    nav = Navigator(ScriptedMLLM([replies.initial(1, 1.0), replies.step("A", 2, 1.0), replies.step("E")]),
                    robot, robot, config=config)  # fmt: skip
    result = nav.run("Go to the door.")
    assert result.stop_called
    assert body.base.status == {"x": 0.0, "y": 0.0, "theta": 0.0}
    assert all(r.timings.perception >= 0.0 for r in result.records)
    assert result.records[1].pose.x == 0.0


def test_without_stretch_body_the_error_says_how_to_install():
    """open_stretch() here (no stretch_body): one InvalidInputError naming the package."""
    with pytest.raises(InvalidInputError, match="hello-robot-stretch-body"):
        open_stretch()


def test_the_stretch_command_without_the_robot_fails_in_one_line():
    """`fastsmartway stretch --dry-run` on a machine without stretch_body: status 2, one line."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "FASTSMARTWAY_MODEL": "m", "OPENAI_BASE_URL": "http://127.0.0.1:9/v1"}
    done = subprocess.run([sys.executable, "-m", "fastsmartway.cli", "stretch", "Go to the door.",
                           "--dry-run"], capture_output=True, text=True, timeout=300, env=env)  # fmt: skip
    assert done.returncode == 2
    assert len(done.stderr.strip().splitlines()) == 1
    assert (
        "stretch-body" in done.stderr or "pyrealsense2" in done.stderr or "RealSense" in done.stderr
    )


class _FakeRealSense:
    """The CLI's camera: the head camera above over an RealSense-like pipeline surface."""

    body: FakeStretch | None = None
    started_with: typing.ClassVar[list] = []

    def __init__(self, **kwargs):
        self.kwargs = kwargs
        self.rs = type("rs", (), {"pipeline": lambda: type("P", (), {"stop": lambda self: None})()})
        self._capture = camera(type(self).body)

    def start(self, pipeline):
        type(self).started_with.append(self.kwargs)

    def capture(self, pipeline, yaw_deg):
        return self._capture(yaw_deg)


def test_the_documented_dry_run_prompts_the_model(monkeypatch, tmp_path, capsys):
    """`fastsmartway stretch ... --dry-run`: the panorama keeps the yaws the head can pan to (all
    but 120 degrees on an RE2/SE3), says which it skipped, and the model is asked (it never was:
    the 12-view panorama was refused); the base never moves."""
    from fake_server import FakeServer, completion
    from fastsmartway import cli
    from fastsmartway.robots import realsense, stretch

    body = FakeStretch()
    _FakeRealSense.body, _FakeRealSense.started_with = body, []
    monkeypatch.setattr(stretch, "open_stretch", lambda: body)
    monkeypatch.setattr(realsense, "RealSenseCamera", _FakeRealSense)
    with FakeServer() as server:
        server.script = [("json", 200, completion(replies.initial(2, 1.0)), {}),
                         ("json", 200, completion(replies.step("E")), {})]  # fmt: skip
        monkeypatch.setenv("FASTSMARTWAY_MODEL", "m")
        monkeypatch.setenv("OPENAI_BASE_URL", server.url)
        monkeypatch.setenv("OPENAI_API_KEY", "k")
        status = cli.main(["stretch", "Go to the door.", "--dry-run", "--tagger", "none", "--no-stream",
                           "--out", str(tmp_path)])  # fmt: skip
        posts = [r for r in server.requests if r.get("method") != "GET"]
    err = capsys.readouterr().err
    assert status == 0
    assert "skips yaw(s) 120" in err
    assert "11 views" in err
    assert len(posts) == 2  # the panorama's decision and the step's
    images = [p for p in posts[0]["body"]["messages"][-1]["content"] if p["type"] == "image_url"]
    assert len(images) == 11
    assert body.base.rotations == body.base.translations == []
    assert _FakeRealSense.started_with == [{"height_m": 1.25, "pitch_deg": 0.0, "fps": 15}]


def test_the_robot_command_checks_the_model_before_opening_hardware(monkeypatch, capsys):
    """No model configured: one line, and neither the robot nor the camera is opened."""
    from fastsmartway import cli
    from fastsmartway.robots import realsense, stretch

    def untouchable(*args, **kwargs):
        raise AssertionError("hardware opened before the MLLM was checked")

    monkeypatch.delenv("FASTSMARTWAY_MODEL", raising=False)
    monkeypatch.setattr(stretch, "open_stretch", untouchable)
    monkeypatch.setattr(realsense, "RealSenseCamera", untouchable)
    assert cli.main(["stretch", "Go to the door.", "--dry-run"]) == 2
    assert "a real robot needs a real MLLM" in capsys.readouterr().err


def test_head_reachable_yaws_follow_the_pan_range_and_sign():
    body = FakeStretch()
    robot = StretchRobot(body, camera(body))
    assert robot.head_reachable([30.0 * i for i in range(12)])[1] == [120.0]
    flipped = StretchRobot(body, camera(body), pan_sign=-1.0)  # the range mirrors
    assert flipped.head_reachable([30.0 * i for i in range(12)])[1] == [240.0]
