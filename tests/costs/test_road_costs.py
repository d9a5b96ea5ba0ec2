"""The road cost terms (numpy evaluator) against closed forms on hand-made cases.

Oracles: progress telescopes to ``s_H - s_0``; the lateral, speed, boundary and effort sums by hand
on a straight lane; the collision overlap is 1 for coincident certain circles and equals the
Gaussian expectation ``E[exp(-|p - c|^2 / (2 l^2))]`` (``l`` the contact length) computed by
Gauss-Hermite quadrature (and Monte Carlo); the predictability term is the closed-form Gaussian KL written out here; the footprint circles
cover the box (dense sampling).
"""

import math

import numpy as np
import pytest
from scipy.special import roots_hermitenorm

from pa_compare.core.kl import gaussian_kl_quadratic_form
from pa_compare.core.roads import Lane, Polyline, RoadNetwork
from pa_compare.core.types import Prediction
from pa_compare.costs.road import (
    ROAD_COST_TERMS,
    CollisionTables,
    Footprint,
    PredictedVehicles,
    ReferencePath,
    RoadCostConfig,
    RoadCostTables,
    RoadPlanningProblem,
    collision_overlaps,
    frenet,
    predictability_step_weights,
    road_cost_terms,
)

HALF_LANE_M = 1.75
FOOTPRINT = Footprint(4.5, 1.8)


def straight_reference() -> ReferencePath:
    """One lane along the x axis, x in [-50, 50] m, 3.5 m wide."""
    x = np.array([-50.0, 50.0])
    lane = Lane(1, np.stack((x, [HALF_LANE_M] * 2), axis=1), np.stack((x, [-HALF_LANE_M] * 2), axis=1))
    return ReferencePath.from_route(RoadNetwork((lane,)), (1,), "ego")


def problem_with(states, ego_prediction=None, others=None) -> RoadPlanningProblem:
    horizon = len(states) - 1
    return RoadPlanningProblem(
        states[0],
        straight_reference(),
        ego_prediction,
        others if others is not None else PredictedVehicles.none(horizon),
        FOOTPRINT,
    )


def states_along_x(x, y, speed, yaw=0.0) -> np.ndarray:
    """``(H + 1, 5)`` states at the given positions and speeds (not a rollout: the terms do not care)."""
    x = np.asarray(x, float)
    return np.stack(
        (
            x,
            np.broadcast_to(y, x.shape),
            np.broadcast_to(yaw, x.shape),
            np.broadcast_to(speed, x.shape),
            np.zeros_like(x),
        ),
        axis=1,
    )


def only(**weights) -> RoadCostConfig:
    """A cost with every weight zero except the ones named."""
    zero = dict(progress_weight=0.0, lateral_weight=0.0, speed_weight=0.0, boundary_weight=0.0, collision_weight=0.0)
    return RoadCostConfig(**{**zero, **weights})


def test_reference_path_room_on_a_straight_lane():
    reference = straight_reference()
    np.testing.assert_allclose(reference.room_left_m, HALF_LANE_M, atol=1e-12)
    np.testing.assert_allclose(reference.room_right_m, HALF_LANE_M, atol=1e-12)
    assert reference.path.length_m == pytest.approx(160.0)  # 100 m of lane + 60 m continued past its end
    np.testing.assert_allclose(np.diff(reference.path.arc_lengths), reference.spacing_m)


def test_progress_telescopes_to_the_arc_length_gained():
    rng = np.random.default_rng(0)
    x = np.sort(rng.uniform(-40.0, 80.0, 21))  # some past the lane's end: the path is continued
    rng.shuffle(x[1:-1])  # the steps in between may go back and forth: only the ends count
    terms = road_cost_terms(
        states_along_x(x, 0.3, 6.0),
        np.zeros((20, 2)),
        problem_with(states_along_x(x, 0.3, 6.0)),
        only(progress_weight=0.3),
    )
    assert terms["progress"] == pytest.approx(-0.3 * (x[-1] - x[0]), rel=1e-12)
    assert sum(terms.values()) == pytest.approx(terms["progress"])


def test_lateral_speed_boundary_and_effort_by_hand():
    y = np.array([0.0, 0.2, -0.5, 1.2, -1.6, 2.5])  # the last three pass the edges with the 0.9 m half width
    speed = np.array([3.0, 4.0, 5.0, 6.5, 7.0, 9.0])
    states = states_along_x(np.linspace(0.0, 5.0, 6), 0.0, 0.0)
    states[:, 1], states[:, 3] = y, speed
    controls = np.array([[1.0, 0.1], [-2.0, 0.0], [0.5, -0.3], [3.0, 0.2], [0.0, 0.4]])
    config = only(lateral_weight=5.0, speed_weight=0.05, target_speed_mps=6.0, boundary_weight=50.0)
    config = RoadCostConfig(**{**config.__dict__, "acceleration_weight": 0.2, "steer_rate_weight": 3.0})
    terms = road_cost_terms(states, controls, problem_with(states), config)
    assert terms["lateral"] == pytest.approx(5.0 * np.sum(y[1:] ** 2), rel=1e-12)
    assert terms["speed"] == pytest.approx(0.05 * np.sum((speed[1:] - 6.0) ** 2), rel=1e-12)
    # Left edge passed at y = 1.2 (by 0.35) and y = 2.5 (by 1.65), the right one at y = -1.6 (by 0.75).
    assert terms["boundary"] == pytest.approx(50.0 * (0.35**2 + 1.65**2 + 0.75**2), rel=1e-12)
    assert terms["effort"] == pytest.approx(0.2 * np.sum(controls[:, 0] ** 2) + 3.0 * np.sum(controls[:, 1] ** 2))
    assert terms["collision"] == 0.0 and terms["predictability"] == 0.0 and terms["progress"] == 0.0
    assert set(terms) == set(ROAD_COST_TERMS)


def test_terms_broadcast_over_batches_like_single_plans():
    rng = np.random.default_rng(1)
    states = np.stack([states_along_x(np.cumsum(rng.uniform(0, 1, 11)), rng.normal(0, 1), 5.0) for _ in range(6)])
    controls = rng.normal(size=(6, 10, 2))
    problem = problem_with(states[0])
    batched = road_cost_terms(states, controls, problem, RoadCostConfig(acceleration_weight=0.1))
    for i in range(6):
        single = road_cost_terms(states[i], controls[i], problem, RoadCostConfig(acceleration_weight=0.1))
        for name in ROAD_COST_TERMS:
            assert batched[name][i] == pytest.approx(single[name], rel=1e-12)


def gaussian_expectation(function, mean: np.ndarray, covariance: np.ndarray, nodes: int = 60) -> float:
    """``E[f(z)]`` for ``z ~ N(mean, covariance)`` in 2-D by tensor Gauss-Hermite quadrature."""
    points, weights = roots_hermitenorm(nodes)  # probabilists' Hermite: weight exp(-u^2 / 2)
    weights = weights / math.sqrt(2.0 * math.pi)
    u1, u2 = np.meshgrid(points, points, indexing="ij")
    z = mean + np.stack((u1.ravel(), u2.ravel()), axis=1) @ np.linalg.cholesky(covariance).T
    return float(np.sum(np.outer(weights, weights).ravel() * function(z)))


def one_circle_overlap(
    ego_point, other_centre, other_covariance, radius_a, radius_b, planned_std, length_fraction=0.5
) -> float:
    """The collision term's overlap for one ego circle and one other circle, through the evaluator."""
    footprint = Footprint(1e-9, 2.0 * math.sqrt(radius_a**2 - (0.5e-9) ** 2), count=1)  # one circle of radius_a
    states = np.array([[*ego_point, 0.0, 0.0, 0.0], [*ego_point, 0.0, 0.0, 0.0]])
    others = PredictedVehicles(
        np.array(other_centre, float).reshape(1, 1, 1, 2),
        np.array(other_covariance, float).reshape(1, 1, 2, 2),
        radius_b,
    )
    problem = RoadPlanningProblem(states[0], straight_reference(), None, others, footprint)
    config = RoadCostConfig(planned_position_std_m=planned_std, collision_length_fraction=length_fraction)
    return float(
        collision_overlaps(states, problem, CollisionTables.build(problem.others, problem.footprint.radius_m, config))[
            0
        ]
    )


@pytest.mark.parametrize("fraction", [0.5, 1.0, 0.3])
def test_collision_overlap_is_one_for_coincident_certain_circles(fraction):
    overlap = one_circle_overlap([1.0, 2.0], [1.0, 2.0], 1e-14 * np.eye(2), 1.2, 0.9, 1e-7, fraction)
    assert overlap == pytest.approx(1.0, abs=1e-7)
    # ... and exp(-g^2 / (2 l^2)) with l = fraction (r_a + r_b) for certain circles a gap g apart.
    length = fraction * 2.1
    assert one_circle_overlap([0.0, 0.0], [2.0, 1.0], 1e-14 * np.eye(2), 1.2, 0.9, 1e-7, fraction) == pytest.approx(
        math.exp(-5.0 / (2 * length**2)), rel=1e-7
    )


def test_collision_overlap_equals_the_gaussian_expectation_of_the_kernel():
    rng = np.random.default_rng(2)
    for _ in range(10):
        root = rng.normal(0.0, 0.8, (2, 2))
        covariance = root @ root.T + 0.05 * np.eye(2)
        ego, centre = rng.normal(0.0, 2.0, 2), rng.normal(0.0, 2.0, 2)
        radius_a, radius_b, planned_std = rng.uniform(0.5, 1.5), rng.uniform(0.5, 1.5), rng.uniform(0.05, 0.5)
        fraction = rng.uniform(0.3, 1.0)
        length = fraction * (radius_a + radius_b)
        got = one_circle_overlap(ego, centre, covariance, radius_a, radius_b, planned_std, fraction)
        # p - c ~ N(ego - centre, Sigma + Sigma_q): the planned position is uncertain as well.
        expected = gaussian_expectation(
            lambda z: np.exp(-np.sum(z**2, axis=1) / (2 * length**2)),
            ego - centre,
            covariance + planned_std**2 * np.eye(2),
        )
        assert got == pytest.approx(expected, rel=1e-9)
        assert 0.0 < got <= 1.0
    # Monte Carlo, for one case, as a check of the quadrature itself.
    draws = np.random.default_rng(3).multivariate_normal(ego - centre, covariance + planned_std**2 * np.eye(2), 400_000)
    monte_carlo = np.exp(-np.sum(draws**2, axis=1) / (2 * length**2))
    assert got == pytest.approx(monte_carlo.mean(), abs=4 * monte_carlo.std() / math.sqrt(len(draws)))


def test_collision_sums_vehicles_and_takes_the_closest_circle_pair_of_each():
    # Ego at the origin heading +x (circles at -1.5, 0, 1.5 m along x); vehicle 0 two circles ahead of
    # the ego's front circle, vehicle 1 beside its rear circle, vehicle 2 far away.
    horizon, radius = 2, FOOTPRINT.radius_m
    ego = states_along_x(np.zeros(horizon + 1), 0.0, 0.0)
    others_circles = np.array(
        [
            [[3.0, 0.0], [4.5, 0.0], [6.0, 0.0]],
            [[-1.5, 2.5], [-3.0, 2.5], [-4.5, 2.5]],
            [[90.0, 90.0], [91.0, 90.0], [92.0, 90.0]],
        ]
    )
    covariances = np.array([[[0.3, 0.1], [0.1, 0.2]], [[0.5, 0.0], [0.0, 0.1]], [[1.0, 0.0], [0.0, 1.0]]])
    others = PredictedVehicles(
        np.broadcast_to(others_circles, (horizon, 3, 3, 2)), np.broadcast_to(covariances, (horizon, 3, 2, 2)), radius
    )
    config = RoadCostConfig(collision_weight=7.0, planned_position_std_m=0.2, collision_length_fraction=0.8)
    terms = road_cost_terms(ego, np.zeros((horizon, 2)), problem_with(ego, others=others), config)
    length = 0.8 * 2 * radius

    def overlap(gap, covariance):  # the closed form, written out here
        total = covariance + (0.04 + length**2) * np.eye(2)
        return length**2 / math.sqrt(np.linalg.det(total)) * math.exp(-0.5 * gap @ np.linalg.solve(total, gap))

    ego_circles = np.array([[-1.5, 0.0], [0.0, 0.0], [1.5, 0.0]])
    np.testing.assert_allclose(FOOTPRINT.circles(ego[1, :2], ego[1, 2]), ego_circles, atol=1e-12)
    per_vehicle = [
        max(overlap(a - b, covariances[o]) for a in ego_circles for b in others_circles[o]) for o in range(3)
    ]
    assert per_vehicle[0] == pytest.approx(overlap(np.array([-1.5, 0.0]), covariances[0]))  # front circle to nearest
    assert terms["collision"] == pytest.approx(7.0 * horizon * sum(per_vehicle), rel=1e-12)
    assert per_vehicle[2] < 1e-300


def kl_by_hand(mean_q, cov_q, mean_p, cov_p) -> float:
    """The closed form of KL(N(mean_q, cov_q) || N(mean_p, cov_p)) in 2-D."""
    precision = np.linalg.inv(cov_p)
    diff = mean_p - mean_q
    return 0.5 * (
        np.trace(precision @ cov_q)
        + diff @ precision @ diff
        - 2.0
        + math.log(np.linalg.det(cov_p))
        - math.log(np.linalg.det(cov_q))
    )


def test_predictability_is_the_discounted_gaussian_kl():
    rng = np.random.default_rng(4)
    horizon = 6
    states = states_along_x(np.linspace(0.0, 6.0, horizon + 1), rng.normal(0.0, 0.5, horizon + 1), 6.0)
    means = states[1:, :2] + rng.normal(0.0, 0.7, (horizon, 2))
    roots = rng.normal(0.0, 0.5, (horizon, 2, 2))
    covariances = roots @ roots.transpose(0, 2, 1) + 0.1 * np.eye(2)
    config = RoadCostConfig(predictability_weight=2.5, discount=0.8, planned_position_std_m=0.15)
    terms = road_cost_terms(
        states, np.zeros((horizon, 2)), problem_with(states, Prediction.gaussian(means, covariances)), config
    )
    expected = sum(
        2.5 * 0.8 ** (k + 1) * kl_by_hand(states[k + 1, :2], 0.15**2 * np.eye(2), means[k], covariances[k])
        for k in range(horizon)
    )
    assert terms["predictability"] == pytest.approx(expected, rel=1e-12)
    # lambda = 0 switches it off; a two-mode prediction is refused (the road cost takes one Gaussian).
    off = road_cost_terms(
        states, np.zeros((horizon, 2)), problem_with(states, Prediction.gaussian(means, covariances)), RoadCostConfig()
    )
    assert off["predictability"] == 0.0
    two = Prediction(np.full((horizon, 2), 0.5), np.stack((means, means), axis=1), np.stack((covariances,) * 2, axis=1))
    with pytest.raises(ValueError, match="ego_prediction: expected one Gaussian over >= 6 steps, got 2 modes"):
        road_cost_terms(states, np.zeros((horizon, 2)), problem_with(states, two), config)


def test_footprint_circles_cover_the_box_and_corners_go_counter_clockwise():
    rng = np.random.default_rng(5)
    for count in (1, 2, 3, 5):
        footprint = Footprint(4.5, 1.8, count)
        position, heading = rng.normal(0.0, 3.0, 2), rng.uniform(-math.pi, math.pi)
        corners = footprint.corners(position, heading)
        # Shoelace area: positive (counter-clockwise) and equal to length x width.
        x, y = corners[:, 0], corners[:, 1]
        assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) == pytest.approx(4.5 * 1.8)
        body = rng.uniform([-2.25, -0.9], [2.25, 0.9], (5000, 2))
        rotation = np.array([[math.cos(heading), -math.sin(heading)], [math.sin(heading), math.cos(heading)]])
        points = position + body @ rotation.T
        centres = footprint.circles(position, heading)
        nearest = np.min(np.linalg.norm(points[:, None] - centres[None], axis=-1), axis=1)
        assert np.all(nearest <= footprint.radius_m + 1e-12)
        corner_gap = np.min(np.linalg.norm(corners[:, None] - centres[None], axis=-1), axis=1)
        np.testing.assert_allclose(corner_gap, footprint.radius_m, rtol=1e-12)  # the circles just reach the corners


@pytest.mark.parametrize(
    "build, field",
    [
        (lambda: RoadCostConfig(boundary_weight=-1.0), "boundary_weight"),
        (lambda: RoadCostConfig(discount=0.0), "discount"),
        (lambda: RoadCostConfig(planned_position_std_m=0.0), "planned_position_std_m"),
        (lambda: Footprint(4.5, 1.8, count=0), "count"),
        (lambda: PredictedVehicles(np.zeros((3, 1, 3, 2)), np.zeros((3, 2, 2, 2)), 1.0), "covariances"),
        (lambda: PredictedVehicles(np.zeros((3, 1, 3)), np.zeros((3, 1, 2, 2)), 1.0), "circles"),
        (lambda: PredictedVehicles(np.zeros((3, 1, 3, 2)), np.tile(-np.eye(2), (3, 1, 1, 1)), 1.0), "covariances"),
        (
            lambda: RoadPlanningProblem(
                np.array([0, 0, np.nan, 0, 0]), straight_reference(), None, PredictedVehicles.none(3), FOOTPRINT
            ),
            "state",
        ),
        (
            lambda: RoadPlanningProblem(np.zeros(3), straight_reference(), None, PredictedVehicles.none(3), FOOTPRINT),
            "state",
        ),
    ],
)
def test_bad_input_raises_naming_the_field(build, field):
    with pytest.raises(ValueError, match=field):
        build()


def _bent_polyline(rng: np.random.Generator, segments: int) -> Polyline:
    headings = np.cumsum(rng.uniform(-0.6, 0.6, size=segments))
    steps = rng.uniform(0.05, 1.2, size=(segments, 1)) * np.stack((np.cos(headings), np.sin(headings)), axis=1)
    return Polyline(np.vstack(([0.0, 0.0], np.cumsum(steps, axis=0))))


@pytest.mark.parametrize("segments", [1, 2, 3, 17, 18, 40, 250])
def test_the_evaluators_pruned_compiled_projection_is_the_numpy_projection_to_the_bit(segments):
    """``frenet`` (blocks of segments pruned by bounding circles, compiled) against ``Polyline.project``:
    near and far points, the vertices and the segments' midpoints (ties), inside bends, past both ends."""
    rng = np.random.default_rng(segments)
    for _ in range(4):
        path = _bent_polyline(rng, segments)
        vertices = path.vertices
        low, high = vertices.min(axis=0) - 20.0, vertices.max(axis=0) + 20.0
        points = np.vstack(
            (
                rng.uniform(low, high, size=(2000, 2)),
                rng.uniform(low - 1e3, high + 1e3, size=(200, 2)),
                vertices,
                vertices + rng.normal(0.0, 0.01, vertices.shape),
                (vertices[:-1] + vertices[1:]) / 2,
            )
        )
        points = points[: len(points) // 3 * 3].reshape(-1, 3, 2)  # a batch shape
        s, d = path.project(points)
        s_fast, d_fast = frenet(path, points)
        np.testing.assert_array_equal(s_fast, s)
        np.testing.assert_array_equal(d_fast, d)
    # Non-finite points fall back to the numpy projection itself.
    odd = np.array([[np.nan, 0.0], [1.0, 2.0]])
    for fast, slow in zip(frenet(path, odd), path.project(odd)):
        np.testing.assert_array_equal(fast, slow)


def test_tables_with_the_cached_constants_equal_the_plain_expressions_to_the_bit():
    """``RoadCostTables.build`` reuses per-config constants across steps: same numbers as building them anew."""
    rng = np.random.default_rng(5)
    horizon, config = 12, RoadCostConfig(predictability_weight=5.0, discount=0.8, planned_position_std_m=0.3)
    states = states_along_x(np.linspace(0.0, 11.0, horizon + 1), 0.2, 6.0)
    for _ in range(3):
        factors = rng.normal(size=(horizon + 3, 1, 2, 2))
        covariances = factors @ np.swapaxes(factors, -1, -2) + 0.05 * np.eye(2)
        prediction = Prediction(np.ones((horizon + 3, 1)), rng.normal(size=(horizon + 3, 1, 2)), covariances)
        other_factors = rng.normal(size=(horizon, 2, 2, 2))
        others = PredictedVehicles(
            rng.normal(size=(horizon, 2, 3, 2)),
            other_factors @ np.swapaxes(other_factors, -1, -2) + 0.1 * np.eye(2),
            1.2,
        )
        problem = problem_with(states, prediction, others)
        tables = RoadCostTables.build(problem, config, horizon)
        precisions, offsets = gaussian_kl_quadratic_form(config.planned_covariance, covariances[:horizon, 0])
        length = config.collision_length_fraction * (FOOTPRINT.radius_m + 1.2)
        total = others.covariances + config.planned_covariance + length**2 * np.eye(2)
        np.testing.assert_array_equal(tables.kl_precisions, precisions)
        np.testing.assert_array_equal(tables.kl_offsets, offsets)
        np.testing.assert_array_equal(tables.kl_step_weights, predictability_step_weights(config, horizon))
        np.testing.assert_array_equal(tables.collision.inverses, np.linalg.inv(total))
        np.testing.assert_array_equal(tables.collision.scales, length**2 / np.sqrt(np.linalg.det(total)))
    off = RoadCostTables.build(problem_with(states), config, horizon)
    np.testing.assert_array_equal(off.kl_step_weights, np.zeros(horizon))
    np.testing.assert_array_equal(off.kl_precisions, np.broadcast_to(np.eye(2), (horizon, 2, 2)))
    assert not off.kl_precisions.flags.writeable  # shared between steps: read-only


def test_the_collision_cache_returns_the_tables_of_equal_inputs_and_builds_the_rest():
    """``CollisionTables.build(..., cache)``: the plain build's numbers for every input; exactly equal
    inputs (another array with the same covariances) get the cached tables back, read-only; any
    changed number, radius or config builds anew; the cache keeps at most ``COLLISION_CACHE_SIZE``."""
    from pa_compare.costs.road import COLLISION_CACHE_SIZE

    rng = np.random.default_rng(8)
    config = RoadCostConfig()
    cache: dict = {}

    def others_with(covariances, radius=1.2):
        return PredictedVehicles(np.zeros((10, 2, 3, 2)), covariances, radius)

    factors = rng.normal(size=(10, 2, 2, 2))
    covariances = factors @ np.swapaxes(factors, -1, -2) + 0.1 * np.eye(2)
    first = CollisionTables.build(others_with(covariances), FOOTPRINT.radius_m, config, cache)
    plain = CollisionTables.build(others_with(covariances), FOOTPRINT.radius_m, config)
    np.testing.assert_array_equal(first.inverses, plain.inverses)
    np.testing.assert_array_equal(first.scales, plain.scales)
    assert not first.inverses.flags.writeable and not first.scales.flags.writeable
    assert CollisionTables.build(others_with(covariances.copy()), FOOTPRINT.radius_m, config, cache) is first
    nudged = covariances.copy()
    nudged[3, 1, 0, 0] = np.nextafter(nudged[3, 1, 0, 0], np.inf)
    changed = [
        (others_with(nudged), FOOTPRINT.radius_m, config),
        (others_with(covariances, radius=1.3), FOOTPRINT.radius_m, config),
        (others_with(covariances), FOOTPRINT.radius_m + 0.1, config),
        (others_with(covariances), FOOTPRINT.radius_m, RoadCostConfig(collision_length_fraction=0.7)),
    ]
    for args in changed:
        cached = CollisionTables.build(*args, cache)
        assert cached is not first
        np.testing.assert_array_equal(cached.inverses, CollisionTables.build(*args).inverses)
        np.testing.assert_array_equal(cached.scales, CollisionTables.build(*args).scales)
    for step in range(2 * COLLISION_CACHE_SIZE):
        CollisionTables.build(others_with(covariances + step * np.eye(2)), FOOTPRINT.radius_m, config, cache)
        assert len(cache) <= COLLISION_CACHE_SIZE
