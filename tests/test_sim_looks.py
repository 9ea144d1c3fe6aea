"""What the model sees in the built-in world: a silhouette and colours per furniture category,
room colours on floors and walls, map labels that never overlap (docs/simulator.md)."""

from __future__ import annotations

import io
import itertools

import numpy as np
import pytest

import fastsmartway as fsw
from fastsmartway import sim
from fastsmartway.sim import maps
from fastsmartway.sim.scene import FURNITURE, ROOM_FURNITURE, Box, Room, Scene

WALLS = tuple(Box("wall", *w) for w in ((-0.1, -0.1, 6.1, 0.0), (-0.1, 4.9, 6.1, 5.0),
                                        (-0.1, 0.0, 0.0, 4.9), (6.0, 0.0, 6.1, 4.9)))  # fmt: skip


def seen(label: str, size: int = 96):
    """The RGB view and label image of one piece against the far wall, from 2.6 m."""
    kind = next(t for t, held in ROOM_FURNITURE.items() if label in held)
    long_side, short_side, height = FURNITURE[label]
    piece = Box(
        label, 3.0 - long_side / 2, 4.88 - short_side, 3.0 + long_side / 2, 4.88, 0.0, height
    )
    world = sim.Simulator(
        Scene((Room(kind, kind, 0.0, 0.0, 6.0, 4.9),), WALLS, (piece,)), guard=None
    )
    world.place(3.0, 4.88 - short_side - 2.6, 90.0)
    depth, labels, shade, colour = world.render(90.0, size)
    return world.rgb(colour, shade, depth), labels == sim.scene.LABELS.index(label)


def test_every_category_has_its_own_silhouette_or_colours():
    looks = {label: seen(label) for label in FURNITURE}
    for a, b in itertools.combinations(looks, 2):
        (rgb_a, mask_a), (rgb_b, mask_b) = looks[a], looks[b]
        union = np.logical_or(mask_a, mask_b).sum()
        overlap = np.logical_and(mask_a, mask_b).sum() / union
        colour_a = rgb_a[mask_a].reshape(-1, 3).mean(axis=0)
        colour_b = rgb_b[mask_b].reshape(-1, 3).mean(axis=0)
        assert overlap < 0.8 or np.abs(colour_a - colour_b).sum() > 60, (a, b, overlap)


def test_the_ground_truth_label_still_covers_every_part():
    """A piece is drawn as parts, but its label image is its category everywhere it shows."""
    _, mask = seen("table")
    assert mask.sum() > 50
    _rgb, mask = seen("shelf")
    assert mask.sum() > 200


def test_rooms_have_their_own_floor_and_wall_colours():
    rooms = (
        Room("kitchen", "kitchen", 0.0, 0.0, 3.0, 4.9),
        Room("bedroom", "bedroom", 3.0, 0.0, 6.0, 4.9),
    )
    divider = Box("wall", 2.95, 0.0, 3.05, 4.9)
    world = sim.Simulator(Scene(rooms, (*WALLS, divider), ()), guard=None)
    colours = []
    for x in (1.5, 4.5):
        world.place(x, 1.0, 90.0)
        _depth, labels, _shade, colour = world.render(90.0, 64)
        wall = colour[labels == 1]
        floor = colour[labels >= len(sim.scene.LABELS)]
        colours.append((int(np.bincount(wall).argmax()), int(np.bincount(floor).argmax())))
    assert colours[0][0] != colours[1][0], colours  # walls
    assert colours[0][1] != colours[1][1], colours  # floors


def test_the_category_sheet_draws_every_category():
    from PIL import Image

    out = io.BytesIO()
    maps.draw_categories(out, size_px=64)
    image = Image.open(io.BytesIO(out.getvalue()))
    columns, rows = 5, -(-len(FURNITURE) // 5)
    assert image.size == (columns * 70 + 6, rows * (64 + 18 + 6) + 6)


@pytest.mark.parametrize("pixels_per_m", [16, 40])
def test_map_labels_never_overlap(monkeypatch, pixels_per_m):
    made: list[maps.Labeller] = []

    class Recording(maps.Labeller):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)

    monkeypatch.setattr(maps, "Labeller", Recording)
    placed = dropped = 0
    for seed in range(25):
        scene = sim.generate_scene(seed)
        sim.draw_map(scene, io.BytesIO(), episode=sim.generate_episode(scene, seed),
                     pixels_per_m=pixels_per_m, legend=pixels_per_m >= 30)  # fmt: skip
        boxes = made[-1].placed
        for (a0, b0, a1, b1), (c0, d0, c1, d1) in itertools.combinations(boxes, 2):
            assert a1 <= c0 or c1 <= a0 or b1 <= d0 or d1 <= b0, (seed, pixels_per_m)
        placed += len(boxes)
        dropped += len(made[-1].dropped)
    assert dropped <= placed * 0.02, (dropped, placed)


def _brute_depth(world, yaw_deg, size):
    """z-depth by testing every pixel's ray against every drawn box, the floor and the ceiling
    (numpy, no shortcuts): the reference for the renderer's front-to-back painting."""
    k = fsw.Intrinsics.from_hfov(size, size, 90.0)
    v, u = np.mgrid[0:size, 0:size].astype(np.float64)
    left, up = -(u - k.cx) / k.fx, -(v - k.cy) / k.fy
    yaw = np.radians(yaw_deg)
    dx, dy = np.cos(yaw) - left * np.sin(yaw), np.sin(yaw) + left * np.cos(yaw)
    h = world.camera_height_m
    with np.errstate(divide="ignore", invalid="ignore"):
        best = np.where(up < 0, -h / up, np.where(up > 0, (world.scene.ceiling_m - h) / up, np.inf))
        for x0, y0, x1, y1, z0, z1 in world._boxes:
            t0 = np.full(best.shape, -np.inf)
            t1 = np.full(best.shape, np.inf)
            for lo, hi, o, d in ((x0, x1, world.x, dx), (y0, y1, world.y, dy), (z0, z1, h, up)):
                a, c = (lo - o) / d, (hi - o) / d
                inside = (o >= lo) & (o <= hi)
                a = np.where(d == 0, np.where(inside, -np.inf, np.inf), a)
                c = np.where(d == 0, np.where(inside, np.inf, -np.inf), c)
                t0, t1 = np.maximum(t0, np.minimum(a, c)), np.minimum(t1, np.maximum(a, c))
            hit = (t0 <= t1) & (t1 > 0)
            best = np.where(hit & (np.maximum(t0, 1e-6) < best), np.maximum(t0, 1e-6), best)
    return best


@pytest.mark.parametrize("seed", range(6))
def test_the_painted_depth_matches_a_ray_against_every_box(seed):
    scene = sim.generate_scene(seed)
    world = sim.Simulator(scene)
    rng = np.random.default_rng(seed)
    rows, cols = np.nonzero(world.grid.free)
    for _ in range(4):
        i = rng.integers(len(rows))
        world.place(*world.grid.centre(int(rows[i]), int(cols[i])), 0.0)
        yaw = float(rng.uniform(-180, 180))
        depth = world.render(yaw, 48)[0]
        expected = _brute_depth(world, yaw, 48)
        finite = np.isfinite(expected)
        assert np.array_equal(np.isfinite(depth), finite)
        np.testing.assert_allclose(depth[finite], expected[finite], rtol=1e-4, atol=1e-5)
