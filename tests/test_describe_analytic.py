"""The describer on analytic scenes whose answers are computed by hand, and against the numpy twin."""

from __future__ import annotations

import math

import numpy as np
import pytest

import naive
import scenes
from fastsmartway import (
    DescriberConfig,
    Intrinsics,
    View,
    column_distances,
    describe_frontal,
    describe_panorama,
)

K64 = Intrinsics.from_hfov(64, 64, 90.0)
K256 = Intrinsics.from_hfov(256, 256, 90.0)
FRONTAL_YAWS = (30.0, 0.0, -30.0)
CONFIG = DescriberConfig()


def wall_ahead(distance_m: float) -> scenes.Box:
    return ((distance_m, distance_m + 0.2), (-100.0, 100.0), (0.0, 3.0))


def pooled_columns(intrinsics: Intrinsics, yaws, crop_deg: float = 30.0, pitch_deg: float = 0.0):
    """Azimuths of every column the frontal description pools (computed here, not by the package)."""
    pooled = []
    for yaw in yaws:
        az = scenes.column_azimuths_deg(intrinsics, yaw, pitch_deg)
        pooled.append(az[np.abs(az - yaw) <= crop_deg])
    return np.concatenate(pooled)


def bin_mask(az: np.ndarray, low: float, high: float, last: bool = False) -> np.ndarray:
    return (az >= low) & ((az < high) | (last & (az <= high)))


def test_wall_columns_read_distance_over_cosine():
    """Each column of a level camera facing a wall at d reads d / cos(azimuth)."""
    view = scenes.views([wall_ahead(2.0)], [0.0], K64)[0]
    scan = column_distances(view)
    expected = 2.0 / np.cos(np.radians(scenes.column_azimuths_deg(K64, 0.0)))
    np.testing.assert_allclose(scan.distance_m, expected, rtol=1e-5)


def test_wall_forward_bin_is_mean_of_distance_over_cosine():
    """A wall at d: every frontal bin reads the mean of d / cos(azimuth) over its pooled columns."""
    d = 3.0
    description = describe_frontal(scenes.views([wall_ahead(d)], FRONTAL_YAWS, K256))
    az = pooled_columns(K256, FRONTAL_YAWS)
    edges = [(36, 60), (12, 36), (-12, 12), (-36, -12), (-60, -36)]
    for direction, (low, high) in zip(description.directions, edges, strict=True):
        inside = bin_mask(az, low, high, last=high == 60)
        expected = float(np.mean(d / np.cos(np.radians(az[inside]))))
        assert direction.distance_m == pytest.approx(expected, rel=1e-5)
    forward = description.directions[2]
    assert forward.label == "go forward"
    assert (
        forward.sentence
        == f"If you go forward, obstacle appears at {forward.distance_m:.1f} meters."
    )
    assert forward.distance_m == pytest.approx(3.0, abs=0.07)


def test_corridor_side_walls_and_end_wall():
    """A corridor 2 m wide and 8 m long: columns read the first wall along their azimuth."""
    boxes = [
        ((-1.0, 20.0), (1.0, 1.2), (0.0, 3.0)),  # left wall
        ((-1.0, 20.0), (-1.2, -1.0), (0.0, 3.0)),  # right wall
        ((8.0, 8.2), (-1.2, 1.2), (0.0, 3.0)),  # end wall
    ]
    views = scenes.views(boxes, FRONTAL_YAWS, K256)
    for view in views:
        scan = column_distances(view)
        a = np.radians(scan.azimuth_deg)
        with np.errstate(divide="ignore"):
            side = 1.0 / np.abs(np.sin(a))
        end = np.where(np.cos(a) > 0, 8.0 / np.cos(a), np.inf)
        expected = np.minimum(np.minimum(side, end), CONFIG.max_range_m)
        np.testing.assert_allclose(scan.distance_m, expected, rtol=1e-4)
    description = describe_frontal(views)
    statuses = [d.status for d in description.directions]
    assert statuses == ["obstacle", "obstacle", "clear", "obstacle", "obstacle"]
    left60, left30, forward, right30, right60 = (d.distance_m for d in description.directions)
    assert left60 == pytest.approx(right60, rel=1e-4)
    assert left30 == pytest.approx(right30, rel=1e-4)
    assert left60 < left30 < forward


def test_box_obstacle_in_one_bin():
    """A box 2 m away at 30 degrees left shows only in the "turn left 30" bin; the rest is clear."""
    centre = (2.0 * math.cos(math.radians(30)), 2.0 * math.sin(math.radians(30)))
    box = ((centre[0] - 0.15, centre[0] + 0.15), (centre[1] - 0.15, centre[1] + 0.15), (0.0, 1.0))
    description = describe_frontal(scenes.views([box], FRONTAL_YAWS, K256))
    az = pooled_columns(K256, FRONTAL_YAWS)
    inside = bin_mask(az, 12, 36)
    hits = np.minimum(scenes.ray_box_2d(az[inside], box), CONFIG.max_range_m)
    left30 = description.directions[1]
    assert left30.label == "turn left 30 degrees"
    assert left30.distance_m == pytest.approx(float(hits.mean()), rel=1e-4)
    assert left30.min_distance_m == pytest.approx(float(hits.min()), rel=1e-4)
    assert left30.min_distance_m < 2.0
    others = [d for i, d in enumerate(description.directions) if i != 1]
    assert all(d.status == "clear" and d.distance_m == CONFIG.max_range_m for d in others)
    assert (
        others[0].sentence
        == "If you turn left 60 degrees, path is clear for moving forward in 10.0 meters."
    )


def test_floor_alone_reads_clear():
    """Without the floor filter the floor would read about 1.2 m; with it an empty room is clear."""
    description = describe_frontal(scenes.views([], FRONTAL_YAWS, K256))
    assert [d.status for d in description.directions] == ["clear"] * 5
    assert all(d.distance_m == CONFIG.max_range_m for d in description.directions)


def test_low_step_and_overhead_shelf_are_ignored():
    """A 10 cm step and a shelf above 1.5 m are not obstacles, even with every row in use."""
    step = ((1.0, 1.5), (-3.0, 3.0), (0.0, 0.10))
    shelf = ((1.5, 2.0), (-3.0, 3.0), (1.6, 2.2))
    config = DescriberConfig(bottom_half=False)
    description = describe_frontal(scenes.views([step, shelf], FRONTAL_YAWS, K256), config)
    assert [d.status for d in description.directions] == ["clear"] * 5
    table = ((1.5, 2.0), (-3.0, 3.0), (0.6, 0.75))  # a table top at obstacle height is seen
    seen = describe_frontal(scenes.views([step, table], FRONTAL_YAWS, K256), config)
    assert seen.directions[2].status == "obstacle"
    assert seen.directions[2].min_distance_m == pytest.approx(1.5, rel=1e-3)


@pytest.mark.parametrize("pitch_deg", [20.0, -10.0])
def test_pitched_camera(pitch_deg):
    """A camera pitched 20 degrees down (or 10 up) still filters the floor and reads a wall at 2 m."""
    empty = describe_frontal(scenes.views([], FRONTAL_YAWS, K256, pitch_deg=pitch_deg))
    assert [d.status for d in empty.directions] == ["clear"] * 5
    views = scenes.views([wall_ahead(2.0)], FRONTAL_YAWS, K256, pitch_deg=pitch_deg)
    description = describe_frontal(views)
    assert description.directions[2].min_distance_m == pytest.approx(2.0, rel=2e-3)
    assert description.directions[2].distance_m == pytest.approx(2.0, rel=0.03)
    reference = naive.frontal(views, CONFIG)
    for direction, (label, mean, minimum) in zip(description.directions, reference, strict=True):
        assert direction.label == label
        assert direction.distance_m == pytest.approx(mean, rel=1e-5)
        assert direction.min_distance_m == pytest.approx(minimum, rel=1e-5)


def test_room_panorama():
    """A 6 x 4 m room seen as a 12-view panorama: view i reads the mean wall distance over its centre."""
    walls = [
        ((4.0, 4.2), (-3.0, 3.0), (0.0, 2.5)),
        ((-2.2, -2.0), (-3.0, 3.0), (0.0, 2.5)),
        ((-2.2, 4.2), (1.5, 1.7), (0.0, 2.5)),
        ((-2.2, 4.2), (-2.7, -2.5), (0.0, 2.5)),
    ]
    yaws = [30.0 * i for i in range(12)]
    description = describe_panorama(scenes.views(walls, yaws, K256))
    assert len(description) == 12
    labels = [d.label for d in description.directions]
    assert labels[:4] == [
        "go forward",
        "turn left 30 degrees",
        "turn left 60 degrees",
        "turn left 90 degrees",
    ]
    assert labels[6] == "turn around"
    assert labels[11] == "turn right 30 degrees"
    for direction, yaw in zip(description.directions, yaws, strict=True):
        az = scenes.column_azimuths_deg(K256, yaw)
        central = az[64:192]  # the paper's crop: columns [64, 192) of 256
        hits = np.min([scenes.ray_box_2d(central, wall) for wall in walls], axis=0)
        assert direction.distance_m == pytest.approx(float(hits.mean()), rel=1e-4)


def test_kernels_agree_with_numpy_twin_on_a_cluttered_room():
    """Frontal and panorama values equal the literal numpy reference on a room with furniture."""
    boxes = [
        ((3.0, 3.2), (-4.0, 4.0), (0.0, 2.5)),
        ((1.0, 1.6), (0.4, 1.0), (0.0, 0.45)),
        ((1.8, 2.4), (-1.5, -0.9), (0.6, 0.8)),
        ((0.5, 0.7), (-0.3, -0.1), (0.0, 0.1)),
    ]
    for config in (CONFIG, DescriberConfig(bottom_half=False, max_range_m=5.0)):
        frontal_views = scenes.views(boxes, FRONTAL_YAWS, K64, height_m=0.9, pitch_deg=5.0)
        got = describe_frontal(frontal_views, config)
        for direction, (label, mean, minimum) in zip(
            got.directions, naive.frontal(frontal_views, config), strict=True
        ):
            assert direction.label == label
            assert direction.distance_m == pytest.approx(mean, rel=1e-5)
            assert direction.min_distance_m == pytest.approx(minimum, rel=1e-5)
            assert (direction.status, direction.sentence) == naive.sentence(label, mean, config)
        pano_views = scenes.views(boxes, [30.0 * i for i in range(12)], K64)
        got = describe_panorama(pano_views, config)
        for direction, (label, mean, minimum) in zip(
            got.directions, naive.panorama(pano_views, config), strict=True
        ):
            assert direction.label == label
            assert direction.distance_m == pytest.approx(mean, rel=1e-5)
            assert direction.min_distance_m == pytest.approx(minimum, rel=1e-5)


def test_depth_beyond_range_is_free_and_never_an_obstacle():
    """+inf and depth beyond max_range_m read as clear at max_range_m; an all-far view is not no_data."""
    depth = np.full((16, 16), np.inf, np.float32)
    depth[10:, :8] = 25.0
    view = View(depth=depth, intrinsics=Intrinsics.from_hfov(16, 16))
    scan = column_distances(view)
    assert np.all(scan.distance_m == 10.0)


def test_blind_columns_are_no_data_not_clear():
    """A column with no valid pixel is NaN; a bin made only of such columns reads no_data."""
    depth = np.full((32, 32), 2.0, np.float32)
    depth[:, :5] = np.nan
    depth[16:, 5:9] = 0.0
    depth[:16, 5:9] = 2.0  # valid, but in the top half that the describer does not use
    scan = column_distances(View(depth=depth, intrinsics=Intrinsics.from_hfov(32, 32)))
    assert np.all(np.isnan(scan.distance_m[:9]))
    assert not np.any(np.isnan(scan.distance_m[9:]))
    blind = View(
        depth=np.full((32, 32), np.nan, np.float32), intrinsics=Intrinsics.from_hfov(32, 32)
    )
    description = describe_frontal([blind, blind, blind])
    assert [d.status for d in description.directions] == ["no_data"] * 5
    assert (
        description.directions[0].sentence
        == "If you turn left 60 degrees, no depth data is available."
    )
    assert all(d.distance_m is None and d.min_distance_m is None for d in description.directions)


def test_frontal_view_with_only_one_view_leaves_side_bins_without_data():
    """Only the forward view: the 60-degree bins are outside its crop and read no_data."""
    description = describe_frontal(scenes.views([wall_ahead(2.0)], [0.0], K64))
    assert [d.status for d in description.directions] == [
        "no_data",
        "obstacle",
        "obstacle",
        "obstacle",
        "no_data",
    ]
