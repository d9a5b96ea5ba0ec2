"""Frenet projection onto a polyline, compiled: the road MPPI kernel's windowed search.

``project_window`` projects one point onto a window of segments (the kernel moves the window along
the path as a sample advances); ``project_points`` is the global version over every segment, the
compiled twin of ``pa_compare.core.roads.Polyline.project`` (same arithmetic, same tie-breaking);
``project`` wraps it for ``(..., 2)`` points, the shape ``Polyline.project`` takes.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def project_points(points, vertices, arc_lengths, s_out, d_out):
    for i in range(points.shape[0]):
        s, d, _ = project_window(points[i, 0], points[i, 1], vertices, arc_lengths, 0, vertices.shape[0] - 1)
        s_out[i], d_out[i] = s, d


@numba.njit(cache=True, inline="always")
def project_window(x, y, vertices, arc_lengths, first_segment, last_segment):
    """Frenet ``(s, d, segment)`` of point ``(x, y)`` over segments ``first..last`` (inclusive, clamped).

    The closest point over those segments wins (the first on ties); on the path's first and last
    segment the projection is not clamped to the segment, so the path is continued straight.
    """
    num_segments = vertices.shape[0] - 1
    first = max(first_segment, 0)
    last = min(last_segment, num_segments - 1)
    best_gap, best_s, best_d, best_segment = 1e300, 0.0, 0.0, first
    for j in range(first, last + 1):
        ax, ay = vertices[j, 0], vertices[j, 1]
        ex, ey = vertices[j + 1, 0] - ax, vertices[j + 1, 1] - ay
        length = arc_lengths[j + 1] - arc_lengths[j]
        t = ((x - ax) * ex + (y - ay) * ey) / (length * length)
        if t < 0.0 and j > 0:
            t = 0.0
        if t > 1.0 and j < num_segments - 1:
            t = 1.0
        px, py = x - ax - t * ex, y - ay - t * ey
        gap = px * px + py * py
        if gap < best_gap:
            best_gap = gap
            best_s = arc_lengths[j] + t * length
            side = ex * (y - ay) - ey * (x - ax)  # cross product: > 0 to the left of the segment
            best_d = math.sqrt(gap) if side >= 0.0 else -math.sqrt(gap)
            best_segment = j
    return best_s, best_d, best_segment


#: Interior segments per block of ``project_points_pruned``'s bounding circles.
PRUNING_BLOCK = 16


@numba.njit(cache=True)
def project_points_pruned(points, vertices, arc_lengths, s_out, d_out):
    """``project_points``, to the bit, skipping the segments that provably cannot be the closest.

    The interior segments ``1 .. S - 2`` are grouped in blocks of ``PRUNING_BLOCK``, each inside a
    circle around its vertices (a clamped segment lies between its two vertices, so within the
    circle). Per point, the block with the nearest circle gives a candidate squared gap ``g``; then
    every segment is searched in index order as in ``project_points`` (``project_window``'s
    arithmetic, first index on ties), except the blocks whose circle is farther than
    ``sqrt(g) + margin``: all their gaps exceed ``g`` >= the minimum, so they cannot win it nor tie it.
    The margin (1e-6 m plus 1e-9 of the coordinates' size) covers the rounding of the gaps, whose
    error is of the order of 1e-16 of that size. The first and the last segment (not clamped: the
    path continues straight) are always searched.
    """
    num_segments = vertices.shape[0] - 1
    interior = max(num_segments - 2, 0)
    num_blocks = (interior + PRUNING_BLOCK - 1) // PRUNING_BLOCK
    cx, cy, radius = np.empty(num_blocks), np.empty(num_blocks), np.empty(num_blocks)
    for b in range(num_blocks):
        first = 1 + b * PRUNING_BLOCK
        last = min(first + PRUNING_BLOCK - 1, num_segments - 2)  # segments first..last: vertices first..last+1
        low_x, high_x, low_y, high_y = vertices[first, 0], vertices[first, 0], vertices[first, 1], vertices[first, 1]
        for v in range(first + 1, last + 2):
            low_x, high_x = min(low_x, vertices[v, 0]), max(high_x, vertices[v, 0])
            low_y, high_y = min(low_y, vertices[v, 1]), max(high_y, vertices[v, 1])
        cx[b], cy[b] = 0.5 * (low_x + high_x), 0.5 * (low_y + high_y)
        reach = 0.0
        for v in range(first, last + 2):
            reach = max(reach, _distance(vertices[v, 0] - cx[b], vertices[v, 1] - cy[b]))
        radius[b] = reach
    lower = np.empty(num_blocks)
    for i in range(points.shape[0]):
        x, y = points[i, 0], points[i, 1]
        nearest = -1
        for b in range(num_blocks):
            lower[b] = _distance(x - cx[b], y - cy[b]) - radius[b]
            if nearest < 0 or lower[b] < lower[nearest]:
                nearest = b
        # The candidate: the ends and the nearest block (an upper bound on the minimum gap).
        _, _, _, gap = _closest(x, y, vertices, arc_lengths, 0, 0, 1e300, 0.0, 0.0)
        _, _, _, end_gap = _closest(x, y, vertices, arc_lengths, num_segments - 1, num_segments - 1, 1e300, 0.0, 0.0)
        gap = min(gap, end_gap)
        if nearest >= 0:
            first = 1 + nearest * PRUNING_BLOCK
            _, _, _, block_gap = _closest(
                x, y, vertices, arc_lengths, first, min(first + PRUNING_BLOCK - 1, num_segments - 2), 1e300, 0.0, 0.0
            )
            gap = min(gap, block_gap)
        scale = abs(x) + abs(y)
        for b in range(num_blocks):
            scale = max(scale, abs(cx[b]) + abs(cy[b]) + radius[b])
        reach = math.sqrt(gap) + 1e-6 + 1e-9 * scale
        # The search in index order, as project_window's loop.
        best_gap, best_s, best_d, _ = _closest(x, y, vertices, arc_lengths, 0, 0, 1e300, 0.0, 0.0)
        for b in range(num_blocks):
            if lower[b] <= reach:
                first = 1 + b * PRUNING_BLOCK
                best_gap, best_s, best_d, _ = _closest(
                    x,
                    y,
                    vertices,
                    arc_lengths,
                    first,
                    min(first + PRUNING_BLOCK - 1, num_segments - 2),
                    best_gap,
                    best_s,
                    best_d,
                )
        if num_segments > 1:
            best_gap, best_s, best_d, _ = _closest(
                x, y, vertices, arc_lengths, num_segments - 1, num_segments - 1, best_gap, best_s, best_d
            )
        s_out[i], d_out[i] = best_s, best_d


@numba.njit(cache=True, inline="always")
def _distance(dx, dy):
    """``sqrt(dx^2 + dy^2)``: the pruning's distances (a bound, not a result: its rounding, within a few
    ulp of ``math.hypot``'s, is inside the pruning margin). A library ``hypot`` per block and point was
    most of the time of a plan's 21-point projection; this vectorises."""
    return math.sqrt(dx * dx + dy * dy)


@numba.njit(cache=True, inline="always")
def _closest(x, y, vertices, arc_lengths, first, last, best_gap, best_s, best_d):
    """``project_window``'s loop over segments ``first..last`` continuing from a best ``(gap, s, d)`` so far;
    returns the new ``(gap, s, d, gap of these segments alone)``."""
    num_segments = vertices.shape[0] - 1
    own = 1e300
    for j in range(first, last + 1):
        ax, ay = vertices[j, 0], vertices[j, 1]
        ex, ey = vertices[j + 1, 0] - ax, vertices[j + 1, 1] - ay
        length = arc_lengths[j + 1] - arc_lengths[j]
        t = ((x - ax) * ex + (y - ay) * ey) / (length * length)
        if t < 0.0 and j > 0:
            t = 0.0
        if t > 1.0 and j < num_segments - 1:
            t = 1.0
        px, py = x - ax - t * ex, y - ay - t * ey
        gap = px * px + py * py
        own = min(own, gap)
        if gap < best_gap:
            best_gap = gap
            best_s = arc_lengths[j] + t * length
            side = ex * (y - ay) - ey * (x - ax)  # cross product: > 0 to the left of the segment
            best_d = math.sqrt(gap) if side >= 0.0 else -math.sqrt(gap)
    return best_gap, best_s, best_d, own


def project(points: np.ndarray, vertices: np.ndarray, arc_lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frenet ``(s, d)``, each ``(...)``, of ``(..., 2)`` finite points: ``Polyline.project``'s numbers, compiled.

    The two agree to the bit on finite points (``tests/compiled/test_projection.py``); a point with a
    NaN or infinite coordinate has no closest segment here (every comparison is false), so callers
    keep the numpy projection for those.
    """
    points = np.asarray(points, dtype=float)
    flat = np.ascontiguousarray(points.reshape(-1, 2))
    s, d = np.empty(len(flat)), np.empty(len(flat))
    project_points_pruned(flat, _read_only(vertices), _read_only(arc_lengths), s, d)
    return s.reshape(points.shape[:-1]), d.reshape(points.shape[:-1])


def _read_only(values: np.ndarray) -> np.ndarray:
    """A C-contiguous float64 read-only view: the road kernel's path arrays are read-only, and numba
    specialises on the writeable flag, so every caller of ``project_points_pruned`` (the evaluator's
    ``project``, the kernel's ``road_plan_terms``) hits one compiled version (a writeable path compiled
    a second one, about 3 s of CPU on a fresh clone)."""
    array = np.ascontiguousarray(values, dtype=float).view()
    array.flags.writeable = False
    return array
