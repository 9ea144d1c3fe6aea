"""Properties of the describer on random scenes (hypothesis), and agreement with the numpy twin."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import assume, given, strategies as st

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

CONFIG = DescriberConfig()


@st.composite
def cameras(draw):
    width = draw(st.integers(2, 24))
    height = draw(st.integers(2, 24))
    if draw(st.booleans()):
        intrinsics = Intrinsics.from_hfov(width, height, draw(st.floats(30.0, 150.0)))
    else:
        intrinsics = Intrinsics(
            fx=draw(st.floats(2.0, 60.0)),
            fy=draw(st.floats(2.0, 60.0)),
            cx=draw(st.floats(-2.0, width + 2.0)),
            cy=draw(st.floats(-2.0, height - 1.0)),  # the lowest row at or below the axis
            width=width,
            height=height,
        )
    return intrinsics


@st.composite
def random_views(draw, n_views=None):
    intrinsics = draw(cameras())
    n = draw(st.integers(1, 4)) if n_views is None else n_views
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    # pitches for which the lowest image row looks at or below the horizon (View requires it)
    lowest = math.degrees(math.atan2(intrinsics.height - 1 - intrinsics.cy, intrinsics.fy))
    low = max(-40.0, -lowest)
    pitch = draw(st.floats(low, min(89.0, max(40.0, low + 10.0))))
    height = draw(st.floats(0.51, 2.0))  # above every band bottom the configs draw (<= 0.5)
    out = []
    for _ in range(n):
        depth = rng.uniform(0.05, 12.0, (intrinsics.height, intrinsics.width)).astype(np.float32)
        special = rng.random(depth.shape)
        depth[special < 0.05] = np.nan
        depth[(special >= 0.05) & (special < 0.08)] = 0.0
        depth[(special >= 0.08) & (special < 0.10)] = -1.0
        depth[(special >= 0.10) & (special < 0.13)] = np.inf
        yaw = draw(st.floats(-400.0, 400.0))
        out.append(
            View(depth=depth, intrinsics=intrinsics, yaw_deg=yaw, height_m=height, pitch_deg=pitch)
        )
    return out


configs = st.builds(
    DescriberConfig,
    min_obstacle_height_m=st.floats(0.0, 0.5),
    max_obstacle_height_m=st.floats(0.6, 2.0),
    max_range_m=st.floats(1.0, 15.0),
    bottom_half=st.booleans(),
    frontal_crop_deg=st.floats(5.0, 90.0),
)


def assert_same(got, want):
    np.testing.assert_allclose(got, want, rtol=2e-5, atol=2e-5, equal_nan=True)


@given(random_views(n_views=1), configs)
def test_columns_agree_with_numpy_twin(views, config):
    """column_distances equals the literal numpy reference on random depth (invalid, inf and all)."""
    scan = column_distances(views[0], config)
    azimuth, distance = naive.column_values(views[0], config)
    assert_same(scan.distance_m, distance)
    assert_same(naive.wrap_deg(scan.azimuth_deg - azimuth), np.zeros_like(azimuth))


@given(random_views(), configs)
def test_frontal_agrees_with_numpy_twin(views, config):
    """describe_frontal's bin means and minima equal the numpy reference."""
    got = describe_frontal(views, config)
    want = naive.frontal(views, config)
    assert len(got) == config.frontal_bins
    for direction, (label, mean, minimum) in zip(got.directions, want, strict=True):
        assert direction.label == label
        assert (direction.distance_m is None) == math.isnan(mean)
        if direction.distance_m is not None:
            assert_same(direction.distance_m, mean)
            assert_same(direction.min_distance_m, minimum)


@given(random_views(), configs)
def test_panorama_agrees_with_numpy_twin(views, config):
    """describe_panorama's per-view means and minima equal the numpy reference."""
    got = describe_panorama(views, config)
    want = naive.panorama(views, config)
    assert len(got) == len(views)
    for direction, (label, mean, minimum) in zip(got.directions, want, strict=True):
        assert direction.label == label
        assert (direction.distance_m is None) == math.isnan(mean)
        if direction.distance_m is not None:
            assert_same(direction.distance_m, mean)
            assert_same(direction.min_distance_m, minimum)


@st.composite
def box_scenes(draw):
    """1-3 tall boxes (from the floor to 1.4 m, so the bottom half always sees them) around the robot."""
    boxes = []
    for _ in range(draw(st.integers(1, 3))):
        r = draw(st.floats(1.0, 8.0))
        a = math.radians(draw(st.floats(-180.0, 180.0)))
        half = draw(st.floats(0.05, 0.6))
        x, y = r * math.cos(a), r * math.sin(a)
        boxes.append(((x - half, x + half), (y - half, y + half), (0.0, 1.4)))
    return boxes


K = Intrinsics.from_hfov(32, 32, 90.0)
FRONTAL = (30.0, 0.0, -30.0)


def closer(box, factor):
    (x0, x1), (y0, y1), z = box
    return ((x0 * factor, x1 * factor), (y0 * factor, y1 * factor), z)


@given(box_scenes(), st.integers(0, 2), st.floats(0.3, 0.95))
def test_moving_an_obstacle_closer_never_increases_a_distance(boxes, index, factor):
    """Scaling one box toward the robot lowers or keeps every column and every direction."""
    index = index % len(boxes)
    moved = [closer(b, factor) if i == index else b for i, b in enumerate(boxes)]
    assume(all(max(abs(v) for v in b[0]) > 0.4 or max(abs(v) for v in b[1]) > 0.4 for b in moved))
    for yaws, describe in (
        (FRONTAL, describe_frontal),
        ([30.0 * i for i in range(12)], describe_panorama),
    ):
        before = scenes.views(boxes, yaws, K)
        after = scenes.views(moved, yaws, K)
        for a, b in zip(after, before, strict=True):
            assert np.all(column_distances(a).distance_m <= column_distances(b).distance_m + 1e-4)
        for a, b in zip(describe(after).directions, describe(before).directions, strict=True):
            assert a.distance_m <= b.distance_m + 1e-4
            assert a.min_distance_m <= b.min_distance_m + 1e-4


@given(random_views(n_views=1), st.integers(0, 2**32 - 1))
def test_adding_points_farther_than_the_minimum_changes_nothing(views, seed):
    """Filling invalid pixels with points beyond their column's nearest obstacle changes no value."""
    view = views[0]
    before = column_distances(view)
    depth = np.array(view.depth)
    k = view.intrinsics
    p = math.radians(view.pitch_deg)
    rng = np.random.default_rng(seed)
    rows = range(k.height // 2, k.height)
    changed = False
    for u in range(k.width):
        nearest = before.distance_m[u]
        if np.isnan(nearest):
            continue
        rx = (u - k.cx) / k.fx
        for v in rows:
            if not (depth[v, u] > 0) and rng.random() < 0.7:
                ry = (v - k.cy) / k.fy
                per_metre = math.hypot(math.cos(p) - ry * math.sin(p), rx)
                depth[v, u] = (nearest + rng.uniform(0.01, 5.0)) / max(per_metre, 1e-6)
                changed = True
    assume(changed)
    after = column_distances(
        View(
            depth=depth,
            intrinsics=k,
            yaw_deg=view.yaw_deg,
            height_m=view.height_m,
            pitch_deg=view.pitch_deg,
        )
    )
    assert_same(after.distance_m, before.distance_m)


@given(random_views(), st.integers(-12, 12))
def test_rotating_scene_and_yaws_together_rotates_the_answer(views, turns):
    """The same images at yaws turned by 30k degrees: the panorama keeps its distances, azimuths turn by 30k."""
    turned = [
        View(
            depth=v.depth,
            intrinsics=v.intrinsics,
            yaw_deg=v.yaw_deg + 30.0 * turns,
            height_m=v.height_m,
            pitch_deg=v.pitch_deg,
        )
        for v in views
    ]
    before, after = describe_panorama(views), describe_panorama(turned)
    for a, b in zip(after.directions, before.directions, strict=True):
        assert a.distance_m == b.distance_m
        assert (
            naive.wrap_deg(a.yaw_deg - b.yaw_deg - 30.0 * turns) == 0.0
            or abs(naive.wrap_deg(a.yaw_deg - b.yaw_deg - 30.0 * turns)) < 1e-9
        )
    for a, b in zip(turned, views, strict=True):
        scan_a, scan_b = column_distances(a), column_distances(b)
        assert_same(scan_a.distance_m, scan_b.distance_m)
        assert np.all(
            np.abs(naive.wrap_deg(scan_a.azimuth_deg - scan_b.azimuth_deg - 30.0 * turns)) < 1e-9
        )


@given(box_scenes())
def test_rotating_frontal_views_by_one_bin_shifts_the_bins(boxes):
    """A box scene turned by 24 degrees with the views: the four inner bins move one place."""
    before = describe_frontal(scenes.views(boxes, FRONTAL, K))
    # the same images declared 24 degrees further left: the scene turned with the views
    turned_views = [
        View(depth=scenes.render(boxes, K, yaw), intrinsics=K, yaw_deg=yaw + 24.0)
        for yaw in FRONTAL
    ]
    after = describe_frontal(turned_views)
    # bins left to right; after turning left by one bin, old bin j is new bin j - 1
    for j in range(2, 5):
        a, b = after.directions[j - 1], before.directions[j]
        assert (a.distance_m is None) == (b.distance_m is None)
        if a.distance_m is not None:
            assert abs(a.distance_m - b.distance_m) < 1e-6


@given(box_scenes(), st.integers(0, 2**32 - 1), st.floats(0.0, 0.05))
def test_sprinkled_invalid_pixels_barely_change_distances(boxes, seed, share):
    """Up to 5% of pixels made invalid (NaN, 0, negative) moves no direction by more than 5 cm."""
    rng = np.random.default_rng(seed)
    clean = scenes.views(boxes, FRONTAL, Intrinsics.from_hfov(128, 128))
    noisy = []
    for view in clean:
        depth = np.array(view.depth)
        mask = rng.random(depth.shape) < share
        depth[mask] = rng.choice(np.array([np.nan, 0.0, -1.0], np.float32), size=int(mask.sum()))
        noisy.append(View(depth=depth, intrinsics=view.intrinsics, yaw_deg=view.yaw_deg))
    for a, b in zip(
        describe_frontal(noisy).directions, describe_frontal(clean).directions, strict=True
    ):
        assert abs(a.distance_m - b.distance_m) <= 0.05


@given(cameras(), st.integers(1, 13), st.sampled_from([np.nan, 0.0, -2.0]), configs)
def test_all_invalid_views_give_no_data_never_clear(intrinsics, n, fill, config):
    """Views with no valid pixel: every frontal and panorama direction is no_data."""
    views = [
        View(
            depth=np.full((intrinsics.height, intrinsics.width), fill, np.float32),
            intrinsics=intrinsics,
            yaw_deg=30.0 * i,
        )
        for i in range(n)
    ]
    frontal = describe_frontal(views, config)
    panorama = describe_panorama(views, config)
    assert len(frontal) == config.frontal_bins
    assert len(panorama) == n
    for direction in frontal.directions + panorama.directions:
        assert direction.status == "no_data"
        assert direction.distance_m is None
        assert "no depth data" in direction.sentence


@given(random_views(), st.integers(1, 9))
def test_outputs_have_fixed_number_of_directions(views, bins):
    """The frontal description has frontal_bins directions, the panorama one per view."""
    config = DescriberConfig(frontal_bins=bins)
    assert len(describe_frontal(views, config).directions) == bins
    assert len(describe_panorama(views, config).directions) == len(views)
    assert describe_frontal(views, config).text.count("\n") == bins - 1


@given(random_views())
def test_equal_inputs_give_equal_values(views):
    """Describing the same views twice gives equal, equally hashed descriptions."""
    a, b = describe_frontal(views), describe_frontal(list(views))
    assert a == b
    assert hash(a) == hash(b)
    assert a.text == b.text
