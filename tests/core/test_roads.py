"""Polylines, Frenet projection and lanes against oracles.

Oracles: a brute-force nearest point over a dense sampling of the polyline (its end segments
continued, as ``project`` promises); the side of a circle a point lies on; ``pose_at`` and
``project`` as inverses of each other; the global projection as the reference for the planner's
windowed one along bicycle rollouts; the original curve for ``resampled``.
"""

import math

import numpy as np
import pytest

from pa_compare.compiled.projection import project_window
from pa_compare.compiled.rollouts import bicycle_rollout
from pa_compare.core.roads import Lane, Polyline, RoadError, RoadNetwork
from pa_compare.costs.road import ReferencePath
from pa_compare.families.road.scenario import LANE_WIDTH_M, make_road_scenario
from planners.mppi.road_kernel import follow_on_path, locate_on_path, search_window

DENSE_STEP_M = 2e-3
EXTENSION_M = 80.0


def random_polyline(rng: np.random.Generator) -> Polyline:
    """A random walk: 3-10 segments of 0.3-6 m, turning up to 100 degrees at each vertex."""
    count = int(rng.integers(3, 11))
    headings = rng.uniform(-math.pi, math.pi) + np.cumsum(rng.uniform(-1.75, 1.75, count))
    lengths = rng.uniform(0.3, 6.0, count)
    steps = lengths[:, None] * np.stack((np.cos(headings), np.sin(headings)), axis=1)
    return Polyline(np.vstack(([0.0, 0.0], np.cumsum(steps, axis=0))) + rng.normal(0.0, 5.0, 2))


def dense_samples(path: Polyline) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``DENSE_STEP_M`` along the path and its straight continuations past both ends,
    with their arc lengths (negative before the start). Knows nothing of ``project``."""
    vertices = path.vertices
    first = vertices[0] - EXTENSION_M * (vertices[1] - vertices[0]) / np.linalg.norm(vertices[1] - vertices[0])
    last = vertices[-1] + EXTENSION_M * (vertices[-1] - vertices[-2]) / np.linalg.norm(vertices[-1] - vertices[-2])
    chain = np.vstack((first, vertices, last))
    arc = np.concatenate(([-EXTENSION_M], path.arc_lengths, [path.length_m + EXTENSION_M]))
    points, lengths = [], []
    for a, b, s_a, s_b in zip(chain[:-1], chain[1:], arc[:-1], arc[1:]):
        t = np.arange(0.0, 1.0, DENSE_STEP_M / (s_b - s_a))
        points.append(a + t[:, None] * (b - a))
        lengths.append(s_a + t * (s_b - s_a))
    points.append(chain[-1:])
    lengths.append(arc[-1:])
    return np.vstack(points), np.concatenate(lengths)


def test_project_matches_a_dense_sampling_oracle_on_random_polylines():
    rng = np.random.default_rng(0)
    widths = []
    for _ in range(25):
        path = random_polyline(rng)
        samples, sample_s = dense_samples(path)
        low, high = path.vertices.min(axis=0) - 5.0, path.vertices.max(axis=0) + 5.0
        points = rng.uniform(low, high, size=(40, 2))
        s, d = path.project(points)
        # All 40 points against all samples at once, (40, samples): the same distances as point by point.
        dx, dy = samples[None, :, 0] - points[:, None, 0], samples[None, :, 1] - points[:, None, 1]
        distances = np.sqrt(dx * dx + dy * dy)
        nearest = distances.min(axis=1)
        # The true distance D* lies in [nearest - step/2, nearest], and the true closest point lies
        # within step/2 (in arc length) of a sample no farther than D* + step/2 <= nearest + step/2.
        assert np.all(nearest - DENSE_STEP_M / 2 - 1e-9 <= np.abs(d)), (points, d, nearest)
        assert np.all(np.abs(d) <= nearest + 1e-9), (points, d, nearest)
        near = distances <= nearest[:, None] + DENSE_STEP_M / 2
        lowest = np.where(near, sample_s, np.inf).min(axis=1)
        highest = np.where(near, sample_s, -np.inf).max(axis=1)
        assert np.all(lowest - DENSE_STEP_M <= s) and np.all(s <= highest + DENSE_STEP_M), (points, s, lowest, highest)
        # (s, d) names a point of the path at distance |d| from the point.
        position, _ = path.pose_at(s)
        np.testing.assert_allclose(np.linalg.norm(points - position, axis=1), np.abs(d), rtol=0.0, atol=1e-9)
        widths.extend(highest - lowest)
    # The s check above is sharp: the near-optimal samples span a few centimetres to a few decimetres
    # (points far from the path see a flat distance around its closest point).
    assert np.median(widths) < 0.15 and np.max(widths) < 0.5


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_lateral_offset_is_positive_to_the_left_on_circles(direction):
    # An arc of 330 degrees, counter-clockwise (direction 1) or clockwise (-1): the inside is on the left
    # of a counter-clockwise drive and on the right of a clockwise one.
    radius, centre = 12.0, np.array([3.0, -4.0])
    angles = direction * np.linspace(0.0, math.radians(330.0), 400)
    path = Polyline(centre + radius * np.stack((np.cos(angles), np.sin(angles)), axis=1))
    step = abs(angles[1] - angles[0])
    sagitta = radius * (1.0 - math.cos(step / 2.0))
    rng = np.random.default_rng(1)
    polar = direction * rng.uniform(math.radians(5.0), math.radians(325.0), 600)
    r = rng.uniform(0.5, 2.0 * radius, 600)
    points = centre + r[:, None] * np.stack((np.cos(polar), np.sin(polar)), axis=1)
    # Keep points clearly nearer the arc than its straight continuations past either end.
    to_arc = np.abs(r - radius)
    keep = (to_arc > 2 * sagitta) & (
        np.minimum(
            ray_distance(points, path.vertices[0], path.vertices[0] - path.vertices[1]),
            ray_distance(points, path.vertices[-1], path.vertices[-1] - path.vertices[-2]),
        )
        > to_arc + 0.1
    )
    assert keep.sum() > 300
    s, d = path.project(points[keep])
    np.testing.assert_array_equal(np.sign(d), direction * np.sign(radius - r[keep]))
    np.testing.assert_allclose(np.abs(d), to_arc[keep], atol=sagitta + 1e-12)
    np.testing.assert_allclose(s, radius * np.abs(polar[keep]), atol=radius * step)


def ray_distance(points: np.ndarray, origin: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """``(N,)`` distance from points to the ray ``origin + t direction``, ``t >= 0``."""
    unit = direction / np.linalg.norm(direction)
    t = np.maximum((points - origin) @ unit, 0.0)
    return np.linalg.norm(points - origin - t[:, None] * unit, axis=1)


def vertex_turns(path: Polyline) -> np.ndarray:
    """``(P,)`` the turn angle at each vertex (0 at the ends)."""
    edges = np.diff(path.vertices, axis=0)
    headings = np.unwrap(np.arctan2(edges[:, 1], edges[:, 0]))
    return np.concatenate(([0.0], np.abs(np.diff(headings)), [0.0]))


def builtin_references() -> list[ReferencePath]:
    return [reference for name in ("t-junction", "lane-merge") for reference in make_road_scenario(name).references]


def test_pose_at_and_project_are_inverse_on_the_reference_paths():
    rng = np.random.default_rng(2)
    for reference in builtin_references():
        path = reference.path
        s = rng.uniform(-10.0, path.length_m + 10.0, 2000)
        d = rng.uniform(-LANE_WIDTH_M / 2, LANE_WIDTH_M / 2, 2000)
        position, heading = path.pose_at(s)
        back_s, back_d = path.project(position)  # on the path itself
        np.testing.assert_allclose(back_s, s, atol=1e-9)
        np.testing.assert_allclose(back_d, 0.0, atol=1e-9)
        # Off the path, along the normal: exact except within |d| tan(turn) of a vertex on the inside of
        # the turn, where the neighbouring segment is closer (a polyline's normals fan out at vertices).
        vertex = np.clip(np.searchsorted(path.arc_lengths, s), 1, len(path.arc_lengths) - 1)
        gap = np.minimum(np.abs(s - path.arc_lengths[vertex - 1]), np.abs(s - path.arc_lengths[vertex]))
        turns = np.maximum(vertex_turns(path)[vertex - 1], vertex_turns(path)[vertex])
        clear = gap > np.abs(d) * np.tan(turns) + 1e-9
        assert clear.mean() > 0.9
        normal = np.stack((-np.sin(heading), np.cos(heading)), axis=-1)
        back_s, back_d = path.project(position + d[:, None] * normal)
        np.testing.assert_allclose(back_s[clear], s[clear], atol=1e-9)
        np.testing.assert_allclose(back_d[clear], d[clear], atol=1e-9)


def test_resampled_keeps_the_curve():
    rng = np.random.default_rng(3)
    for _ in range(20):
        path = random_polyline(rng)
        spacing = rng.uniform(0.2, 2.0)
        resampled = path.resampled(spacing)
        np.testing.assert_array_equal(resampled.vertices[[0, -1]], path.vertices[[0, -1]])
        assert np.all(path.distance(resampled.vertices) < 1e-9)  # its vertices lie on the original
        assert np.all(np.diff(resampled.arc_lengths) <= spacing + 1e-9)
        # Every original vertex lies within spacing / 2 (in arc length, so in distance) of a resampled
        # vertex. A corner of turn theta between two segments longer than the spacing is cut by one
        # chord, at most (spacing / 2) sin(theta / 2) from the vertex.
        gaps = resampled.distance(path.vertices)
        assert np.all(gaps <= spacing / 2 + 1e-9)
        segments = np.diff(path.arc_lengths)
        long_sides = np.concatenate(([False], (segments[:-1] > spacing) & (segments[1:] > spacing), [False]))
        bound = spacing / 2 * np.sin(vertex_turns(path) / 2) + 1e-9
        assert np.all(gaps[long_sides] <= bound[long_sides])
        assert path.length_m - spacing <= resampled.length_m <= path.length_m + 1e-9
    # A fine polygon of a circle, resampled at 0.5 m, stays within the sagitta of its chords.
    radius = 10.0
    angles = np.linspace(0.0, math.pi, 2001)
    circle = Polyline(radius * np.stack((np.cos(angles), np.sin(angles)), axis=1))
    resampled = circle.resampled(0.5)
    chord_points = 0.5 * (resampled.vertices[1:] + resampled.vertices[:-1])
    assert (
        np.max(np.abs(np.linalg.norm(chord_points, axis=1) - radius))
        <= radius * (1 - math.cos(0.5 / radius / 2)) + 1e-4
    )


def test_windowed_projection_equals_the_global_one_along_rollouts_on_the_road():
    # As the road MPPI kernel does: a global search at the start, then a window around the previous
    # segment. Rollouts from random poses, speeds up to the maximum, the planner's noise on the controls;
    # kept while they stay within a lane width of the path (the neighbouring lanes, the junction).
    # 100 rollouts per start (200 until issue 14: the global oracle's cost is most of the test's).
    rng = np.random.default_rng(4)
    checked = fast = 0
    for name in ("t-junction", "lane-merge"):
        scenario = make_road_scenario(name)
        vehicle = scenario.vehicle
        for reference in scenario.references:
            vertices, arc = reference.path.vertices, reference.path.arc_lengths
            window = search_window(vehicle.max_speed_mps, scenario.dt_s, reference.spacing_m)
            for _ in range(12):
                start_s = rng.uniform(0.0, reference.path.length_m - 40.0)
                position, heading = reference.path.pose_at(np.array(start_s))
                state = np.array(
                    [*position, float(heading) + rng.normal(0.0, 0.05), rng.uniform(0.0, 15.0), rng.uniform(-0.2, 0.2)]
                )
                controls = np.clip(
                    rng.normal([3.0, 0.0], [4.0, math.sqrt(0.1)], size=(100, 20, 2)),
                    vehicle.control_bounds.low,
                    vehicle.control_bounds.high,
                )
                states = bicycle_rollout(state, controls, scenario.dt_s, vehicle)
                global_s, global_d = reference.path.project(states[..., :2])
                on_road = np.all(np.abs(global_d) < LANE_WIDTH_M, axis=1)
                segment0, s0 = locate_on_path(vertices, arc, state[0], state[1])
                assert s0 == pytest.approx(global_s[0, 0], abs=1e-12)
                for m in np.flatnonzero(on_road):
                    segment, windowed = segment0, np.empty((states.shape[1] - 1, 2))
                    for k in range(1, states.shape[1]):
                        s, d, segment = follow_on_path(states[m, k, 0], states[m, k, 1], vertices, arc, segment, window)
                        windowed[k - 1] = s, d
                    # |windowed - global| <= 1e-9 at every step (one array comparison, not one approx per step).
                    np.testing.assert_allclose(
                        windowed, np.stack((global_s[m, 1:], global_d[m, 1:]), axis=1), rtol=0.0, atol=1e-9,
                        err_msg=f"{name}, rollout {m}",
                    )  # fmt: skip
                    checked += 1
                    fast += np.max(states[m, :, 3]) > 14.0
    assert checked > 1000 and fast > 150


def test_extended_continues_straight_and_lanes_give_their_centre():
    path = Polyline(np.array([[0.0, 0.0], [3.0, 4.0]])).extended(5.0)
    np.testing.assert_allclose(path.vertices[-1], [6.0, 8.0])
    lane = Lane(1, np.array([[0.0, 1.0], [10.0, 1.0]]), np.array([[0.0, -1.0], [10.0, -1.0]]))
    np.testing.assert_allclose(lane.centre.vertices, [[0.0, 0.0], [10.0, 0.0]])
    assert lane.contains(np.array([[5.0, 0.9], [5.0, -0.9], [5.0, 1.1], [-0.1, 0.0]])).tolist() == [
        True,
        True,
        False,
        False,
    ]


STRAIGHT = (np.array([[0.0, 1.0], [10.0, 1.0]]), np.array([[0.0, -1.0], [10.0, -1.0]]))  # left, right


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: Polyline(np.array([[1.0, 1.0], [1.0, 1.0]])), "at least two distinct points"),
        (lambda: Polyline(np.zeros((3, 3))), r"vertices: expected shape \(P, 2\)"),
        (lambda: Lane(0, np.zeros((2, 2)), np.ones((2, 2))), "lane_id"),
        (lambda: Lane(3, np.zeros((2, 2)), np.ones((3, 2))), "lane 3: left and right boundaries"),
        (lambda: RoadNetwork((Lane(1, *STRAIGHT, successors=(9,)),)), r"lane 1: successor id\(s\) \[9\]"),
        (lambda: RoadNetwork((Lane(1, *STRAIGHT), Lane(1, *STRAIGHT))), "duplicate lane id"),
        (lambda: Lane(4, np.zeros((2, 2)), np.ones((2, 2))), "lane 4: its centre line is degenerate"),
    ],
)
def test_bad_geometry_raises_naming_the_element(build, message):
    with pytest.raises(RoadError, match=message):
        build()


def test_non_finite_vertices_are_rejected():
    with pytest.raises(ValueError, match="vertices: contains NaN"):
        Polyline(np.array([[0.0, 0.0], [np.nan, 1.0]]))


def test_routes_that_break_or_leave_the_road_are_rejected_naming_the_vehicle():
    network = make_road_scenario("t-junction").network
    with pytest.raises(RoadError, match="car 'x': route lane 3 does not follow lane 1"):
        ReferencePath.from_route(network, (1, 3), "car 'x'")
    with pytest.raises(RoadError, match="car 'x': route lane 42 is not a lane"):
        ReferencePath.from_route(network, (1, 42), "car 'x'")
    # A successor that does not touch its predecessor: the centre line crosses the gap off the road.
    near = Lane(1, np.array([[0.0, 1.0], [10.0, 1.0]]), np.array([[0.0, -1.0], [10.0, -1.0]]), successors=(2,))
    far = Lane(2, np.array([[20.0, 1.0], [30.0, 1.0]]), np.array([[20.0, -1.0], [30.0, -1.0]]), predecessors=(1,))
    with pytest.raises(RoadError, match=r"car 'y': the reference path leaves the road at \(10\.50, 0\.00\) m"):
        ReferencePath.from_route(RoadNetwork((near, far)), (1, 2), "car 'y'")


def test_the_window_moves_on_inside_a_tight_bend():
    # Inside a bend of radius 5 m at d = 3 m the closest point moves 1 / (1 - 3/5) = 2.5 times as fast as the
    # vehicle: at 12 m/s, 6 segments of 0.5 m per 0.1 s step, more than the window of 5.
    radius, spacing = 5.0, 0.5
    angles = np.linspace(-math.pi / 2, math.pi, 400)
    path = Polyline(radius * np.stack((np.cos(angles), np.sin(angles)), axis=1)).resampled(spacing)
    window = search_window(15.0, 0.1, spacing)
    inner = radius - 3.0
    polar = np.arange(-math.pi / 2, math.pi, 0.6)  # 1.2 m per step on the inner circle, 3 m on the path
    points = inner * np.stack((np.cos(polar), np.sin(polar)), axis=1)
    expected_s, expected_d = path.project(points)
    segment, _ = locate_on_path(path.vertices, path.arc_lengths, *points[0])
    plain_segment, plain_missed = segment, False
    for point, s_ref, d_ref in zip(points[1:], expected_s[1:], expected_d[1:]):
        s, d, segment = follow_on_path(point[0], point[1], path.vertices, path.arc_lengths, segment, window)
        assert (s, d) == pytest.approx((s_ref, d_ref), abs=1e-9)
        plain_s, _, plain_segment = project_window(
            point[0], point[1], path.vertices, path.arc_lengths, plain_segment - 1, plain_segment + window
        )
        plain_missed |= abs(plain_s - s_ref) > 1e-6
    assert plain_missed  # the fixed window alone falls behind here
