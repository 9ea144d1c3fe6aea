"""Bad input raises InvalidInputError naming the argument; good input of any layout gives one answer."""

from __future__ import annotations

import math

import numpy as np
import pytest

import scenes
from fastsmartway import (
    DescriberConfig,
    FastSmartWayError,
    Intrinsics,
    InvalidInputError,
    View,
    column_distances,
    describe_frontal,
    describe_panorama,
)

K = Intrinsics.from_hfov(32, 24, 90.0)
DEPTH = np.full((24, 32), 2.0, np.float32)


def test_invalid_input_error_is_a_value_error_and_a_package_error():
    """Callers can catch it as ValueError or as the package's base error."""
    assert issubclass(InvalidInputError, ValueError)
    assert issubclass(InvalidInputError, FastSmartWayError)


@pytest.mark.parametrize(
    ("make", "words"),
    [
        (lambda: View(depth=np.ones((24, 32, 1), np.float32), intrinsics=K), ["depth", "2-D"]),
        (lambda: View(depth=np.ones(32, np.float32), intrinsics=K), ["depth", "2-D"]),
        (lambda: View(depth=np.ones((0, 32), np.float32), intrinsics=K), ["depth", "non-empty"]),
        (lambda: View(depth=np.ones((32, 24), np.float32), intrinsics=K), ["depth", "(24, 32)"]),
        (lambda: View(depth=[[1.0, 2.0]], intrinsics=K), ["depth", "numpy array", "list"]),
        (
            lambda: View(depth=np.ones((24, 32), np.uint16), intrinsics=K),
            ["depth_scale", "uint16", "0.001"],
        ),
        (lambda: View(depth=np.ones((24, 32), np.int32), intrinsics=K), ["depth", "int32"]),
        (lambda: View(depth=np.ones((24, 32), bool), intrinsics=K), ["depth", "bool"]),
        (
            lambda: View(depth=np.ones((24, 32), np.uint16), intrinsics=K, depth_scale=0.0),
            ["depth_scale", "positive"],
        ),
        (
            lambda: View(depth=np.ones((24, 32), np.uint16), intrinsics=K, depth_scale=math.nan),
            ["depth_scale", "finite"],
        ),
        (lambda: View(depth=DEPTH), ["intrinsics", "Intrinsics"]),
        (lambda: View(depth=DEPTH, intrinsics=(1, 1, 1, 1)), ["intrinsics", "tuple"]),
        (lambda: View(), ["depth", "rgb", "neither"]),
        (lambda: View(depth=DEPTH, intrinsics=K, yaw_deg=math.nan), ["yaw_deg", "finite"]),
        (lambda: View(depth=DEPTH, intrinsics=K, yaw_deg=math.inf), ["yaw_deg", "finite"]),
        (lambda: View(depth=DEPTH, intrinsics=K, height_m=math.nan), ["height_m", "finite"]),
        (lambda: View(depth=DEPTH, intrinsics=K, pitch_deg=90.0), ["pitch_deg", "(-90, 90)"]),
        (lambda: View(depth=DEPTH, intrinsics=K, pitch_deg="5"), ["pitch_deg", "'5'"]),
        (
            lambda: View(depth=DEPTH, intrinsics=K, rgb=np.zeros((4, 4), np.uint8)),
            ["rgb", "(H, W, 3)"],
        ),
        (
            lambda: View(depth=DEPTH, intrinsics=K, rgb=np.zeros((4, 4, 3), np.float32)),
            ["rgb", "uint8"],
        ),
        (lambda: View(depth=DEPTH, intrinsics=K, rgb=b"PNG..."), ["rgb", "JPEG"]),
        (
            lambda: View(rgb=np.zeros((4, 4, 3), np.uint8), depth_scale=0.001),
            ["depth_scale", "without depth"],
        ),
        (lambda: Intrinsics(0.0, 10.0, 1.0, 1.0, 4, 4), ["fx", "positive focal length"]),
        (lambda: Intrinsics(10.0, -1.0, 1.0, 1.0, 4, 4), ["fy", "positive focal length"]),
        (lambda: Intrinsics(10.0, 10.0, math.nan, 1.0, 4, 4), ["cx", "finite"]),
        (lambda: Intrinsics(10.0, 10.0, 1.0, 1.0, 0, 4), ["width", "positive integer"]),
        (lambda: Intrinsics(10.0, 10.0, 1.0, 1.0, 4, 2.5), ["height", "positive integer"]),
        (lambda: Intrinsics.from_hfov(4, 4, 180.0), ["hfov_deg", "(0, 180)"]),
        (lambda: DescriberConfig(close_m=-1.0), ["close_m", ">= 0"]),
        (lambda: DescriberConfig(mid_m=0.4), ["mid_m", "close_m"]),
        (lambda: DescriberConfig(max_range_m=0.0), ["max_range_m", "> 0"]),
        (
            lambda: DescriberConfig(min_obstacle_height_m=2.0),
            ["max_obstacle_height_m", "min_obstacle_height_m"],
        ),
        (lambda: DescriberConfig(frontal_bins=0), ["frontal_bins", "integer >= 1"]),
        (lambda: DescriberConfig(decimals=1.5), ["decimals", "integer"]),
        (lambda: DescriberConfig(max_range_m=math.inf), ["max_range_m", "finite"]),
        (lambda: DescriberConfig(bottom_half="yes"), ["bottom_half", "bool"]),
        (
            lambda: DescriberConfig(panorama_half_width_deg=0.0),
            ["panorama_half_width_deg", "(0, 180]"],
        ),
        (lambda: describe_frontal([]), ["views", "non-empty"]),
        (lambda: describe_panorama([]), ["views", "non-empty"]),
        (lambda: describe_frontal(View(depth=DEPTH, intrinsics=K)), ["views", "single View"]),
        (
            lambda: describe_frontal([View(depth=DEPTH, intrinsics=K), DEPTH]),
            ["views[1]", "View", "ndarray"],
        ),
        (
            lambda: describe_panorama([View(rgb=np.zeros((4, 4, 3), np.uint8))]),
            ["views[0]", "depth"],
        ),
        (
            lambda: describe_frontal([View(depth=DEPTH, intrinsics=K)], config={}),
            ["config", "DescriberConfig"],
        ),
        (lambda: column_distances(DEPTH), ["view", "View", "ndarray"]),
    ],
)
def test_bad_input_raises_a_clear_error(make, words):
    """Each bad argument raises InvalidInputError whose message names it and what was expected."""
    with pytest.raises(InvalidInputError) as caught:
        make()
    message = str(caught.value)
    for word in words:
        assert word in message, f"{word!r} not in {message!r}"


def _frontal_views(depths, **kwargs):
    return [
        View(depth=d, intrinsics=K64, yaw_deg=y, **kwargs)
        for d, y in zip(depths, (30.0, 0.0, -30.0), strict=True)
    ]


K64 = Intrinsics.from_hfov(64, 48, 90.0)


def _scene_depths():
    boxes = [((2.0, 2.3), (-0.5, 0.4), (0.0, 1.0)), ((1.0, 1.5), (0.6, 1.4), (0.0, 0.6))]
    return [scenes.render(boxes, K64, yaw) for yaw in (30.0, 0.0, -30.0)]


def test_layouts_and_dtypes_give_the_same_answer():
    """Fortran-ordered, strided, float64 and scaled uint16 depth describe like C-ordered float32."""
    base = [np.round(d, 3).astype(np.float32) for d in _scene_depths()]
    reference = describe_frontal(_frontal_views(base))
    fortran = [np.asfortranarray(d) for d in base]
    strided = [np.repeat(d, 2, axis=1)[:, ::2] for d in base]
    assert not strided[0].flags.c_contiguous
    float64 = [d.astype(np.float64) for d in base]
    for variant in (fortran, strided, float64):
        got = describe_frontal(_frontal_views(variant))
        assert got == reference
        assert [d.distance_m for d in got.directions] == [
            d.distance_m for d in reference.directions
        ]
    finite = [np.where(np.isfinite(d), d, 0.0) for d in base]
    millimetres = [np.round(d * 1000).astype(np.uint16) for d in finite]
    scaled = describe_frontal(_frontal_views(millimetres, depth_scale=0.001))
    float_again = describe_frontal(
        _frontal_views([(m * np.float32(0.001)).astype(np.float32) for m in millimetres])
    )
    assert scaled == float_again
    assert [d.distance_m for d in scaled.directions] == [
        d.distance_m for d in float_again.directions
    ]


def test_input_arrays_are_never_modified():
    """The caller's depth keeps its values and stays writeable; the View's copy is read-only."""
    depths = _scene_depths()
    originals = [d.copy() for d in depths]
    views = _frontal_views(depths)
    describe_frontal(views)
    describe_panorama(views)
    column_distances(views[0])
    for d, original in zip(depths, originals, strict=True):
        np.testing.assert_array_equal(d, original)
        assert d.flags.writeable
    assert not views[0].depth.flags.writeable
    with pytest.raises(ValueError, match="read-only"):
        views[0].depth[0, 0] = 1.0


def test_float32_c_depth_is_not_copied():
    """A C-ordered float32 depth is shared, not copied (the View holds a read-only view of it)."""
    depth = np.ones((24, 32), np.float32)
    view = View(depth=depth, intrinsics=K)
    assert np.shares_memory(view.depth, depth)


def test_replace_does_not_scale_twice():
    """dataclasses.replace on a uint16 view keeps metres: depth_scale is consumed at construction."""
    import dataclasses

    view = View(depth=np.full((24, 32), 2000, np.uint16), intrinsics=K, depth_scale=0.001)
    turned = dataclasses.replace(view, yaw_deg=30.0)
    assert view.depth_scale is None
    np.testing.assert_allclose(turned.depth, 2.0)


def test_intrinsics_from_hfov_matches_the_convention():
    """fx = fy = (W/2)/tan(hfov/2), principal point at the pixel-centre middle."""
    k = Intrinsics.from_hfov(256, 256, 90.0)
    assert k.fx == pytest.approx(128.0)
    assert k.fy == pytest.approx(128.0)
    assert (k.cx, k.cy) == (127.5, 127.5)
    wide = Intrinsics.from_hfov(640, 480, 60.0)
    assert wide.fx == pytest.approx(320.0 / math.tan(math.radians(30.0)))
    assert (wide.cx, wide.cy, wide.width, wide.height) == (319.5, 239.5, 640, 480)


def test_view_repr_is_short():
    """A View's repr shows shapes, not pixel dumps."""
    text = repr(View(depth=DEPTH, intrinsics=K, rgb=np.zeros((4, 4, 3), np.uint8)))
    assert "array(24, 32)" in text
    assert "array(4, 4, 3)" in text
    assert len(text) < 300
