"""Frenet projection onto a polyline, compiled: the road MPPI kernel's windowed search.

``project_window`` projects one point onto a window of segments (the kernel moves the window along
the path as a sample advances); ``project_points`` is the global version over every segment, the
compiled twin of ``pa_compare.core.roads.Polyline.project`` (same arithmetic, same tie-breaking).
"""

from __future__ import annotations

import math

import numba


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
