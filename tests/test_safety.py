"""Safety: the clamped move never brings the robot's disc onto an obstacle point its views see.

Scenes are poles and boxes ray cast in numpy (tests/scenes.py); the visible obstacle points are
the depth pixels in the obstacle band, back-projected (what the robot's depth actually sees).
"""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import replies
import scenes
from fastsmartway import (
    AgentConfig,
    DescriberConfig,
    Intrinsics,
    InvalidInputError,
    MotionGuard,
    Move,
    ObstacleScan,
    Phase,
    View,
    describe_frontal,
    scan_obstacles,
)
from fastsmartway.agent import State, transition
from fastsmartway.clearance import corridor_clearance, merge_scans, remember_obstacles
from fastsmartway.decisions import parse_step

CAMERA = Intrinsics.from_hfov(96, 96, 90.0)
YAWS = (30.0, 0.0, -30.0)
CONFIG = AgentConfig()
BAND = DescriberConfig()
STEPPING = State(phase=Phase.STEP, decisions=1)


def pole(distance, bearing_deg, width=0.04, height=1.4):
    x = distance * math.cos(math.radians(bearing_deg))
    y = distance * math.sin(math.radians(bearing_deg))
    return ((x - width / 2, x + width / 2), (y - width / 2, y + width / 2), (0.0, height))


def visible_points(views):
    """Ground (x, y) of every depth pixel the describer counts as an obstacle point."""
    points = []
    for view in views:
        k = view.intrinsics
        rays = scenes.pixel_rays(k, view.yaw_deg, view.pitch_deg)
        depth = view.depth.astype(np.float64)
        rows = slice(k.height // 2, k.height)
        z = depth[rows]
        ok = np.isfinite(z) & (z > 0) & (z <= BAND.max_range_m)
        xyz = rays[rows] * z[..., None]
        height = view.height_m + xyz[..., 2]
        band = ok & (height >= BAND.min_obstacle_height_m) & (height <= BAND.max_obstacle_height_m)
        points.append(xyz[band][:, :2])
    return np.concatenate(points) if points else np.zeros((0, 2))


def closest_approach(points, move):
    """The smallest distance from any point to the robot's centre along the move's segment."""
    if len(points) == 0:
        return math.inf
    h = math.radians(move.turn_deg)
    direction = np.array([math.cos(h), math.sin(h)])
    along = np.clip(points @ direction, 0.0, move.forward_m)
    nearest = along[:, None] * direction[None, :]
    return float(np.min(np.linalg.norm(points - nearest, axis=1)))


def step_move(boxes, reply, state=STEPPING, config=CONFIG):
    views = scenes.views(boxes, YAWS, CAMERA)
    description = describe_frontal(views)
    result = transition(state, description, parse_step(reply), config, scan_obstacles(views))
    return views, description, result


obstacles = st.lists(
    st.builds(
        pole,
        distance=st.floats(0.35, 4.0),
        bearing_deg=st.floats(-85.0, 85.0),
        width=st.floats(0.02, 0.6),
        height=st.floats(0.3, 1.45),
    ),
    min_size=1,
    max_size=4,
)


# a larger budget for a change to the path to Robot.execute: FASTSMARTWAY_SAFETY_EXAMPLES=6000
EXAMPLES = int(os.environ.get("FASTSMARTWAY_SAFETY_EXAMPLES", "120"))


@settings(max_examples=EXAMPLES, deadline=None)
@given(
    boxes=obstacles,
    option=st.sampled_from("ABC"),
    image=st.integers(1, 3),
    degree=st.integers(1, 90),
    safe=st.floats(0.0, 10.0),
)
def test_clamped_move_never_touches_a_visible_obstacle(boxes, option, image, degree, safe):
    """Whatever the model asks (A/B/C, any degree, any distance), the disc keeps off every seen point."""
    reply = replies.step(option, image, round(safe, 2), degree if option in "BC" else None)
    views, _, result = step_move(boxes, reply)
    move = result.command
    assert isinstance(move, Move)
    if move.forward_m > 0:
        assert closest_approach(visible_points(views), move) > CONFIG.robot_radius_m


@pytest.mark.parametrize(
    ("name", "boxes", "reply", "state"),
    [
        (
            "thin pole 0.8 m at +10 degrees, model says B 12 / 3 m",
            [pole(0.8, 10.0, width=0.03)],
            replies.step("B", 1, 3.0, 12),
            STEPPING,
        ),
        (
            "pole 0.5 m ahead, 0.11 m beside the drive line",
            [((0.48, 0.52), (0.09, 0.13), (0.0, 1.4))],
            replies.step("A", 2, 3.0),
            STEPPING,
        ),
        (
            "pole on the bin edge at +12 degrees, model says A image 2",
            [pole(1.2, 12.0, width=0.03)],
            replies.step("A", 2, 3.0),
            STEPPING,
        ),
        (
            "pole on the bin edge at -36 degrees, model says C 30",
            [pole(1.0, -36.0, width=0.03)],
            replies.step("C", 3, 3.0, 30),
            STEPPING,
        ),
    ],
)
def test_explicit_pole_cases(name, boxes, reply, state):
    """Poles at bin edges and beside the drive line limit the move before contact."""
    views, _, result = step_move(boxes, reply, state)
    move = result.command
    assert isinstance(move, Move)
    assert closest_approach(visible_points(views), move) > CONFIG.robot_radius_m
    assert move.forward_m < 3.0  # the pole did limit the move
    clamp = result.clamps[-1]
    assert clamp.limit_distance_m is not None
    assert clamp.limit_azimuth_deg is not None


def test_pole_on_the_anti_stuck_heading():
    """After the anti-stuck turn (-15 degrees) the corridor is checked where the robot really drives."""
    boxes = [pole(0.9, -15.0, width=0.03)]
    views = scenes.views(boxes, YAWS, CAMERA)
    description = describe_frontal(views)
    repeating = dataclasses.replace(STEPPING, previous_sentences=description.sentences)
    result = transition(
        repeating,
        description,
        parse_step(replies.step("A", 2, 3.0)),
        CONFIG,
        scan_obstacles(views),
    )
    move = result.command
    assert move.turn_deg == pytest.approx(-15.0)
    assert any("anti-stuck" in note for note in result.notes)
    assert closest_approach(visible_points(views), move) > CONFIG.robot_radius_m
    assert move.forward_m < 0.9 - CONFIG.robot_radius_m


def test_without_an_obstacle_scan_the_robot_only_turns():
    """transition() without obstacles never drives forward (safe by default)."""
    views = scenes.views([], YAWS, CAMERA)
    result = transition(
        STEPPING, describe_frontal(views), parse_step(replies.step("A", 2, 2.0)), CONFIG
    )
    assert result.command == Move(0.0, 0.0)
    assert "no obstacle scan" in result.clamps[0].reason


def test_corridor_outside_coverage_turns_only():
    """A heading whose corridor leaves the frontal views' +-75 degrees is a turn without motion."""
    scan = scan_obstacles(scenes.views([], YAWS, CAMERA))
    assert corridor_clearance(scan, 30.0).status in ("range", "obstacle")
    assert corridor_clearance(scan, 60.0).status == "uncovered"
    assert corridor_clearance(scan, 60.0).free_m == 0.0


def test_a_blind_column_in_the_corridor_blocks_motion():
    """Columns without any valid depth in the corridor make it unknown: free travel 0."""
    depth = np.full((96, 96), 3.0, np.float32)
    depth[:, 44:52] = np.nan
    views = [View(depth=depth, intrinsics=CAMERA, yaw_deg=y) for y in YAWS]
    limit = corridor_clearance(scan_obstacles(views), 0.0)
    assert limit.status == "no_data"
    assert limit.free_m == 0.0


def test_remembered_obstacles_limit_after_the_robot_moved():
    """A point seen 1 m ahead, then 0.6 m driven: remembered 0.4 m ahead, it still limits the corridor."""
    seen = ObstacleScan(np.array([0.0]), np.array([1.0]), 0.5)
    memory = remember_obstacles(seen, 0.0, 0.6)
    assert memory.distance_m[0] == pytest.approx(0.4)
    assert not memory.covers.any()
    blind_now = scan_obstacles(scenes.views([], YAWS, CAMERA))  # the camera cannot see it now
    merged = merge_scans(blind_now, memory)
    limit = corridor_clearance(merged, 0.0)
    assert limit.free_m == pytest.approx(0.4 - 0.18 - 0.25, abs=1e-6) or limit.free_m == 0.0
    assert corridor_clearance(blind_now, 0.0).free_m > 1.0


def test_remembered_obstacles_turn_with_the_robot():
    """A point seen at +90 degrees is dead ahead after a +90 degree turn."""
    memory = remember_obstacles(ObstacleScan(np.array([90.0]), np.array([2.0]), 0.5), 90.0, 0.0)
    assert memory.azimuth_deg[0] == pytest.approx(0.0, abs=1e-9)
    assert memory.distance_m[0] == pytest.approx(2.0)


def test_guard_stops_when_something_enters_the_corridor():
    """Mid-move, a box appears 0.22 m ahead: the guard stops; farther, it shortens; none, it goes on."""
    guard = MotionGuard()
    clear = scenes.views([], (0.0,), CAMERA)[0]
    go = guard.check(2.0, clear, 0.5)
    assert not go.stop
    assert go.allowed_m == pytest.approx(1.5)
    blocked = scenes.views([((0.22, 0.4), (-0.3, 0.3), (0.0, 1.4))], (0.0,), CAMERA)[0]
    stop = guard.check(2.0, blocked, 0.5)
    assert stop.stop
    assert stop.allowed_m == 0.0
    assert stop.limit.status == "obstacle"
    near = scenes.views([((1.0, 1.2), (-0.3, 0.3), (0.0, 1.4))], (0.0,), CAMERA)[0]
    slow = guard.check(2.0, near, 0.5)
    assert not slow.stop
    assert slow.allowed_m == pytest.approx(1.0 - 0.18 - 0.05, abs=0.02)  # edge stops 0.05 short


def test_guard_rejects_bad_arguments():
    """The guard's settings and arguments are checked."""
    with pytest.raises(InvalidInputError, match="robot_radius_m"):
        MotionGuard(robot_radius_m=0.0)
    with pytest.raises(InvalidInputError, match="moved_m"):
        MotionGuard().check(1.0, scenes.views([], (0.0,), CAMERA)[0], -1.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"height_m": 0.0}, "height_m"),
        ({"height_m": -1.0}, "height_m"),
        ({"pitch_deg": -50.0}, "floor is never in view"),
    ],
)
def test_misconfigured_camera_is_a_typed_error(kwargs, match):
    """A camera on or under the floor, or pitched so the floor is never seen, is refused."""
    with pytest.raises(InvalidInputError, match=match):
        View(depth=np.full((96, 96), 1.0, np.float32), intrinsics=CAMERA, **kwargs)


def test_camera_below_the_obstacle_band_is_refused_not_clear():
    """A camera at 0.1 m (below the band's 0.15 m) is an error, never "path is clear"."""
    views = [
        View(depth=np.full((96, 96), 1.0, np.float32), intrinsics=CAMERA, yaw_deg=y, height_m=0.1)
        for y in YAWS
    ]
    with pytest.raises(InvalidInputError, match="above the obstacle band"):
        describe_frontal(views)
    with pytest.raises(InvalidInputError, match="above the obstacle band"):
        scan_obstacles(views)
