"""A slow, literal numpy twin of the spatial describer (`docs/design.md`, "Describer", and `docs/conventions.md`).

Written from the specification, not from the kernels: every step is the
formula of ``docs/conventions.md`` evaluated on whole arrays in float64. The
kernels must agree with it.
"""

from __future__ import annotations

import math

import numpy as np

from fastsmartway import DescriberConfig, View


def wrap_deg(angle):
    """Angles moved into (-180, 180]."""
    angle = np.asarray(angle, dtype=np.float64)
    return angle - 360.0 * np.ceil((angle - 180.0) / 360.0)


def column_values(view: View, config: DescriberConfig):
    """(azimuth_deg, distance_m) per column, following docs/conventions.md and docs/design.md literally."""
    k = view.intrinsics
    depth = np.asarray(view.depth, dtype=np.float64)
    height, width = depth.shape
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    p = math.radians(view.pitch_deg)
    with np.errstate(invalid="ignore", over="ignore"):
        X = (u - k.cx) / k.fx * depth
        Y = (v - k.cy) / k.fy * depth
        Z = depth
        forward = Z * math.cos(p) - Y * math.sin(p)
        left = -X
        above_floor = view.height_m - (Z * math.sin(p) + Y * math.cos(p))
        ground = np.sqrt(forward**2 + left**2)
    rows_used = v >= height // 2 if config.bottom_half else np.ones_like(v, dtype=bool)
    valid = (depth > 0) & ~np.isnan(depth) & rows_used
    obstacle = (
        valid
        & (depth <= config.max_range_m)
        & (above_floor >= config.min_obstacle_height_m)
        & (above_floor <= config.max_obstacle_height_m)
    )
    nearest = np.where(obstacle, ground, np.inf).min(axis=0)
    has_valid = valid.any(axis=0)
    distance = np.where(
        np.isinf(nearest), config.max_range_m, np.minimum(nearest, config.max_range_m)
    )
    distance = np.where(has_valid, distance, np.nan)
    columns = np.arange(width, dtype=np.float64)
    azimuth = wrap_deg(view.yaw_deg - np.degrees(np.arctan2((columns - k.cx) / k.fx, math.cos(p))))
    return azimuth, distance


def label(yaw_deg: float) -> str:
    """The labels of docs/describer.md; angles printed to 0.1 degree without a trailing ".0"."""
    yaw = yaw_deg % 360.0

    def angle(a: float) -> str:
        return f"{a:.1f}".rstrip("0").rstrip(".")

    if angle(yaw) in ("0", "360"):
        return "go forward"
    if angle(yaw) == "180":
        return "turn around"
    if yaw < 180.0:
        return f"turn left {angle(yaw)} degrees"
    return f"turn right {angle(360.0 - yaw)} degrees"


def sentence(direction_label: str, distance, config: DescriberConfig) -> tuple[str, str]:
    """(status, sentence) for one direction; the status is the raw mean's against the
    thresholds (the paper's), the number printed rounded."""
    if distance is None or np.isnan(distance):
        return "no_data", f"If you {direction_label}, no depth data is available."
    printed = f"{distance:.{config.decimals}f}"
    if distance < config.close_m:
        return "very_close", f"If you {direction_label}, there is a very close obstacle."
    if distance < config.mid_m:
        return "obstacle", f"If you {direction_label}, obstacle appears at {printed} meters."
    return (
        "clear",
        f"If you {direction_label}, path is clear for moving forward in {printed} meters.",
    )


def frontal(views, config: DescriberConfig):
    """[(label, mean distance or NaN, min distance or NaN)] left to right."""
    pooled_az, pooled_d = [], []
    for view in views:
        azimuth, distance = column_values(view, config)
        keep = (np.abs(wrap_deg(azimuth - view.yaw_deg)) <= config.frontal_crop_deg) & ~np.isnan(
            distance
        )
        pooled_az.append(azimuth[keep])
        pooled_d.append(distance[keep])
    az = np.concatenate(pooled_az)
    dist = np.concatenate(pooled_d)
    span, n = config.frontal_span_deg, config.frontal_bins
    edges = np.linspace(-span, span, n + 1)
    out = []
    for b in reversed(range(n)):
        low, high = edges[b], edges[b + 1]
        inside = (az >= low) & ((az < high) | ((b == n - 1) & (az <= high)))
        values = dist[inside]
        centre = (low + high) / 2.0
        if n == 5 and span == 60.0:
            centre = [-60.0, -30.0, 0.0, 30.0, 60.0][b]
        if values.size:
            out.append((label(centre), float(values.mean()), float(values.min())))
        else:
            out.append((label(centre), math.nan, math.nan))
    return out


def panorama(views, config: DescriberConfig):
    """[(label, mean distance or NaN, min distance or NaN)] in view order."""
    out = []
    for view in views:
        azimuth, distance = column_values(view, config)
        if config.panorama_half_width_deg is not None:
            half = config.panorama_half_width_deg
        else:  # the central fraction of the width, as the off-axis angle of its edge column
            k = view.intrinsics
            half = math.degrees(math.atan2(config.panorama_crop_fraction * k.width / 2 / k.fx,
                                           math.cos(math.radians(view.pitch_deg)))) + 1e-6  # fmt: skip
        keep = (np.abs(wrap_deg(azimuth - view.yaw_deg)) <= half) & ~np.isnan(distance)
        values = distance[keep]
        if values.size:
            out.append((label(view.yaw_deg), float(values.mean()), float(values.min())))
        else:
            out.append((label(view.yaw_deg), math.nan, math.nan))
    return out
