"""The Habitat adapter through its backend seam, with a stand-in built on the package's simulator:
in-process and through the bridge subprocess, frames, motion, dense paths, errors and the CLI."""

from __future__ import annotations

import dataclasses
import gzip
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fastsmartway import Move, SimulatorError, sim
from fastsmartway.episode import habitat_yaw_deg, yaw_to_habitat_rotation
from fastsmartway.errors import DatasetError
from fastsmartway.eval import evaluate, load_r2r_ce
from fastsmartway.habitat import (
    BridgeBackend,
    HabitatEnvironment,
    HabitatFactory,
    bridge_server,
    in_process_backend,
    opennav100_ids,
    resolve_scene,
)
from fastsmartway.habitat.check import run_checks
from fastsmartway.habitat.standin import SimulatorBackend

DATA = Path(__file__).resolve().parent / "data"
STANDIN = "fastsmartway.habitat.standin:SimulatorBackend"


def r2r_episodes(seeds=(5, 6)):
    """Procedural episodes in R2R-CE's form, their scenes under mp3d/proc-<seed>/."""
    out = []
    for seed in seeds:
        scene = sim.generate_scene(seed)
        episode = sim.generate_episode(scene, seed)
        out.append(dataclasses.replace(episode, episode_id=seed,
                                       scene_id=f"mp3d/proc-{seed}/proc-{seed}.glb"))  # fmt: skip
    return out


@pytest.fixture
def scenes(tmp_path):
    for seed in (5, 6):
        folder = tmp_path / "scene_datasets" / "mp3d" / f"proc-{seed}"
        folder.mkdir(parents=True)
        (folder / f"proc-{seed}.glb").write_bytes(b"glTF")
        (folder / f"proc-{seed}.navmesh").write_bytes(b"navmesh")
    return tmp_path / "scene_datasets"


def write_r2r(path, episodes):
    """The episodes as VLN-CE's {split}.json.gz and {split}_gt.json.gz."""
    data = {"episodes": [
        {"episode_id": e.episode_id, "trajectory_id": 1, "scene_id": e.scene_id,
         "start_position": list(e.start_position), "start_rotation": list(e.start_rotation),
         "info": {"geodesic_distance": e.geodesic_distance},
         "goals": [{"position": list(e.goal_position), "radius": 3.0}],
         "instruction": {"instruction_text": e.instruction},
         "reference_path": [list(p) for p in e.reference_path]}
        for e in episodes]}  # fmt: skip
    gt = {str(e.episode_id): {"locations": [list(p) for p in e.gt_locations]} for e in episodes}
    episodes_file, gt_file = path / "val.json.gz", path / "val_gt.json.gz"
    episodes_file.write_bytes(gzip.compress(json.dumps(data).encode()))
    gt_file.write_bytes(gzip.compress(json.dumps(gt).encode()))
    return episodes_file, gt_file


def test_frames_on_the_real_episodes_agree_with_the_bridge():
    """On the 100 real episodes: yaw <-> quaternion round trips, and the bridge's own (Python 3.8)
    yaw formula agrees with the package's."""
    episodes = load_r2r_ce(DATA / "r2r_ce_opennav100.json.gz")
    for episode in episodes:
        yaw = habitat_yaw_deg(episode.start_rotation)
        assert habitat_yaw_deg(yaw_to_habitat_rotation(yaw)) == pytest.approx(yaw, abs=1e-9)
        assert bridge_server._quaternion_yaw_deg(episode.start_rotation) == pytest.approx(
            yaw, abs=1e-6
        )
        q = bridge_server._yaw_quaternion(yaw)
        assert habitat_yaw_deg(q) == pytest.approx(yaw, abs=1e-9)
    assert sorted(opennav100_ids(), key=int) == sorted(
        (str(e.episode_id) for e in episodes), key=int
    )


def test_scene_resolution_and_its_errors(scenes, tmp_path):
    """mp3d/<scene>/<scene>.glb under --scenes (or its mp3d child); clear errors otherwise."""
    glb, navmesh = resolve_scene(scenes, "mp3d/proc-5/proc-5.glb")
    assert glb.name == "proc-5.glb"
    assert navmesh.suffix == ".navmesh"
    assert resolve_scene(scenes / "mp3d", "mp3d/proc-5/proc-5.glb")[0] == glb
    with pytest.raises(DatasetError, match="not found at"):
        resolve_scene(scenes, "mp3d/nope/nope.glb")
    (scenes / "mp3d" / "proc-6" / "proc-6.navmesh").unlink()
    with pytest.raises(DatasetError, match="navmesh is missing"):
        resolve_scene(scenes, "mp3d/proc-6/proc-6.glb")
    with pytest.raises(DatasetError, match="not a folder"):
        resolve_scene(tmp_path / "missing", "mp3d/proc-5/proc-5.glb")


def test_in_process_environment_views_motion_and_dense_path(scenes):
    """Views in metres at the asked yaws; forward in 0.25 m steps with the remainder last (under
    forward_remainder="execute"); every position recorded."""
    from fastsmartway.habitat import HabitatConfig

    episode = r2r_episodes((5,))[0]
    env = HabitatEnvironment(SimulatorBackend(), scenes, HabitatConfig(forward_remainder="execute"))
    env.reset(episode)
    views = env.observe([30.0, 0.0, -30.0])
    assert [v.yaw_deg for v in views] == [30.0, 0.0, -30.0]
    assert views[0].depth.shape == (256, 256)
    assert views[0].rgb.shape == (224, 224, 3)
    assert np.nanmax(np.where(np.isfinite(views[1].depth), views[1].depth, np.nan)) > 1.5
    start = np.array(env.position())
    result = env.execute(Move(0.0, 0.6))
    path = np.array(env.path())
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    if not result.collided:
        assert len(path) == 4  # start, 0.25, 0.5, 0.6
        assert steps == pytest.approx([0.25, 0.25, 0.1], abs=1e-6)
        assert result.moved_m == pytest.approx(0.6, abs=1e-6)
    assert steps.max() <= 0.25 + 1e-6
    assert np.linalg.norm(np.array(env.position()) - start) == pytest.approx(
        result.moved_m, abs=1e-6
    )


def test_driving_into_a_wall_is_a_reported_collision(scenes):
    """A 30 m drive stops at the wall and says it collided."""
    env = HabitatEnvironment(SimulatorBackend(), scenes)
    env.reset(r2r_episodes((5,))[0])
    result = env.execute(Move(0.0, 30.0))
    assert result.collided
    assert result.moved_m < 30.0


def test_a_geodesic_that_disagrees_with_the_episode_is_noted(scenes):
    """info.geodesic_distance 50% off the navmesh's: reset notes it (and logs a warning)."""
    episode = r2r_episodes((5,))[0]
    env = HabitatEnvironment(SimulatorBackend(), scenes)
    env.reset(dataclasses.replace(episode, geodesic_distance=episode.geodesic_distance * 1.5))
    assert env.notes
    assert "differs" in env.notes[0]
    env.reset(episode)
    assert env.notes == []


def test_the_bridge_gives_the_same_results_as_in_process(scenes):
    """The stand-in served through the stdin/stdout bridge: identical arrays and motion."""
    episode = r2r_episodes((5,))[0]
    local = HabitatEnvironment(SimulatorBackend(), scenes)
    bridge = BridgeBackend(sys.executable, backend=STANDIN)
    try:
        remote = HabitatEnvironment(bridge, scenes)
        for env in (local, remote):
            env.reset(episode)
        a, b = local.observe([0.0, 90.0]), remote.observe([0.0, 90.0])
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x.depth, y.depth)
            np.testing.assert_array_equal(x.rgb, y.rgb)
        for env in (local, remote):
            env.execute(Move(45.0, 1.1))
        np.testing.assert_allclose(np.array(local.path()), np.array(remote.path()), atol=1e-9)
        assert local.geodesic_distance(
            episode.start_position, episode.goal_position
        ) == pytest.approx(remote.geodesic_distance(episode.start_position, episode.goal_position))
        a_view, b_view = local.top_down_view(), remote.top_down_view()
        np.testing.assert_array_equal(a_view.navigable, b_view.navigable)
        assert (a_view.lower_x, a_view.lower_z) == (b_view.lower_x, b_view.lower_z)
    finally:
        bridge.close()


class _CountingTopDown(SimulatorBackend):
    calls = 0

    def topdown_view(self, meters_per_pixel, height):
        type(self).calls += 1
        return super().topdown_view(meters_per_pixel, height)


def test_the_top_down_view_shows_the_scene_where_it_is(scenes):
    """Free floor where the episode starts, none inside a wall, one view per scene and floor
    (asked again on the same scene, habitat is not asked again)."""
    from fastsmartway.episode import habitat_to_world

    episode = r2r_episodes((5,))[0]
    env = HabitatEnvironment(_CountingTopDown(), scenes)
    env.reset(episode)
    view = env.top_down_view()
    env.reset(episode)
    assert env.top_down_view() is view
    assert _CountingTopDown.calls == 1
    image, (x0, _, _, y1) = view.world_image()

    def navigable(wx, wy):
        row = math.floor((y1 - wy) / view.meters_per_pixel)
        col = math.floor((wx - x0) / view.meters_per_pixel)
        inside = 0 <= row < image.shape[0] and 0 <= col < image.shape[1]
        return inside and bool(image[row, col])

    sx, sy, _ = habitat_to_world(episode.start_position)
    assert navigable(sx, sy)
    scene = sim.generate_scene(5)
    bx0, by0, bx1, by1 = scene.bounds
    inner = [w for w in scene.walls if bx0 + 0.5 < w.x0 and w.x1 < bx1 - 0.5
             and by0 + 0.5 < w.y0 and w.y1 < by1 - 0.5]  # fmt: skip
    assert inner
    for wall in inner:  # a wall inside the scene: no floor in its middle
        assert not navigable((wall.x0 + wall.x1) / 2, (wall.y0 + wall.y1) / 2)
    free = sim.OccupancyGrid.from_scene(scene).free
    assert 0.8 < image.mean() / free.mean() * (image.size / free.size) < 1.25  # as much floor


class _NoTopDown:
    """A user's backend written before topdown_view: everything but it."""

    def __init__(self):
        self._inner = SimulatorBackend()

    def __getattr__(self, name):
        if name == "topdown_view":
            raise AttributeError(name)
        return getattr(self._inner, name)


def test_a_backend_without_a_top_down_view_gets_a_map_that_says_so(scenes, tmp_path):
    """Episodes run as before; each map file holds the episode and the path, and why it has
    no navigable area."""
    from fastsmartway.topdown import read_episode_map

    episode = r2r_episodes((5,))[0]
    env = HabitatEnvironment(_NoTopDown(), scenes)
    env.reset(episode)
    with pytest.raises(SimulatorError, match="has no topdown_view"):
        env.top_down_view()
    from fastsmartway import AgentConfig
    from fastsmartway.factory import NavigatorFactory

    report = evaluate([episode], lambda: HabitatEnvironment(_NoTopDown(), scenes),
                      NavigatorFactory("random", AgentConfig(), {}), workers=1, progress=False,
                      trace_dir=tmp_path / "traces")  # fmt: skip
    assert report.errors == 0
    row = report.rows[0]
    episode_map = read_episode_map((tmp_path / row.trace).with_suffix(".map.npz"))
    assert episode_map.view is None
    assert "has no topdown_view" in episode_map.why_no_view
    assert len(episode_map.path) == len(row.positions)
    assert episode_map.goal_position == pytest.approx(episode.goal_position)


def test_bridge_failures_are_simulator_errors():
    """A missing interpreter, a server error and a dead server: SimulatorError, said plainly."""
    with pytest.raises(SimulatorError, match="cannot start it"):
        BridgeBackend("/no/such/python3.8")
    bridge = BridgeBackend(sys.executable, backend=STANDIN)
    with pytest.raises(SimulatorError, match="no such file"):
        bridge.load_scene("/no/scene.glb", "/no/scene.navmesh")
    bridge._process.kill()
    bridge._process.wait()
    with pytest.raises(SimulatorError, match="died"):
        bridge.render([0.0])
    bridge.close()
    no_habitat = BridgeBackend(sys.executable)  # this interpreter has no habitat_sim
    with pytest.raises(SimulatorError, match=r"habitat_sim|No module"):
        no_habitat.render([0.0])
    no_habitat.close()


def test_habitat_not_installed_says_how_to_install():
    """in-process without habitat_sim: one SimulatorError naming conda and the bridge."""
    with pytest.raises(SimulatorError, match="conda install habitat-sim"):
        in_process_backend()


class Crashing(SimulatorBackend):
    """A backend whose process dies rendering one scene (as a segfault in habitat would)."""

    def render(self, yaws_deg):
        import os

        if self.sim is not None and self.sim.scene.seed == 6:
            os._exit(139)
        return super().render(yaws_deg)


def test_evaluate_in_habitat_through_the_bridge_with_a_crash(scenes, monkeypatch):
    """Two episodes through the bridge; the bridge dies in the second: an error row, the first fine."""
    from fastsmartway import AgentConfig
    from fastsmartway.factory import NavigatorFactory

    factory = HabitatFactory(str(scenes), python=sys.executable, backend="test_habitat:Crashing")
    import os

    os.environ["PYTHONPATH"] = os.pathsep.join(
        [str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]
    )
    try:
        report = evaluate(r2r_episodes((5, 6)), factory,
                          NavigatorFactory("random", AgentConfig(), {}), workers=1,
                          progress=False)  # fmt: skip
    finally:
        factory.close()
    rows = {r.episode_id: r for r in report.rows}
    assert rows["5"].error is None
    assert rows["5"].path_length >= 0.0
    assert "SimulatorError" in rows["6"].error
    assert "died" in rows["6"].error


def test_habitat_check_passes_on_the_stand_in(scenes):
    """The conventions check: depth in metres, yaw sign, camera height, geodesic, step size."""
    env = HabitatEnvironment(SimulatorBackend(), scenes)
    checks = run_checks(env, r2r_episodes((5,))[0])
    assert [c.name for c in checks if not c.ok] == []
    assert len(checks) == 7


class _MirroredTopDown(SimulatorBackend):
    """A backend that gets the grid's orientation wrong (z reversed)."""

    def topdown_view(self, meters_per_pixel, height):
        grid, bounds = super().topdown_view(meters_per_pixel, height)
        return grid[::-1], bounds


def test_habitat_check_catches_a_top_down_view_that_does_not_line_up(scenes):
    episode = r2r_episodes((5,))[0]
    good = {c.name: c for c in run_checks(HabitatEnvironment(SimulatorBackend(), scenes), episode)}
    bad = {c.name: c for c in run_checks(HabitatEnvironment(_MirroredTopDown(), scenes), episode)}
    name = "top-down view (the pages' map)"
    assert good[name].ok
    assert not bad[name].ok
    assert [n for n, c in bad.items() if not c.ok] == [name]
    none = run_checks(HabitatEnvironment(_NoTopDown(), scenes), episode)
    assert [c.measured for c in none if not c.ok] == [
        "none: the habitat backend _NoTopDown has no topdown_view"
    ]


def test_cli_eval_r2r_ce_and_habitat_check(scenes, tmp_path):
    """`eval --dataset r2r-ce` through the bridge writes the same report; `habitat-check` prints its table."""
    episodes_file, gt_file = write_r2r(tmp_path, r2r_episodes((5, 6)))
    common = [
        "--scenes",
        str(scenes),
        "--habitat-python",
        sys.executable,
        "--habitat-backend",
        STANDIN,
    ]
    done = subprocess.run(
        [sys.executable, "-m", "fastsmartway.cli", "eval", "--dataset", "r2r-ce", "--episodes-file",
         str(episodes_file), "--gt-file", str(gt_file), "--mllm", "random", "--no-progress",
         "--out", str(tmp_path / "out"), *common],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["episodes"] == 2
    assert report["errors"] == 0
    assert report["settings"]["dataset"] == "r2r-ce"
    check = subprocess.run(
        [sys.executable, "-m", "fastsmartway.cli", "habitat-check", "--episodes-file",
         str(episodes_file), *common],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert check.returncode == 0, check.stdout + check.stderr
    assert "| yaw sign" in check.stdout
    assert "NO" not in check.stdout
    missing = subprocess.run(
        [sys.executable, "-m", "fastsmartway.cli", "eval", "--dataset", "r2r-ce", "--episodes-file",
         str(episodes_file), "--scenes", str(tmp_path / "nowhere"), "--mllm", "random",
         "--no-progress", "--out", str(tmp_path / "o2")],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert missing.returncode == 3  # every episode is an error row: the distinct status
    assert "2 of 2 episode runs ended on an infrastructure error" in missing.stderr
    assert json.loads((tmp_path / "o2" / "report.json").read_text())["errors"] == 2
