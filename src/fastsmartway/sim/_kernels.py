"""numba kernels of the simulator: ray casting, Dijkstra on the grid, connected components.

Private. Boxes arrive as a float64 ``(n, 6)`` array of ``x0, y0, x1, y1, z0, z1`` with an int64
``(n,)`` array of labels; rooms as ``(r, 4)`` rectangles with an int64 ``(r,)`` floor label.
"""

from __future__ import annotations

import heapq
import math

import numpy as np
from numba import njit

_NO_HIT = -1


@njit(cache=True, nogil=True)
def _column_slabs(boxes, ox, oy, dx, dy, near, far, face):
    """Per box, the ray parameters where the column's vertical plane enters and leaves its
    footprint (``near > far``: missed), and the axis of the face it enters by."""
    for b in range(boxes.shape[0]):
        t0 = -np.inf
        t1 = np.inf
        f = 0
        for axis in range(2):
            d = dx if axis == 0 else dy
            o = ox if axis == 0 else oy
            lo = boxes[b, axis]
            hi = boxes[b, axis + 2]
            if abs(d) < 1e-12:
                if o < lo or o > hi:
                    t0 = np.inf
                    t1 = -np.inf
                continue
            a = (lo - o) / d
            c = (hi - o) / d
            if a > c:
                a, c = c, a
            if a > t0:
                t0 = a
                f = axis
            if c < t1:
                t1 = c
        near[b] = t0
        far[b] = t1
        face[b] = f


@njit(cache=True, nogil=True)
def _room_of(rooms, px, py):
    for r in range(rooms.shape[0]):
        if rooms[r, 0] <= px <= rooms[r, 2] and rooms[r, 1] <= py <= rooms[r, 3]:
            return r
    return -1


@njit(cache=True, nogil=True)
def _crossed(near, far, order):
    """The boxes a column crosses ahead of the camera, into ``order`` sorted by where the
    column enters them (insertion sort: a column crosses few); returns how many."""
    m = 0
    for b in range(near.shape[0]):
        if near[b] <= far[b] and far[b] > 0.0:
            j = m
            while j > 0 and near[order[j - 1]] > near[b]:
                order[j] = order[j - 1]
                j -= 1
            order[j] = b
            m += 1
    return m


@njit(cache=True, nogil=True)
def _column_boxes(boxes, near, far, face, order, m, cam_h, fy, cy, best, hit, hit_shade):
    """Paints the column's boxes into its rows' nearest hit (``best``, ``hit``: the box index
    or -1, ``hit_shade``), front to back. A box is tested only on the rows its height span can
    reach between where the column enters and leaves it, and skipped on a row whose hit is
    already nearer than its entry."""
    height = best.shape[0]
    for j in range(m):
        b = order[j]
        enter = max(near[b], 1e-6)
        leave = far[b]
        low = boxes[b, 4] - cam_h
        high = boxes[b, 5] - cam_h
        # the rays' slopes (up per metre of depth) that meet the box somewhere in the column
        up_low = min(low / enter, low / leave)
        up_high = max(high / enter, high / leave)
        first = max(0, math.floor(cy - up_high * fy))
        last = min(height - 1, math.ceil(cy - up_low * fy))
        for v in range(first, last + 1):
            if enter >= best[v]:
                continue
            up = -(v - cy) / fy
            t0 = near[b]
            t1 = leave
            side = True
            if up == 0.0:
                if low > 0.0 or high < 0.0:
                    continue
            else:
                a = low / up
                c = high / up
                if a > c:
                    a, c = c, a
                if a > t0:
                    t0 = a
                    side = False
                if c < t1:
                    t1 = c
                if t0 > t1:
                    continue
            if t0 <= 0.0:
                t0 = 1e-6
            if t0 < best[v]:
                best[v] = t0
                hit[v] = b
                hit_shade[v] = 1.0 if not side else (0.8 if face[b] == 0 else 0.65)


@njit(cache=True, nogil=True)
def render(
    boxes, box_labels, box_colours, rooms, room_labels, room_colours, width, height, fx, fy, cx,
    cy, ox, oy, cam_h, yaw, ceiling, wall_label, ceiling_colour, wall_colour,
):  # fmt: skip
    """z-depth (float32), label (int16), shade (float32, 0..1) and colour (int16 palette index)
    images of a level camera.

    The camera sits at ``(ox, oy, cam_h)`` looking along world yaw ``yaw`` (radians, CCW).
    Pixel ``(u, v)`` travels, per metre of z-depth, ``forward = 1``, ``left = -(u - cx) / fx``,
    ``up = -(v - cy) / fy``. Every column of a level camera is a vertical plane, so the
    horizontal slab test runs once per column; the boxes the column crosses are painted front to
    back, each on the rows it can reach (``_column_boxes``). A floor takes its room's floor
    colour; a wall (``wall_label``) the wall colour of the room on the camera's side of it
    (``room_colours[r] = floor, wall``).
    """
    depth = np.full((height, width), np.inf, np.float32)
    labels = np.full((height, width), _NO_HIT, np.int16)
    shade = np.zeros((height, width), np.float32)
    colour = np.zeros((height, width), np.int16)
    n = boxes.shape[0]
    cos_y = math.cos(yaw)
    sin_y = math.sin(yaw)
    near = np.empty(n)
    far = np.empty(n)
    face = np.empty(n, np.int64)
    order = np.empty(n, np.int64)
    best = np.empty(height)
    hit = np.empty(height, np.int64)
    hit_shade = np.empty(height)
    for u in range(width):
        left = -(u - cx) / fx
        dx = cos_y - left * sin_y
        dy = sin_y + left * cos_y
        back = 0.06 / math.sqrt(1.0 + left * left)  # 6 cm back toward the camera, in z-depth
        _column_slabs(boxes, ox, oy, dx, dy, near, far, face)
        m = _crossed(near, far, order)
        for v in range(height):  # the floor below the horizon, the ceiling above
            up = -(v - cy) / fy
            best[v] = -cam_h / up if up < 0.0 else (ceiling - cam_h) / up if up > 0.0 else np.inf
            hit[v] = -1
        _column_boxes(boxes, near, far, face, order, m, cam_h, fy, cy, best, hit, hit_shade)
        for v in range(height):
            t = best[v]
            if t == np.inf:
                continue
            b = hit[v]
            if b >= 0:
                label = box_labels[b]
                tint = box_colours[b]
                lit = hit_shade[v]
                if label == wall_label:
                    r = _room_of(rooms, ox + (t - back) * dx, oy + (t - back) * dy)
                    tint = wall_colour if r < 0 else room_colours[r, 1]
            elif v > cy:  # the floor (up < 0)
                r = _room_of(rooms, ox + t * dx, oy + t * dy)
                label = 0 if r < 0 else room_labels[r]
                tint = 0 if r < 0 else room_colours[r, 0]
                lit = 0.85
            else:
                label, tint, lit = 2, ceiling_colour, 0.95
            depth[v, u] = t
            labels[v, u] = label
            shade[v, u] = lit
            colour[v, u] = tint
    return depth, labels, shade, colour


@njit(cache=True, nogil=True)
def _relax(passable, dist, resolution, weight):
    """Dijkstra over 8-connected ``passable`` cells from every cell whose ``dist`` is finite
    (updated in place). A step costs its length times the mean ``weight`` of its two cells;
    a diagonal step between two impassable cells is not taken."""
    rows, cols = passable.shape
    heap = [(0.0, 0, 0)]
    heap.pop()
    for r in range(rows):
        for c in range(cols):
            if dist[r, c] < np.inf:
                heap.append((dist[r, c], r, c))
    heapq.heapify(heap)
    diagonal = resolution * math.sqrt(2.0)
    while heap:
        d, r, c = heapq.heappop(heap)
        if d > dist[r, c]:
            continue
        for dr in range(-1, 2):
            for dc in range(-1, 2):
                if dr == 0 and dc == 0:
                    continue
                nr = r + dr
                nc = c + dc
                if nr < 0 or nr >= rows or nc < 0 or nc >= cols or not passable[nr, nc]:
                    continue
                if dr != 0 and dc != 0 and (not passable[r, nc] or not passable[nr, c]):
                    continue  # no cutting corners between two blocked cells
                step = diagonal if dr != 0 and dc != 0 else resolution
                nd = d + step * 0.5 * (weight[r, c] + weight[nr, nc])
                if nd < dist[nr, nc]:
                    dist[nr, nc] = nd
                    heapq.heappush(heap, (nd, nr, nc))


@njit(cache=True, nogil=True)
def dijkstra(free, start_row, start_col, resolution, weight):
    """Distance from one cell over the 8-connected free cells; inf elsewhere.

    A step costs its length in metres times the mean ``weight`` of its two cells (all ones:
    the geodesic distance; larger near obstacles: a path that keeps its distance).
    """
    dist = np.full(free.shape, np.inf)
    if free[start_row, start_col]:
        dist[start_row, start_col] = 0.0
        _relax(free, dist, resolution, weight)
    return dist


@njit(cache=True, nogil=True)
def components(free):
    """4-connected component index of every free cell (-1 for blocked)."""
    rows, cols = free.shape
    out = np.full((rows, cols), -1, np.int64)
    stack = np.empty(rows * cols, np.int64)
    label = 0
    for r0 in range(rows):
        for c0 in range(cols):
            if not free[r0, c0] or out[r0, c0] >= 0:
                continue
            top = 0
            stack[0] = r0 * cols + c0
            out[r0, c0] = label
            while top >= 0:
                cell = stack[top]
                top -= 1
                r = cell // cols
                c = cell % cols
                for k in range(4):
                    nr = r + (1 if k == 0 else -1 if k == 1 else 0)
                    nc = c + (1 if k == 2 else -1 if k == 3 else 0)
                    if 0 <= nr < rows and 0 <= nc < cols and free[nr, nc] and out[nr, nc] < 0:
                        out[nr, nc] = label
                        top += 1
                        stack[top] = nr * cols + nc
            label += 1
    return out


@njit(cache=True, nogil=True)
def clearance(free, resolution):
    """Approximate distance (metres) from every cell to the nearest blocked cell (8-connected)."""
    dist = np.where(free, np.inf, 0.0)
    _relax(np.ones(free.shape, np.bool_), dist, resolution, np.ones(free.shape))
    return dist
