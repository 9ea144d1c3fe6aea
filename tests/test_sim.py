"""The built-in simulator: rendering against analytic depth, collisions, geodesics, episodes, baselines."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import fastsmartway as fsw
from fastsmartway import InvalidInputError, Move, describe_frontal, sim
from fastsmartway.episode import world_to_habitat, yaw_to_habitat_rotation
from fastsmartway.testing import check_robot, check_sensor

T = 0.05  # half a wall's thickness


def wall(x0, y0, x1, y1):
    return sim.Box("wall", x0, y0, x1, y1)


def hall(furniture=(), front_wall_x=6.0):
    """One 10 x 6 m room with a wall across it at x = front_wall_x (y from -3 to 3)."""
    walls = [
        wall(-T, -3 - T, 10 + T, -3 + T),
        wall(-T, 3 - T, 10 + T, 3 + T),
        wall(-T, -3 + T, T, 3 - T),
        wall(10 - T, -3 + T, 10 + T, 3 - T),
        wall(front_wall_x - T, -3 + T, front_wall_x + T, 3 - T),
    ]
    return sim.Scene(
        (sim.Room("hall", "hallway", 0.0, -3.0, 10.0, 3.0),), tuple(walls), tuple(furniture)
    )


def test_rendered_depth_matches_analytic_depth():
    """A level camera 3.95 m from a wall's face: wall pixels read 3.95, floor pixels 1.25 / ry."""
    world = sim.Simulator(hall())
    world.place(2.0, 0.0, 0.0)
    depth, labels, _, _ = world.render(0.0, 64)
    k = fsw.Intrinsics.from_hfov(64, 64)
    ry = (np.arange(64) - k.cy) / k.fy
    face = 6.0 - T - 2.0
    for v in range(64):
        for u in (10, 32, 50):
            floor = 1.25 / ry[v] if ry[v] > 0 else np.inf
            ceiling = (2.5 - 1.25) / -ry[v] if ry[v] < 0 else np.inf
            expected = min(face, floor, ceiling)
            assert depth[v, u] == pytest.approx(expected, rel=1e-5), (v, u)
    assert sim.simulator.label_name(int(labels[32, 32])) == "wall"


def test_rendered_box_depth_and_label():
    """A box 1.5 m ahead shows at its front face's depth with its label; behind it, the wall."""
    sofa = sim.Box("sofa", 3.5, -0.5, 4.4, 0.5, 0.0, 0.85)
    world = sim.Simulator(hall([sofa]))
    world.place(2.0, 0.0, 0.0)
    depth, labels, _, _ = world.render(0.0, 128)
    row_sofa = 64 + 36  # seat height (0.39 m): the ray meets the sofa's front at z-depth 1.5
    assert depth[row_sofa, 64] == pytest.approx(1.5, rel=1e-5)
    assert sim.simulator.label_name(int(labels[row_sofa, 64])) == "sofa"
    assert depth[60, 64] == pytest.approx(
        6.0 - T - 2.0, rel=1e-5
    )  # near the horizon, above the sofa


def test_describer_on_simulator_views_reads_the_wall_distance():
    """Three frontal views 2.5 m from a wall: "go forward" reports 2.5 m (its closest column)."""
    world = sim.Simulator(hall(front_wall_x=4.55))
    world.place(2.0, 0.0, 0.0)
    description = describe_frontal(world.observe([30.0, 0.0, -30.0]))
    forward = description.directions[2]
    assert forward.min_distance_m == pytest.approx(2.5, abs=0.01)
    assert forward.status == "obstacle"
    assert forward.distance_m == pytest.approx(
        2.5 * np.mean(1 / np.cos(np.radians(np.linspace(-12, 12, 50)))), rel=0.02
    )


def test_guard_stops_the_robot_short_of_the_wall():
    """With the motion guard (the default), driving 5 m at a wall 3 m ahead stops before touching it."""
    world = sim.Simulator(hall())
    world.place(3.0, 0.0, 0.0)
    result = world.execute(Move(0.0, 5.0))
    assert result.guard_stopped
    assert not result.collided
    gap = (6.0 - T) - (world.x + 0.18)  # wall face minus the robot's front edge
    assert world.guard.safety_margin_m - 0.01 <= gap <= world.guard.safety_margin_m + 0.05
    assert world.guard_stops == 1


def test_collision_stops_the_robot_at_the_wall():
    """Without a guard, driving 5 m at a wall 3 m ahead stops at the wall face minus the robot radius, reporting a collision."""
    world = sim.Simulator(hall(), guard=None)
    world.place(3.0, 0.0, 0.0)
    result = world.execute(Move(0.0, 5.0))
    assert result.collided
    assert result.moved_m == pytest.approx(6.0 - T - 0.18 - 3.0, abs=0.07)
    assert world.collisions == 1
    free = world.execute(Move(180.0, 1.0))
    assert not free.collided
    assert free.moved_m == pytest.approx(1.0)
    assert world.yaw_deg == pytest.approx(180.0)


def l_corridor():
    """Rooms x 0..2, y 0..6 and x 0..8, y 6..8: an L-shaped corridor 2 m wide."""
    walls = [
        wall(-T, -T, 2 + T, T),  # bottom
        wall(2 - T, T, 2 + T, 6 - T),  # inner side of the vertical leg
        wall(2 + T, 6 - T, 8 + T, 6 + T),  # inner side of the horizontal leg
        wall(8 - T, 6 + T, 8 + T, 8 - T),  # far end
        wall(-T, 8 - T, 8 + T, 8 + T),  # top
        wall(-T, T, T, 8 - T),  # left
    ]
    rooms = (sim.Room("hall", "hallway", 0, 0, 2, 6), sim.Room("corridor", "hallway", 0, 6, 8, 8))
    return sim.Scene(rooms, tuple(walls), ())


def test_geodesic_distance_on_an_l_shaped_corridor():
    """From (1, 1) to (7, 7) the geodesic goes round the inner corner: hand-computed 10.57 m."""
    grid = sim.OccupancyGrid.from_scene(l_corridor())
    corner = (2 - T - 0.18, 6 + T + 0.18)
    expected = math.dist((1, 1), corner) + math.dist(corner, (7, 7))
    got = grid.geodesic((1.0, 1.0), (7.0, 7.0))
    assert expected == pytest.approx(10.57, abs=0.01)
    assert (
        expected <= got <= expected * 1.06
    )  # an 8-connected grid over-estimates off-axis legs a little
    assert got > math.dist((1, 1), (7, 7)) + 1.0
    straight = grid.geodesic((1.0, 1.0), (1.0, 5.0))
    assert straight == pytest.approx(4.0, abs=0.06)


def test_unreachable_goal_is_an_error_and_never_generated():
    """Two rooms with no doorway: a path between them raises; the generator only returns reachable pairs."""
    walls = [wall(-T, -T, 8 + T, T), wall(-T, 4 - T, 8 + T, 4 + T), wall(-T, T, T, 4 - T),
             wall(8 - T, T, 8 + T, 4 - T), wall(4 - T, T, 4 + T, 4 - T)]  # fmt: skip
    rooms = (sim.Room("a", "office", 0, 0, 4, 4), sim.Room("b", "kitchen", 4, 0, 8, 4))
    scene = sim.Scene(rooms, tuple(walls), ())
    grid = sim.OccupancyGrid.from_scene(scene)
    with pytest.raises(InvalidInputError, match="not reachable"):
        sim.shortest_path(grid, (1.0, 1.0), (7.0, 1.0))
    episode = sim.generate_episode(scene, 3, min_geodesic_m=2.0, max_geodesic_m=20.0, grid=grid)
    world = sim.Simulator(scene)
    assert math.isfinite(world.geodesic_distance(episode.start_position, episode.goal_position))


@pytest.mark.parametrize(
    ("make", "words"),
    [
        (
            lambda: sim.Scene(
                (sim.Room("r", "office", 0, 0, 4, 4),), (wall(0, 0, 2, 0.1), wall(1, 0, 3, 0.1)), ()
            ),
            "overlap",
        ),
        (
            lambda: sim.Scene(
                (sim.Room("r", "office", 0, 0, 4, 4),), (), (sim.Box("sofa", 5, 5, 6, 6, 0, 1),)
            ),
            "no room",
        ),
        (lambda: sim.Scene((sim.Room("r", "garage", 0, 0, 4, 4),), (), ()), "unknown type"),
        (lambda: sim.Box("sofa", 1, 1, 0, 2, 0, 1), "x0 < x1"),
        (lambda: sim.Box("piano", 0, 0, 1, 1, 0, 1), "unknown label"),
        (lambda: sim.Scene.from_dict({"walls": []}), "scene data"),
    ],
)
def test_bad_scene_data_is_a_scene_error(make, words):
    """Overlapping walls, furniture outside rooms, unknown types or labels: SceneError (an InvalidInputError)."""
    with pytest.raises(sim.SceneError, match=words):
        make()


def test_starting_inside_furniture_is_an_error():
    """Placing the robot inside a piece of furniture raises InvalidInputError."""
    sofa = sim.Box("sofa", 3.5, -0.5, 4.4, 0.5, 0.0, 0.85)
    world = sim.Simulator(hall([sofa]))
    with pytest.raises(InvalidInputError, match="not free"):
        world.place(4.0, 0.0, 0.0)
    episode = fsw.Episode("x", "hall", world_to_habitat((4.0, 0.0, 0.0)), yaw_to_habitat_rotation(0.0),
                          world_to_habitat((8.0, 0.0, 0.0)), 3.0, (), "go")  # fmt: skip
    with pytest.raises(InvalidInputError):
        world.reset(episode)


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5])
def test_generated_scenes_and_episodes(seed):
    """Scenes have 3-7 typed rooms and connected free space; episodes are reachable, 5-20 m, reproducible."""
    scene = sim.generate_scene(seed)
    assert 3 <= len(scene.rooms) <= 7
    assert (
        scene == sim.generate_scene(seed) or scene.to_dict() == sim.generate_scene(seed).to_dict()
    )
    grid = sim.OccupancyGrid.from_scene(scene)
    assert grid.rooms_connected(scene)
    episode = sim.generate_episode(scene, seed, grid=grid)
    assert episode == sim.generate_episode(scene, seed)
    assert 5.0 <= episode.geodesic_distance <= 20.0
    world = sim.Simulator(scene)
    assert world.geodesic_distance(episode.start_position, episode.goal_position) == pytest.approx(
        episode.geodesic_distance
    )
    steps = np.linalg.norm(np.diff(np.array(episode.gt_locations), axis=0), axis=1)
    assert np.all(steps <= 0.25 + 1e-6)
    assert episode.instruction.endswith(".")
    for point in episode.gt_locations:
        x, y, _ = fsw.episode.habitat_to_world(point)
        assert world.grid.is_free(x, y)


def test_scene_json_round_trip():
    """A scene survives to_json / from_dict unchanged."""
    scene = sim.generate_scene(11)
    again = sim.Scene.from_dict(json.loads(scene.to_json()))
    assert again.to_dict() == scene.to_dict()


def test_simulator_passes_the_sensor_and_robot_contracts():
    """The simulator implements Sensor and Robot (checked by the package's contract checks)."""
    world = sim.Simulator(hall())
    world.place(2.0, 0.0, 0.0)
    check_sensor(world)
    check_robot(world)
    views = world.observe([0.0])
    assert views[0].depth.shape == (256, 256)
    assert views[0].rgb.shape == (224, 224, 3)


def test_ground_truth_tagger_names_visible_furniture():
    """A sofa in front of the camera is tagged; an image that is not the simulator's is an error."""
    sofa = sim.Box("sofa", 3.5, -0.8, 4.4, 0.8, 0.0, 0.85)
    plant = sim.Box("plant", 8.5, 2.0, 8.9, 2.4, 0.0, 1.1)
    world = sim.Simulator(hall([sofa, plant], front_wall_x=9.5))
    world.place(2.0, 0.0, 0.0)
    views = world.observe([0.0, 180.0])
    tags = sim.GroundTruthTagger(world).tag([v.rgb for v in views])
    assert tags[0][0] == "sofa"
    assert "sofa" not in tags[1]
    with pytest.raises(LookupError):
        sim.GroundTruthTagger(world).tag([np.zeros((4, 4, 3), np.uint8)])


def test_oracle_succeeds_on_procedural_episodes():
    """The privileged oracle, through the real prompts, parser, state machine and clamps, reaches SR >= 0.9."""
    episodes = sim.procedural_episodes(12, seed=100)
    from fastsmartway.factory import NavigatorFactory

    report = fsw.eval.evaluate(episodes, sim.ProceduralEnvironment, NavigatorFactory("oracle", fsw.AgentConfig(), {}),
                          workers=2, progress=False)  # fmt: skip
    assert report.errors == 0
    assert report.aggregate["success"]["mean"] >= 0.9
    assert report.aggregate["ndtw"]["mean"] > 0.6


def test_random_baseline_answers_every_phase_validly():
    """The random baseline's replies always parse (it runs whole episodes without parse failures)."""
    scene = sim.generate_scene(5)
    world = sim.Simulator(scene)
    episode = sim.generate_episode(scene, 5, grid=world.grid)
    world.reset(episode)
    for config, structured in (
        (fsw.AgentConfig(), True),
        (fsw.AgentConfig(fpbr=False, disambiguation=False), False),
    ):
        world.reset(episode)
        nav = fsw.Navigator(sim.RandomMLLM(seed=1), world, world, config=config,
                            structured_output=structured)  # fmt: skip
        result = nav.run(episode.instruction)
        assert all(r.failure is None for r in result.records)
        assert all(not r.problems for r in result.records)
