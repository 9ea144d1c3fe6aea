"""A fake evaluation environment with known geometry: an empty plane, exact motion, Euclidean geodesics.

Positions are habitat coordinates (y up, forward -z). Top-level factories so a
process pool can pickle them.
"""

from __future__ import annotations

import math

import replies
from fastsmartway import Episode, MotionResult, Navigator, Stop
from fastsmartway.episode import habitat_yaw_deg, world_to_habitat, yaw_to_habitat_rotation
from fastsmartway.eval.metrics import euclidean_distance
from fastsmartway.testing import FixedSensor, ScriptedMLLM


class PlaneRobot:
    def __init__(self, env):
        self.env = env

    def execute(self, command):
        if isinstance(command, Stop):
            return MotionResult(0.0, 0.0)
        env = self.env
        env.yaw_deg += command.turn_deg
        env.x += command.forward_m * math.cos(math.radians(env.yaw_deg))
        env.y += command.forward_m * math.sin(math.radians(env.yaw_deg))
        env.moves += 1
        return MotionResult(command.turn_deg, command.forward_m)


class PlaneEnvironment:
    """An empty plane; ``fail_at_move`` makes ``position()`` raise after that many moves."""

    def __init__(self, fail_at_move=None):
        self.fail_at_move = fail_at_move
        self.sensor = FixedSensor(default_depth_m=20.0)
        self.robot = PlaneRobot(self)
        self.x = self.y = self.yaw_deg = 0.0
        self.moves = 0
        self.episode = None

    def reset(self, episode):
        self.episode = episode
        hx, _, hz = episode.start_position
        self.x, self.y = -hz, -hx
        self.yaw_deg = habitat_yaw_deg(episode.start_rotation)
        self.moves = 0

    def position(self):
        if self.fail_at_move is not None and self.moves >= self.fail_at_move:
            raise RuntimeError("the tracker lost the robot")
        return world_to_habitat((self.x, self.y, 0.0))

    def geodesic_distance(self, a, b):
        return euclidean_distance(a, b)


def episode(episode_id, forward_goal_m, yaw_deg=0.0):
    """Start at the origin facing ``yaw_deg``; the goal ``forward_goal_m`` ahead; gt every metre."""
    yaw = math.radians(yaw_deg)
    direction = (math.cos(yaw), math.sin(yaw))
    steps = [min(float(k), forward_goal_m) for k in range(math.ceil(forward_goal_m) + 1)]
    gt = tuple(world_to_habitat((s * direction[0], s * direction[1], 0.0)) for s in steps)
    return Episode(
        episode_id=episode_id,
        scene_id="plane",
        start_position=(0.0, 0.0, 0.0),
        start_rotation=yaw_to_habitat_rotation(yaw_deg),
        goal_position=gt[-1],
        goal_radius=3.0,
        reference_path=(gt[0], gt[-1]),
        instruction=f"Walk {forward_goal_m} meters straight ahead and stop.",
        geodesic_distance=None,
        gt_locations=gt,
    )


def make_environment():
    return PlaneEnvironment()


def make_failing_environment():
    return PlaneEnvironment(fail_at_move=1)


def make_navigator(env):
    """Forward 2 m at the first decision, then stop (the script depends on nothing else)."""
    return Navigator(
        ScriptedMLLM([replies.initial(1, 2.0), replies.step("E")]), env.sensor, env.robot
    )


class DyingEnvironment(PlaneEnvironment):
    """Kills its own worker process (as the OOM killer would) when reset to episode 2."""

    def reset(self, episode):
        if str(episode.episode_id) == "2":
            import os

            os._exit(137)
        super().reset(episode)


def make_dying_environment():
    return DyingEnvironment()
