"""The CasADi twin of the road cost (``pa_compare.costs.road_symbolic``) equals the numpy evaluator.

Parity is checked term by term at states where every term is active: positions off the centre line
of a bending reference path (lateral), some past the lane's edge (boundary), footprint circles
overlapping predicted vehicles (collision), a Gaussian prediction of the ego (predictability) and
non-zero effort weights. The Frenet segments are those of the states' own exact projections, so the
closed form is exact there (its documented condition).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from pa_compare.core.types import Prediction
from pa_compare.costs.road import (
    ROAD_COST_TERMS,
    PredictedVehicles,
    RoadCostConfig,
    RoadCostTables,
    RoadPlanningProblem,
    road_cost_terms,
)
from pa_compare.costs.road_symbolic import (
    closest_segments,
    collision_rows,
    frenet_of,
    frenet_segments,
    kl_rows,
    symbolic_road_cost_terms,
)
from pa_compare.families.road.scenario import t_junction

HORIZON = 12


def turning_states(reference, rng) -> tuple[np.ndarray, np.ndarray]:
    """``(H + 1, 5)`` states through the bend of ``reference`` with lateral offsets up to 1.6 m, and controls."""
    s = np.linspace(54.0, 66.0, HORIZON + 1)  # the left turn is at s = 56..68 m
    centre, heading = reference.path.pose_at(s)
    normal = np.stack((-np.sin(heading), np.cos(heading)), axis=-1)
    offsets = np.linspace(-0.3, 1.6, HORIZON + 1)  # the last steps poke past the left edge
    positions = centre + offsets[:, None] * normal
    states = np.column_stack(
        (
            positions,
            heading + rng.normal(0.0, 0.05, HORIZON + 1),
            rng.uniform(3.0, 7.0, HORIZON + 1),
            rng.uniform(-0.3, 0.3, HORIZON + 1),
        )
    )
    return states, rng.normal(0.0, 0.5, (HORIZON, 2))


def active_problem(states: np.ndarray, reference, footprint, rng) -> RoadPlanningProblem:
    """Two predicted vehicles whose circles overlap the ego's, and a Gaussian prediction of the ego."""
    ego = footprint.circles(states[1:, :2], states[1:, 2])  # (H, C, 2)
    others = np.stack((ego + [1.2, 0.4], ego[:, ::-1] + [-0.8, 1.5]), axis=1)  # (H, 2, C, 2)
    covariances = np.broadcast_to(np.diag([0.4, 0.2]), (HORIZON, 2, 2, 2)).copy()
    prediction = Prediction.gaussian(
        states[1:, :2] + rng.normal(0.0, 0.7, (HORIZON, 2)), np.broadcast_to(np.diag([0.5, 0.3]), (HORIZON, 2, 2))
    )
    return RoadPlanningProblem(
        states[0], reference, prediction, PredictedVehicles(others, covariances, footprint.radius_m), footprint
    )


def symbolic_values(states, controls, problem, config) -> dict[str, float]:
    tables = RoadCostTables.build(problem, config, HORIZON)
    frenet = frenet_segments(problem.reference, states[:, :2])
    x = ca.SX.sym("x", HORIZON + 1, 5)
    u = ca.SX.sym("u", HORIZON, 2)
    terms = symbolic_road_cost_terms(
        x,
        u,
        config,
        [list(row) for row in frenet],
        problem.footprint.width_m / 2,
        list(problem.footprint.offsets_m),
        [[list(row) for row in step] for step in collision_rows(problem, tables, HORIZON)],
        [list(row) for row in kl_rows(tables)],
    )
    function = ca.Function("terms", [x, u], [ca.vertcat(*terms.values())])
    values = np.asarray(function(states, controls)).ravel()
    return dict(zip(terms, values))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_term_matches_the_evaluator_where_every_term_is_active(seed):
    rng = np.random.default_rng(seed)
    scenario = t_junction()
    reference = scenario.references[1]  # minor: turns left through the junction
    states, controls = turning_states(reference, rng)
    problem = active_problem(states, reference, scenario.footprint, rng)
    config = RoadCostConfig(predictability_weight=2.5, acceleration_weight=0.1, steer_rate_weight=0.3)
    exact = road_cost_terms(states, controls, problem, config)
    twin = symbolic_values(states, controls, problem, config)
    assert list(twin) == list(ROAD_COST_TERMS)
    for name in ROAD_COST_TERMS:
        assert abs(float(exact[name])) > 1e-3, f"{name} is not active at the test points"
        assert twin[name] == pytest.approx(float(exact[name]), rel=1e-9, abs=1e-9), name


def test_the_segment_closed_form_is_the_exact_projection_on_its_segment():
    rng = np.random.default_rng(3)
    reference = t_junction().references[1]
    s = rng.uniform(1.0, reference.path.length_m - 1.0, 200)
    centre, heading = reference.path.pose_at(s)
    points = centre + rng.uniform(-2.5, 2.5, (200, 1)) * np.stack((-np.sin(heading), np.cos(heading)), axis=-1)
    exact_s, exact_d = reference.path.project(points)
    left, right = reference.room_at(exact_s)
    frenet = frenet_segments(reference, points)
    for point, row, values in zip(points, frenet, zip(exact_s, exact_d, left, right)):
        np.testing.assert_allclose(frenet_of(point, row), values, rtol=0, atol=1e-9)
    # closest_segments is the segment the projection picked: s lies on it.
    segment = closest_segments(reference, points)
    arc = reference.path.arc_lengths
    assert np.all((exact_s >= arc[segment] - 1e-9) & (exact_s <= arc[segment + 1] + 1e-9))


def test_off_its_segment_the_closed_form_is_the_segment_tangent_frame():
    """Documented approximation: a fixed segment's frame drifts from the projection away from it."""
    reference = t_junction().references[1]
    s0 = 60.0
    centre, heading = reference.path.pose_at(np.array([s0, s0 + 3.0]))
    row = frenet_segments(reference, centre[:1])[0]
    s, d, _, _ = frenet_of(centre[1], row)
    exact_s, exact_d = reference.path.project(centre[1])
    assert s == pytest.approx(float(exact_s), abs=0.5)  # 3 m along a ~5 m radius bend
    assert abs(d - float(exact_d)) > 1e-2  # the bend: the tangent frame is not the path's


def test_the_smoothed_collision_max_is_within_its_bound_of_the_exact_one():
    rng = np.random.default_rng(5)
    scenario = t_junction()
    reference = scenario.references[1]
    states, controls = turning_states(reference, rng)
    problem = active_problem(states, reference, scenario.footprint, rng)
    config = RoadCostConfig(predictability_weight=2.5)
    tables = RoadCostTables.build(problem, config, HORIZON)
    frenet = [list(row) for row in frenet_segments(reference, states[:, :2])]
    collision = [[list(row) for row in step] for step in collision_rows(problem, tables, HORIZON)]
    x, u = ca.SX.sym("x", HORIZON + 1, 5), ca.SX.sym("u", HORIZON, 2)
    values = {}
    for tau in (0.0, 0.005):
        terms = symbolic_road_cost_terms(
            x, u, config, frenet, 0.9, list(scenario.footprint.offsets_m), collision, None, tau
        )
        values[tau] = float(ca.Function("c", [x, u], [terms["collision"]])(states, controls))
    bound = config.collision_weight * 0.005 * np.log(9) * HORIZON * problem.others.count
    assert 0.0 <= values[0.005] - values[0.0] <= bound
