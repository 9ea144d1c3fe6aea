"""Analytic scenes for the describer tests: a floor and axis-aligned boxes, ray cast in numpy.

Robot frame (docs/conventions.md): x forward, y left, z up, origin on the
floor under the robot. A box is ``((x0, x1), (y0, y1), (z0, z1))``.
"""

from __future__ import annotations

import math

import numpy as np

from fastsmartway import Intrinsics, View

Box = tuple[tuple[float, float], tuple[float, float], tuple[float, float]]


def pixel_rays(intrinsics: Intrinsics, yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """(H, W, 3) robot-frame displacement per metre of z-depth, for every pixel."""
    k = intrinsics
    v, u = np.mgrid[0 : k.height, 0 : k.width].astype(np.float64)
    rx = (u - k.cx) / k.fx
    ry = (v - k.cy) / k.fy
    p = math.radians(pitch_deg)
    forward = math.cos(p) - ry * math.sin(p)
    left = -rx
    up = -(math.sin(p) + ry * math.cos(p))
    yaw = math.radians(yaw_deg)
    x = forward * math.cos(yaw) - left * math.sin(yaw)
    y = forward * math.sin(yaw) + left * math.cos(yaw)
    return np.stack([x, y, up], axis=-1)


def render(
    boxes: list[Box],
    intrinsics: Intrinsics,
    yaw_deg: float = 0.0,
    height_m: float = 1.25,
    pitch_deg: float = 0.0,
    floor: bool = True,
) -> np.ndarray:
    """z-depth (float32, metres) of the scene seen by a camera at the robot origin; +inf for no hit."""
    rays = pixel_rays(intrinsics, yaw_deg, pitch_deg)
    origin = np.array([0.0, 0.0, height_m])
    best = np.full(rays.shape[:2], np.inf)
    if floor:
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -height_m / rays[..., 2]
        best = np.where((rays[..., 2] < 0) & (t > 0), np.minimum(best, t), best)
    for box in boxes:
        t_near = np.full(rays.shape[:2], -np.inf)
        t_far = np.full(rays.shape[:2], np.inf)
        for axis in range(3):
            low, high = box[axis]
            d = rays[..., axis]
            o = origin[axis]
            with np.errstate(divide="ignore", invalid="ignore"):
                t1 = (low - o) / d
                t2 = (high - o) / d
            parallel = d == 0
            inside = (o >= low) & (o <= high)
            t1 = np.where(parallel, np.where(inside, -np.inf, np.inf), t1)
            t2 = np.where(parallel, np.where(inside, np.inf, -np.inf), t2)
            t_near = np.maximum(t_near, np.minimum(t1, t2))
            t_far = np.minimum(t_far, np.maximum(t1, t2))
        hit = (t_near <= t_far) & (t_near > 0)
        best = np.where(hit, np.minimum(best, t_near), best)
    return best.astype(np.float32)


def views(
    boxes: list[Box],
    yaws_deg,
    intrinsics: Intrinsics,
    height_m: float = 1.25,
    pitch_deg: float = 0.0,
    floor: bool = True,
) -> list[View]:
    return [
        View(
            depth=render(boxes, intrinsics, yaw, height_m, pitch_deg, floor),
            intrinsics=intrinsics,
            yaw_deg=yaw,
            height_m=height_m,
            pitch_deg=pitch_deg,
        )
        for yaw in yaws_deg
    ]


def column_azimuths_deg(
    intrinsics: Intrinsics, yaw_deg: float, pitch_deg: float = 0.0
) -> np.ndarray:
    u = np.arange(intrinsics.width, dtype=np.float64)
    return yaw_deg - np.degrees(
        np.arctan2((u - intrinsics.cx) / intrinsics.fx, math.cos(math.radians(pitch_deg)))
    )


def ray_box_2d(azimuth_deg: np.ndarray, box: Box) -> np.ndarray:
    """Ground distance along each horizontal azimuth to the box's footprint (inf: miss)."""
    a = np.radians(azimuth_deg)
    dx, dy = np.cos(a), np.sin(a)
    t_near = np.full(a.shape, -np.inf)
    t_far = np.full(a.shape, np.inf)
    for d, (low, high) in ((dx, box[0]), (dy, box[1])):
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = low / d
            t2 = high / d
        t1 = np.where(d == 0, np.where((low <= 0) & (high >= 0), -np.inf, np.inf), t1)
        t2 = np.where(d == 0, np.where((low <= 0) & (high >= 0), np.inf, -np.inf), t2)
        t_near = np.maximum(t_near, np.minimum(t1, t2))
        t_far = np.minimum(t_far, np.maximum(t1, t2))
    return np.where((t_near <= t_far) & (t_near > 0), t_near, np.inf)
