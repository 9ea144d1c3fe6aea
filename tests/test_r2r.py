"""R2R-CE episodes: the real 100 evaluation episodes (slimmed copy), habitat conventions, malformed files."""

from __future__ import annotations

import gzip
import json
import math
from pathlib import Path

import numpy as np
import pytest

from fastsmartway.episode import (
    habitat_forward,
    habitat_to_world,
    habitat_yaw_deg,
    world_to_habitat,
    yaw_to_habitat_rotation,
)
from fastsmartway.errors import DatasetError
from fastsmartway.eval import load_r2r_ce

DATA = Path(__file__).resolve().parent / "data"
EPISODES = DATA / "r2r_ce_opennav100.json.gz"
GT = DATA / "r2r_ce_opennav100_gt.json.gz"


def test_all_hundred_episodes_load_with_ground_truth():
    """All 100 load, every one with dense ground truth; counts and known values hold."""
    episodes = load_r2r_ce(EPISODES, GT)
    assert len(episodes) == 100
    assert len({e.episode_id for e in episodes}) == 100
    assert all(e.gt_locations and len(e.gt_locations) >= 2 for e in episodes)
    seven = next(e for e in episodes if e.episode_id == 7)
    assert seven.scene_name == "x8F5xyUWy9e"
    assert seven.geodesic_distance == pytest.approx(10.45, abs=0.005)
    assert seven.instruction.startswith("Go straight past the pool.")
    assert seven.goal_radius == 3.0
    assert len(seven.gt_locations) == 42
    assert seven.gt_locations[0] == pytest.approx(seven.start_position, abs=1e-4)
    assert np.linalg.norm(np.subtract(seven.gt_locations[-1], seven.goal_position)) < 0.5
    assert len({e.scene_name for e in episodes}) > 5


def test_start_rotation_gives_vln_ce_heading():
    """The heading is the start rotation applied to -z, computed here with explicit quaternion products."""

    def qmul(a, b):
        ax, ay, az, aw = a
        bx, by, bz, bw = b
        return (
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        )

    for episode in load_r2r_ce(EPISODES):
        q = episode.start_rotation
        conjugate = (-q[0], -q[1], -q[2], q[3])
        rotated = qmul(qmul(q, (0.0, 0.0, -1.0, 0.0)), conjugate)[:3]
        assert habitat_forward(q) == pytest.approx(rotated, abs=1e-9)
        yaw = math.radians(episode.start_yaw_deg)
        # world yaw 0 is habitat -z; CCW about up turns -z toward -x
        assert (-math.sin(yaw), 0.0, -math.cos(yaw)) == pytest.approx(rotated, abs=1e-9)


def test_yaw_and_coordinate_round_trips():
    """Yaw -> quaternion -> yaw, and habitat -> world -> habitat, are identities; +90 yaw looks along -x."""
    for yaw in (-179.0, -90.0, 0.0, 30.0, 90.0, 180.0):
        assert habitat_yaw_deg(yaw_to_habitat_rotation(yaw)) == pytest.approx(yaw)
    assert habitat_forward(yaw_to_habitat_rotation(90.0)) == pytest.approx(
        (-1.0, 0.0, 0.0), abs=1e-12
    )
    p = (1.5, 0.2, -3.0)
    assert world_to_habitat(habitat_to_world(p)) == pytest.approx(p)
    assert habitat_to_world((0.0, 1.0, -2.0)) == (2.0, -0.0, 1.0)


def write(tmp_path, name, obj):
    path = tmp_path / name
    with gzip.open(path, "wt") as handle:
        json.dump(obj, handle)
    return path


def real():
    with gzip.open(EPISODES, "rt") as handle:
        return json.load(handle)


@pytest.mark.parametrize(
    ("mutate", "words"),
    [
        (lambda d: d.pop("episodes"), ["top level", "'episodes'", "missing"]),
        (lambda d: d["episodes"][0].pop("scene_id"), ["episode 7", "'scene_id'", "missing"]),
        (
            lambda d: d["episodes"][0].__setitem__("start_position", [0, 1]),
            ["episode 7", "start_position", "3 finite"],
        ),
        (
            lambda d: d["episodes"][0].__setitem__("start_rotation", "north"),
            ["episode 7", "start_rotation", "list"],
        ),
        (
            lambda d: d["episodes"][0]["instruction"].pop("instruction_text"),
            ["episode 7", "instruction_text"],
        ),
        (lambda d: d["episodes"][0].__setitem__("goals", []), ["episode 7", "goals"]),
        (lambda d: d["episodes"][1].__setitem__("episode_id", 7), ["episode 7", "more than once"]),
        (
            lambda d: d["episodes"][0].__setitem__("reference_path", [[0, 0, "x"]]),
            ["episode 7", "reference_path"],
        ),
    ],
)
def test_malformed_episode_files_name_the_episode_and_key(tmp_path, mutate, words):
    """Each defect raises DatasetError naming the file, the episode and the key."""
    data = real()
    mutate(data)
    with pytest.raises(DatasetError) as caught:
        load_r2r_ce(write(tmp_path, "bad.json.gz", data))
    for word in words:
        assert word in str(caught.value), str(caught.value)


def test_malformed_ground_truth(tmp_path):
    """Unknown ids, a missing entry and malformed locations in the ground truth are DatasetError."""
    with gzip.open(GT, "rt") as handle:
        gt = json.load(handle)
    extra = dict(gt, **{"999999": {"locations": [[0, 0, 0]]}})
    with pytest.raises(DatasetError, match="999999"):
        load_r2r_ce(EPISODES, write(tmp_path, "gt.json.gz", extra))
    assert len(load_r2r_ce(EPISODES, write(tmp_path, "gt2.json.gz", extra), strict_gt=False)) == 100
    missing = {k: v for k, v in gt.items() if k != "7"}
    with pytest.raises(DatasetError, match="episode 7: no ground truth"):
        load_r2r_ce(EPISODES, write(tmp_path, "gt3.json.gz", missing))
    broken = dict(gt, **{"7": {"locations": "here"}})
    with pytest.raises(DatasetError, match="episode 7, key 'locations'"):
        load_r2r_ce(EPISODES, write(tmp_path, "gt4.json.gz", broken))


def test_plain_json_and_unreadable_files(tmp_path):
    """Uncompressed JSON loads too; a missing or non-JSON file is DatasetError."""
    plain = tmp_path / "val.json"
    plain.write_text(json.dumps(real()))
    assert len(load_r2r_ce(plain)) == 100
    with pytest.raises(DatasetError, match="cannot read"):
        load_r2r_ce(tmp_path / "nope.json")
    junk = tmp_path / "junk.json"
    junk.write_text("{not json")
    with pytest.raises(DatasetError, match="not a JSON file"):
        load_r2r_ce(junk)
