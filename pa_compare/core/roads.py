"""Roads: polylines with a Frenet frame, lanes with boundaries, and a network of lanes.

A lane is described the way CommonRoad describes a lanelet: a left and a right boundary polyline
with matching vertices (the centre line is their midpoint), plus the ids of the lanes it connects
to. A vehicle's reference path is the centre line of its route (a chain of connected lanes),
resampled at a fixed spacing, so a windowed nearest-segment search is enough to project the MPPI
samples onto it (``pa_compare.compiled.projection.project_window``, compiled for the MPPI kernels;
``Polyline.project`` is the exact global version in numpy, the same arithmetic in the same order, so
both give identical numbers: ``tests/compiled/test_projection.py``).

Frenet coordinates: ``s`` is the arc length of the closest point on the path (m) and ``d`` the signed
lateral offset (m), positive to the left of the direction of travel. Beyond either end the path is
continued along its end segments, so ``s`` may be negative or exceed the length.

Errors about road geometry are ``RoadError`` (a ``ValueError``) and name the element they concern;
files add their own name in front (``pa_compare.families.road.commonroad``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pa_compare.core.validation import check_positive

MIN_SEGMENT_M = 1e-6  # consecutive vertices closer than this are merged


class RoadError(ValueError):
    """Road geometry that cannot be used: the message names the element (lane, vehicle, vertex)."""


@dataclass(frozen=True)
class Polyline:
    """A planar polyline with cumulative arc length.

    Attributes:
        vertices: ``(P, 2)`` points (m), P >= 2; repeated consecutive points are dropped.
    """

    vertices: np.ndarray
    arc_lengths: np.ndarray = field(init=False, repr=False)  # (P,) s of every vertex (m)

    def __post_init__(self) -> None:
        vertices = np.asarray(self.vertices, dtype=float)
        if not np.all(np.isfinite(vertices)):
            raise RoadError("vertices: contains NaN or infinite values")
        if vertices.ndim != 2 or vertices.shape[1] != 2:
            raise RoadError(f"vertices: expected shape (P, 2), got {vertices.shape}")
        keep = np.ones(len(vertices), dtype=bool)
        keep[1:] = np.linalg.norm(np.diff(vertices, axis=0), axis=1) > MIN_SEGMENT_M
        vertices = np.ascontiguousarray(vertices[keep])
        if len(vertices) < 2:
            raise RoadError("vertices: a polyline needs at least two distinct points")
        arc = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(vertices, axis=0), axis=1))))
        for name, value in (("vertices", vertices), ("arc_lengths", arc)):
            value.flags.writeable = False
            object.__setattr__(self, name, value)

    @property
    def length_m(self) -> float:
        return float(self.arc_lengths[-1])

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact Frenet coordinates of ``(..., 2)`` points: ``(s, d)``, each of shape ``(...)``."""
        points = np.asarray(points, dtype=float)
        flat = points.reshape(-1, 2)
        x, y = flat[:, :1], flat[:, 1:]  # (N, 1): broadcast against the (S,) segments
        ax, ay = self.vertices[:-1, 0], self.vertices[:-1, 1]
        ex, ey = self.vertices[1:, 0] - ax, self.vertices[1:, 1] - ay
        length = self.arc_lengths[1:] - self.arc_lengths[:-1]
        t = ((x - ax) * ex + (y - ay) * ey) / (length * length)
        # Clamped to the segment except before the first and past the last: the path continues straight.
        interior = np.arange(len(length))
        t = np.where((t < 0.0) & (interior > 0), 0.0, t)
        t = np.where((t > 1.0) & (interior < len(length) - 1), 1.0, t)
        px, py = x - ax - t * ex, y - ay - t * ey
        gap = px * px + py * py
        best = np.argmin(gap, axis=1)  # the first segment on ties
        rows = np.arange(len(flat))
        s = self.arc_lengths[best] + t[rows, best] * length[best]
        side = ex[best] * (y[:, 0] - ay[best]) - ey[best] * (x[:, 0] - ax[best])  # > 0: left of the segment
        distance = np.sqrt(gap[rows, best])
        d = np.where(side >= 0.0, distance, -distance)
        return s.reshape(points.shape[:-1]), d.reshape(points.shape[:-1])

    def distance(self, points: np.ndarray) -> np.ndarray:
        """``(...)`` distance (m) from ``(..., 2)`` points to the polyline itself (ends not continued)."""
        points = np.asarray(points, dtype=float)
        start, segment = self.vertices[:-1], np.diff(self.vertices, axis=0)
        rel = points[..., None, :] - start  # (..., S, 2)
        t = np.clip(np.sum(rel * segment, axis=-1) / np.sum(segment**2, axis=-1), 0.0, 1.0)
        gap = rel - t[..., None] * segment
        return np.sqrt(np.min(np.sum(gap**2, axis=-1), axis=-1))

    def pose_at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position ``(..., 2)`` and heading ``(...)`` (rad) at arc lengths ``s`` (continued past the ends)."""
        s = np.asarray(s, dtype=float)
        segment = np.clip(np.searchsorted(self.arc_lengths, s, side="right") - 1, 0, len(self.vertices) - 2)
        start = self.vertices[segment]
        direction = self.vertices[segment + 1] - start
        length = self.arc_lengths[segment + 1] - self.arc_lengths[segment]
        fraction = (s - self.arc_lengths[segment]) / length
        return start + fraction[..., None] * direction, np.arctan2(direction[..., 1], direction[..., 0])

    def resampled(self, spacing_m: float) -> Polyline:
        """The same curve through vertices every ``spacing_m`` of arc length (and the end point)."""
        check_positive("spacing_m", spacing_m)
        count = max(int(math.ceil(self.length_m / spacing_m)), 1)
        positions, _ = self.pose_at(np.linspace(0.0, self.length_m, count + 1))
        return Polyline(positions)

    def extended(self, length_m: float) -> Polyline:
        """The polyline continued straight past its end by ``length_m`` (m)."""
        check_positive("length_m", length_m)
        direction = self.vertices[-1] - self.vertices[-2]
        end = self.vertices[-1] + direction / np.linalg.norm(direction) * length_m
        return Polyline(np.vstack((self.vertices, end)))


@dataclass(frozen=True)
class Lane:
    """One lane (a CommonRoad lanelet): boundaries with matching vertices, and its connections.

    Attributes:
        lane_id: a positive integer, unique in its network.
        left, right: ``(P, 2)`` boundary vertices (m), left and right in the direction of travel.
        successors, predecessors: ids of the lanes this one continues into / comes from.
    """

    lane_id: int
    left: np.ndarray
    right: np.ndarray
    successors: tuple[int, ...] = ()
    predecessors: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.lane_id, (int, np.integer)) or self.lane_id <= 0:
            raise RoadError(f"lane_id: must be a positive integer, got {self.lane_id!r}")
        element = f"lane {self.lane_id}"
        left = np.asarray(self.left, dtype=float)
        right = np.asarray(self.right, dtype=float)
        if left.ndim != 2 or left.shape[1] != 2 or left.shape != right.shape or len(left) < 2:
            raise RoadError(
                f"{element}: left and right boundaries need the same number (>= 2) of (x, y) vertices, "
                f"got {left.shape} and {right.shape}"
            )
        if not (np.all(np.isfinite(left)) and np.all(np.isfinite(right))):
            raise RoadError(f"{element}: boundary vertices contain NaN or infinite values")
        for name, value in (("left", left), ("right", right)):
            value = np.ascontiguousarray(value)
            value.flags.writeable = False
            object.__setattr__(self, name, value)
        object.__setattr__(self, "successors", tuple(int(i) for i in self.successors))
        object.__setattr__(self, "predecessors", tuple(int(i) for i in self.predecessors))
        try:  # a lane must have a centre line to drive along (and to draw)
            _ = self.centre
        except RoadError as error:
            raise RoadError(f"{element}: its centre line is degenerate ({error})") from error

    @property
    def centre(self) -> Polyline:
        return Polyline(0.5 * (self.left + self.right))

    @property
    def polygon(self) -> np.ndarray:
        """``(2P, 2)`` the lane's outline: the left boundary, then the right one reversed."""
        return np.vstack((self.left, self.right[::-1]))

    def contains(self, points: np.ndarray, margin_m: float = 1e-6) -> np.ndarray:
        """``(...)`` whether ``(..., 2)`` points lie inside the lane (or within ``margin_m`` of its outline)."""
        points = np.asarray(points, dtype=float)
        flat = points.reshape(-1, 2)
        ring = self.polygon
        start, end = ring, np.roll(ring, -1, axis=0)  # the closed outline's edges
        x, y = flat[:, :1], flat[:, 1:]
        # Even-odd rule: count the edges that a ray from each point towards +x crosses.
        straddles = (start[:, 1] > y) != (end[:, 1] > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            crossing_x = start[:, 0] + (y - start[:, 1]) * (end[:, 0] - start[:, 0]) / (end[:, 1] - start[:, 1])
        inside = np.count_nonzero(straddles & (x < crossing_x), axis=1) % 2 == 1
        near = Polyline(np.vstack((ring, ring[:1]))).distance(flat) <= margin_m
        return (inside | near).reshape(points.shape[:-1])


@dataclass(frozen=True)
class RoadNetwork:
    """A set of lanes; successor and predecessor ids must name lanes of the network."""

    lanes: tuple[Lane, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "lanes", tuple(self.lanes))
        if not self.lanes:
            raise RoadError("lanes: a road network needs at least one lane")
        ids = [lane.lane_id for lane in self.lanes]
        duplicated = sorted({i for i in ids if ids.count(i) > 1})
        if duplicated:
            raise RoadError(f"lanes: duplicate lane id(s) {duplicated}")
        for lane in self.lanes:
            for kind, linked in (("successor", lane.successors), ("predecessor", lane.predecessors)):
                missing = sorted(set(linked) - set(ids))
                if missing:
                    raise RoadError(
                        f"lane {lane.lane_id}: {kind} id(s) {missing} are not lanes of the network; "
                        f"lanes: {sorted(ids)}"
                    )

    @property
    def lane_ids(self) -> tuple[int, ...]:
        return tuple(lane.lane_id for lane in self.lanes)

    def lane(self, lane_id: int) -> Lane:
        for lane in self.lanes:
            if lane.lane_id == lane_id:
                return lane
        raise RoadError(f"lane {lane_id}: no such lane; lanes: {sorted(self.lane_ids)}")

    def contains(self, points: np.ndarray, margin_m: float = 1e-6) -> np.ndarray:
        """``(...)`` whether ``(..., 2)`` points lie on any lane."""
        points = np.asarray(points, dtype=float)
        inside = np.zeros(points.shape[:-1], dtype=bool)
        for lane in self.lanes:
            inside |= lane.contains(points, margin_m)
        return inside

    def check_route(self, route: tuple[int, ...], element: str) -> None:
        """Raise unless ``route`` is a chain of existing lanes, each a successor of the one before."""
        if not route:
            raise RoadError(f"{element}: the route is empty")
        for lane_id in route:
            if lane_id not in self.lane_ids:
                raise RoadError(
                    f"{element}: route lane {lane_id} is not a lane of the network; lanes: {sorted(self.lane_ids)}"
                )
        for before, after in zip(route[:-1], route[1:]):
            if after not in self.lane(before).successors:
                raise RoadError(
                    f"{element}: route lane {after} does not follow lane {before} "
                    f"(successors of {before}: {list(self.lane(before).successors)})"
                )

    def route_centre(self, route: tuple[int, ...]) -> Polyline:
        """The centre line through the lanes of ``route``, in order (shared end points merged)."""
        return Polyline(np.vstack([self.lane(lane_id).centre.vertices for lane_id in route]))

    def route_half_widths(
        self, route: tuple[int, ...], points: np.ndarray, element: str
    ) -> tuple[np.ndarray, np.ndarray]:
        """Room to the left and right of ``(P, 2)`` route points: distances (m) to the boundaries of
        the route lane that holds each point. Raises naming the first point that is on no route lane."""
        points = np.asarray(points, dtype=float)
        left, right = np.full(len(points), np.nan), np.full(len(points), np.nan)
        for lane_id in route:
            lane = self.lane(lane_id)
            todo = np.isnan(left)
            inside = np.zeros(len(points), dtype=bool)
            inside[todo] = lane.contains(points[todo], margin_m=1e-3)
            left[inside] = Polyline(lane.left).distance(points[inside])
            right[inside] = Polyline(lane.right).distance(points[inside])
        off = np.flatnonzero(np.isnan(left))
        if off.size:
            x, y = points[off[0]]
            raise RoadError(
                f"{element}: the reference path leaves the road at ({x:.2f}, {y:.2f}) m "
                f"(not on route lanes {list(route)})"
            )
        return left, right
