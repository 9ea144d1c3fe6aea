"""The habitat backend on both habitat-sim APIs it meets (0.1.7: VLN-CE's, and 0.2.5), and the
adapter's scene, collision and load-error rules (docs/habitat.md)."""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
import pytest

import habitat_sim_standins
from fastsmartway import Move, SimulatorError
from fastsmartway.episode import yaw_to_habitat_rotation
from fastsmartway.habitat import HabitatEnvironment, in_process_backend
from fastsmartway.habitat.standin import SimulatorBackend
from test_habitat import r2r_episodes, scenes  # noqa: F401  (a fixture)


@pytest.fixture(params=["0.1.7", "0.2.5"])
def habitat_sim(request, monkeypatch):
    module = habitat_sim_standins.make(request.param)
    monkeypatch.setitem(sys.modules, "habitat_sim", module)
    return module


def test_sensors_are_configured_on_either_api(habitat_sim, tmp_path):
    """0.1.7 has no CameraSensorSpec and takes the field of view as parameters["hfov"], a
    string; 0.2.5 takes CameraSensorSpec.hfov: the sensors are the asked ones on both."""
    scene, navmesh = tmp_path / "a.glb", tmp_path / "a.navmesh"
    scene.write_bytes(b"glTF")
    navmesh.write_bytes(b"mesh")
    backend = in_process_backend(depth_px=64, rgb_px=48, hfov_deg=79.0, height_m=0.88)
    backend.load_scene(str(scene), str(navmesh))
    backend.set_agent_state([1.0, 0.0, 2.0], list(yaw_to_habitat_rotation(30.0)))
    rgb, depth = backend.render([0.0])
    assert rgb.shape == (48, 48, 3)
    assert rgb.dtype == np.uint8
    assert depth.shape == (64, 64)
    assert depth.dtype == np.float32
    assert float(depth[0, 0]) == pytest.approx(79.0)  # the field of view the sensor was given
    position, rotation = backend.get_agent_state()
    assert position == pytest.approx([1.0, 0.0, 2.0])
    assert rotation == pytest.approx(list(yaw_to_habitat_rotation(30.0)), abs=1e-6)
    assert backend.geodesic_distance([0, 0, 0], [3, 0, 4]) == pytest.approx(5.0)
    sensors = backend.sim.config.agents[0].sensor_specifications
    assert [s.position for s in sensors] == [[0.0, 0.88, 0.0]] * 2


def test_a_scene_habitat_cannot_load_is_a_simulator_error_naming_it(habitat_sim, tmp_path):
    """habitat-sim raises a bare RuntimeError from C++ in-process; the adapter's reset turns it
    into a SimulatorError that names the scene."""
    folder = tmp_path / "mp3d" / "broken"
    folder.mkdir(parents=True)
    (folder / "broken.glb").write_bytes(b"")  # the stand-in, as habitat, cannot load it
    (folder / "broken.navmesh").write_bytes(b"mesh")
    env = HabitatEnvironment(in_process_backend(), str(tmp_path))
    episode = r2r_episodes((5,))[0]
    episode = dataclasses.replace(episode, scene_id="mp3d/broken/broken.glb")
    with pytest.raises(SimulatorError, match=r"broken\.glb.*RuntimeError.*Cannot load"):
        env.reset(episode)


class _Slope(SimulatorBackend):
    """A ramp: every step rises 10 cm as it goes, as habitat's navmesh does on a stair."""

    def try_step(self, start, end):
        moved = super().try_step(start, end)
        return [moved[0], float(start[1]) + 0.10, moved[2]]


def test_climbing_a_slope_is_not_a_collision(scenes):  # noqa: F811
    """The collision rule compares horizontal distance moved with the distance asked (as
    habitat-sim's step filter does, on the floor plane): height gained is not a collision,
    and the distance moved is the floor covered."""
    env = HabitatEnvironment(_Slope(), str(scenes))
    env.reset(r2r_episodes((5,))[0])
    result = env.execute(Move(turn_deg=0.0, forward_m=0.5))
    assert result.collided is False
    assert result.moved_m == pytest.approx(0.5, abs=1e-3)
    assert env.position()[1] == pytest.approx(r2r_episodes((5,))[0].start_position[1] + 0.2)


def test_sliding_along_a_wall_is_a_collision(scenes):  # noqa: F811
    """The stand-in slides as habitat's navmesh does: the step covers less floor than asked."""
    env = HabitatEnvironment(SimulatorBackend(), str(scenes))
    env.reset(r2r_episodes((5,))[0])
    for turn in (0.0, 45.0, 90.0, 135.0, 180.0, -45.0, -90.0, -135.0):
        result = env.execute(Move(turn_deg=turn, forward_m=20.0))
        assert result.collided is True  # no room of a procedural scene is 20 m across
        assert result.moved_m < 20.0


def test_the_top_down_view_on_either_api(habitat_sim, tmp_path):
    """get_topdown_view is called as both releases bind it (0.1.7 takes no eps), and its
    column-major grid and float32 bounds come back as a C-ordered grid and lists; the world
    image puts each sample where habitat's frame says it is."""
    from fastsmartway.episode import habitat_to_world
    from fastsmartway.topdown import TopDownView

    scene, navmesh = tmp_path / "a.glb", tmp_path / "a.navmesh"
    scene.write_bytes(b"glTF")
    navmesh.write_bytes(b"mesh")
    backend = in_process_backend()
    backend.load_scene(str(scene), str(navmesh))
    grid, bounds = backend.topdown_view(0.1, 0.0)
    assert grid.dtype == np.bool_
    assert grid.flags.c_contiguous
    assert grid.shape == (int(3.5 / np.float32(0.1)), int(6.0 / np.float32(0.1)))  # (z, x)
    assert bounds == [pytest.approx([-2.0, -0.1, -1.0]), pytest.approx([4.0, 0.1, 2.5])]
    view = TopDownView.from_habitat(grid, bounds, 0.1, 0.0)
    image, (x0, _, _, y1) = view.world_image()
    for hx, hz in ((-1.5, -0.5), (3.5, 2.0), (1.0, 1.5), (2.0, 0.4), (3.0, -0.5), (0.4, 2.0)):
        wx, wy, _ = habitat_to_world((hx, 0.0, hz))
        row, col = int((y1 - wy) / 0.1), int((wx - x0) / 0.1)
        assert bool(image[row, col]) == (hx + 2 * hz < 3.0), (hx, hz)
    empty, _ = backend.topdown_view(0.1, 1.5)  # another floor's height: nothing navigable
    assert not empty.any()
