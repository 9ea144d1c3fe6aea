"""numba kernels of the spatial describer.

Private. The public wrappers in :mod:`fastsmartway.describe` validate their
input once and hand these kernels clean arrays:

* ``depths``: a tuple of C-ordered float32 ``(H_i, W_i)`` z-depth images in
  metres, one per view (a homogeneous tuple, so one call covers all views);
* ``tables``: a tuple of float64 ``(2, W_i)`` per-column tables (see
  :func:`scan_columns`), computed once per camera;
* ``params``: a tuple of float64 ``(7,)`` rows, one per view, of
  ``fx, fy, cx, cy, height_m, pitch_rad, yaw_rad`` (pitch positive down,
  yaw counter-clockwise positive).

Angles are radians here. Everything the kernels call lives in this file,
because numba's cache does not notice changes in other modules. Every kernel
has a slow, literal numpy twin in ``tests/naive.py`` that it must agree with.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_TWO_PI = 2.0 * math.pi


@njit(cache=True, nogil=True)
def wrap_rad(angle: float) -> float:
    """``angle`` moved into (-pi, pi]."""
    return angle - _TWO_PI * math.ceil((angle - math.pi) / _TWO_PI)


@njit(cache=True, nogil=True, inline="always")
def _obstacle_band(lens_h, drop, min_h, max_h, max_range):
    """The depths ``z`` of one image row whose points are obstacles.

    A pixel of depth ``z`` in a row that drops ``drop`` metres per metre of
    depth lies ``lens_h - z * drop`` above the floor; it is an obstacle when
    that height is in ``[min_h, max_h]`` and ``0 < z <= max_range``. Solved
    for ``z`` once per row, the per-pixel test is two comparisons. Returns
    float32 ``(low, high)``; an empty band has ``low > high``.
    """
    # |drop| below 1e-12 changes a point's height by less than 1e-11 m over
    # any sensible range: such a row is level
    if drop > 1e-12:
        low = (lens_h - max_h) / drop
        high = (lens_h - min_h) / drop
    elif drop < -1e-12:
        low = (lens_h - min_h) / drop
        high = (lens_h - max_h) / drop
    elif min_h <= lens_h <= max_h:
        low = 0.0
        high = max_range
    else:
        low = 1.0
        high = 0.0
    # 1e-38 is the smallest positive normal float32: "z > 0" without denormals.
    # Clamping to [0, 2 * max_range] keeps an empty band empty and the float32
    # cast finite when a row is nearly level (drop close to 0).
    low = min(max(low, 1e-38), 2.0 * max_range)
    high = max(min(high, max_range), 0.0)
    return np.float32(low), np.float32(high)


@njit(cache=True, nogil=True, inline="always")
def _cell(z, k, low, high, free2):
    """What one pixel adds to its column's running minimum (see _scan_view)."""
    g2 = z * z * k
    return g2 if (z >= low) & (z <= high) else free2


@njit(cache=True, nogil=True, inline="always")
def _row_terms(v, cy, fy, cos_p, sin_p, lens_h, min_h, max_h, max_range):
    ry = (v - cy) / fy
    forward = cos_p - ry * sin_p  # forward metres per metre of depth
    drop = sin_p + ry * cos_p  # metres below the lens per metre of depth
    low, high = _obstacle_band(lens_h, drop, min_h, max_h, max_range)
    return np.float32(forward * forward), low, high


@njit(cache=True, nogil=True)
def _scan_view(
    depth, lateral2, best, first_row, cy, fy, cos_p, sin_p, lens_h, min_h, max_h, max_range
):
    """Fold rows ``first_row..H-1`` of one view into ``best`` (float32, squared metres).

    ``best`` starts at ``max_range**2`` ("free as far as the sensor sees")
    and keeps, per column, the smallest squared ground distance of an
    obstacle point. Branch-free float32 arithmetic, four rows per pass, so
    that LLVM vectorises the column loop. Whether a column that stayed at
    ``max_range**2`` saw anything at all is settled afterwards, column by
    column (usually by its first pixel): such a column with no valid pixel
    (``z > 0`` is False for NaN) is set to ``+inf``, "no data".
    """
    free2 = np.float32(max_range * max_range)
    height, width = depth.shape
    v = first_row
    while v + 4 <= height:
        k0, lo0, hi0 = _row_terms(v, cy, fy, cos_p, sin_p, lens_h, min_h, max_h, max_range)
        k1, lo1, hi1 = _row_terms(v + 1, cy, fy, cos_p, sin_p, lens_h, min_h, max_h, max_range)
        k2, lo2, hi2 = _row_terms(v + 2, cy, fy, cos_p, sin_p, lens_h, min_h, max_h, max_range)
        k3, lo3, hi3 = _row_terms(v + 3, cy, fy, cos_p, sin_p, lens_h, min_h, max_h, max_range)
        r0 = depth[v]
        r1 = depth[v + 1]
        r2 = depth[v + 2]
        r3 = depth[v + 3]
        for u in range(width):
            l2 = lateral2[u]
            a = _cell(r0[u], k0 + l2, lo0, hi0, free2)
            b = _cell(r1[u], k1 + l2, lo1, hi1, free2)
            c = _cell(r2[u], k2 + l2, lo2, hi2, free2)
            e = _cell(r3[u], k3 + l2, lo3, hi3, free2)
            a = a if a < b else b
            c = c if c < e else e
            a = a if a < c else c
            current = best[u]
            best[u] = a if a < current else current
        v += 4
    while v < height:
        k0, lo0, hi0 = _row_terms(v, cy, fy, cos_p, sin_p, lens_h, min_h, max_h, max_range)
        r0 = depth[v]
        for u in range(width):
            a = _cell(r0[u], k0 + lateral2[u], lo0, hi0, free2)
            current = best[u]
            best[u] = a if a < current else current
        v += 1
    for u in range(width):
        if best[u] >= free2:
            blind = True
            for row in range(first_row, height):
                if depth[row, u] > 0:
                    blind = False
                    break
            if blind:
                best[u] = np.inf


@njit(cache=True, nogil=True)
def _view_distances(depth, table, row, bottom_half, min_h, max_h, max_range):
    """Column distances of one view (see :func:`scan_columns`): float64 ``(W,)``, NaN for no data."""
    height, width = depth.shape
    lateral2 = np.empty(width, np.float32)
    for u in range(width):
        lateral2[u] = table[1, u]
    best = np.full(width, max_range * max_range, np.float32)
    _scan_view(
        depth, lateral2, best, height // 2 if bottom_half else 0,
        row[3], row[1], math.cos(row[5]), math.sin(row[5]),
        row[4], min_h, max_h, max_range,
    )  # fmt: skip
    distance = np.empty(width, np.float64)
    for u in range(width):
        if best[u] == np.inf:
            distance[u] = np.nan
        else:
            distance[u] = min(math.sqrt(np.float64(best[u])), max_range)
    return distance


@njit(cache=True, nogil=True, inline="always")
def _azimuth(yaw, offset):
    """``yaw - offset`` in (-pi, pi], for |yaw| <= pi and |offset| < pi / 2."""
    a = yaw - offset
    if a > math.pi:
        a -= _TWO_PI
    elif a <= -math.pi:
        a += _TWO_PI
    return a


@njit(cache=True, nogil=True)
def scan_columns(depths, tables, params, bottom_half, min_h, max_h, max_range):
    """Per-column nearest obstacle of every view.

    ``tables[i]`` is float64 ``(2, W_i)``: row 0 the angle of each column off
    the optical axis, ``atan2((u - cx) / fx, cos(pitch))`` in radians (left
    of the axis is negative), row 1 the squared lateral ray slope
    ``((u - cx) / fx) ** 2``. They depend only on the camera, so the caller
    computes them once per camera.

    Returns ``(azimuth_rad, distance_m, offset_rad, starts)``: the first three of length
    ``sum(W_i)``, views concatenated in order (``offset_rad``: each column's angle off its
    view's axis, row 0 of its table), and ``starts`` the ``len(depths) + 1`` boundaries (view
    ``i``'s columns are ``starts[i]:starts[i + 1]``). ``distance_m`` is the minimum ground-plane
    distance over the column's obstacle points (valid pixels with depth
    within ``max_range`` whose height above the floor lies in
    ``[min_h, max_h]``), ``max_range`` where the column has valid pixels but
    no obstacle, NaN where it has no valid pixel; clipped to ``max_range``.
    """
    n_views = len(depths)
    starts = np.zeros(n_views + 1, np.int64)
    for i in range(n_views):
        starts[i + 1] = starts[i] + depths[i].shape[1]
    total = starts[n_views]
    azimuth = np.empty(total, np.float64)
    distance = np.empty(total, np.float64)
    offset = np.empty(total, np.float64)
    for i in range(n_views):
        table = tables[i]
        yaw = wrap_rad(params[i][6])
        values = _view_distances(depths[i], table, params[i], bottom_half, min_h, max_h, max_range)
        start = starts[i]
        for u in range(values.shape[0]):
            azimuth[start + u] = _azimuth(yaw, table[0, u])
            distance[start + u] = values[u]
            offset[start + u] = table[0, u]
    return azimuth, distance, offset, starts


@njit(cache=True, nogil=True)
def frontal_bins(azimuth, distance, offset, crop, span, n_bins):
    """Mean and minimum column distance of each frontal bin, right to left, from the columns of
    :func:`scan_columns` (``offset``: each column's angle off its own view's axis, radians).

    Bin ``k`` covers azimuths ``[-span + k*w, -span + (k+1)*w)`` with
    ``w = 2*span/n_bins``; the last bin also holds ``+span``. Only columns
    within ``crop`` of their own view's yaw take part (the column's angle off
    its optical axis, so no wrapping is involved). NaN where a bin holds no
    column with data.
    """
    sums = np.zeros(n_bins, np.float64)
    counts = np.zeros(n_bins, np.int64)
    mins = np.full(n_bins, np.inf)
    bin_width = 2.0 * span / n_bins
    for u in range(distance.shape[0]):
        value = distance[u]
        if math.isnan(value) or abs(offset[u]) > crop:
            continue
        a = azimuth[u]
        if a < -span or a > span:
            continue
        k = math.floor((a + span) / bin_width)
        if k >= n_bins:  # the left edge +span belongs to the leftmost bin
            k = n_bins - 1
        sums[k] += value
        counts[k] += 1
        if value < mins[k]:
            mins[k] = value
    return _means(sums, counts, mins)


@njit(cache=True, nogil=True)
def _means(sums, counts, mins):
    means = np.full(sums.shape[0], np.nan)
    for k in range(sums.shape[0]):
        if counts[k] > 0:
            means[k] = sums[k] / counts[k]
        else:
            mins[k] = np.nan
    return means, mins


@njit(cache=True, nogil=True)
def panorama_bins(distance, offset, starts, half_width):
    """Mean and minimum column distance of each view (view ``i``'s columns are
    ``starts[i]:starts[i + 1]`` of :func:`scan_columns`), over its columns within
    ``half_width[i]`` (radians) of the view's yaw; NaN where none has data."""
    n_views = starts.shape[0] - 1
    sums = np.zeros(n_views, np.float64)
    counts = np.zeros(n_views, np.int64)
    mins = np.full(n_views, np.inf)
    for i in range(n_views):
        for u in range(starts[i], starts[i + 1]):
            value = distance[u]
            if math.isnan(value) or abs(offset[u]) > half_width[i]:
                continue
            sums[i] += value
            counts[i] += 1
            if value < mins[i]:
                mins[i] = value
    return _means(sums, counts, mins)


@njit(cache=True, nogil=True)
def corridor(azimuth, distance, covers, heading, radius, margin, side, window, cell, tolerance):
    """Free travel of a disc robot along ``heading`` through the scanned columns.

    ``azimuth`` and ``distance`` are one column scan (radians in (-pi, pi],
    metres, NaN for a column without data). A column's nearest obstacle at
    ground distance ``g`` and ``d = azimuth - heading`` lies ``g cos d`` along
    the drive line and ``g |sin d|`` beside it. The robot is a disc of
    ``radius`` inflated by ``side`` (the gap kept beside it); a point is in
    its corridor when that lateral offset is below the inflated radius plus
    ``g * tolerance`` (the angular gap between neighbouring columns, so an
    obstacle between two columns still counts). The robot's centre may
    travel ``g cos d`` minus the inflated disc's extent toward the point,
    ``sqrt(r^2 - lateral^2)``, minus what ``margin`` adds to ``side``: the
    disc's edge stops ``margin`` short of a point dead ahead and passes
    others at least ``side`` away.

    The corridor beyond the near ring around the robot spans the azimuths
    ``heading +- window``; those must be covered by
    columns, each ``cell`` radians of that span holding one, and none of
    them may lack data. Returns ``(free_m, limiting_index, status)``:
    status 0 with the index of the limiting column (-1: no column limits,
    ``free_m`` is +inf), 1 the span is not covered (``limiting_index`` -1),
    2 a column in the span has no data (its index). Only columns with
    ``covers`` set count toward coverage and can be blind; the others (points
    remembered from earlier views) only limit.
    """
    # whole cells of at least ``cell`` radians over the span, so that no partial cell at
    # its edge can be too narrow to hold a column
    n_cells = max(1, int(2.0 * window / cell))
    per_cell = n_cells / (2.0 * window)
    seen = np.zeros(n_cells, np.bool_)
    best = np.inf
    best_index = -1
    for i in range(azimuth.shape[0]):
        d = azimuth[i] - heading
        d = d - _TWO_PI * math.ceil((d - math.pi) / _TWO_PI)
        g = distance[i]
        if covers[i] and -window <= d <= window:
            k = min(n_cells - 1, int((d + window) * per_cell))
            seen[k] = True
            if math.isnan(g):
                return 0.0, i, 2
        if math.isnan(g):
            continue
        along = g * math.cos(d)
        if along <= 0.0:
            continue
        lateral = g * abs(math.sin(d))
        inflated = radius + side
        if lateral >= inflated + g * tolerance:
            continue
        extent = math.sqrt(max(0.0, inflated * inflated - lateral * lateral))
        free = along - extent - max(0.0, margin - side)
        if free < best:
            best = free
            best_index = i
    for k in range(n_cells):
        if not seen[k]:
            return 0.0, -1, 1
    return max(0.0, best), best_index, 0
