"""Road MPPI: the compiled kernel against the numpy evaluator, and seeded behaviour tests.

Oracles: ``road_cost_terms`` (the numpy evaluator, global projection) for the kernel's costs at
samples where every term is active; the stage cost's own optimum speed on a free road
(``v* = v_target + w_progress dt / (2 w_speed)``, since ``s_H - s_0 = sum_k v_k dt``); box overlap
for "does not collide"; the KL of the plan for the pull toward the ego prediction.
"""

import math
from dataclasses import replace

import numba
import numpy as np
import pytest

from pa_compare.compiled.rollouts import bicycle_rollout
from pa_compare.core.dynamics import BicycleParameters, bicycle_step
from pa_compare.core.roads import Lane, RoadNetwork
from pa_compare.core.types import Prediction
from pa_compare.costs.road import (
    Footprint,
    PredictedVehicles,
    ReferencePath,
    RoadCostConfig,
    RoadCostTables,
    RoadPlanningProblem,
    road_cost_terms,
)
from pa_compare.costs.terms import ROAD_TERMS, term_names, weights_of, with_only
from pa_compare.families.road.metrics import box_overlap
from pa_compare.families.road.scenario import make_road_scenario
from pa_compare.planning.interface import RoadPlannerSpec
from pa_compare.planning.registry import make_planner
from planners.mppi.planner import heaviest, kernel_threads
from planners.mppi.road_kernel import (
    _EXP_ZERO_QUADRATIC,
    PLAN_TERM_NAMES,
    RoadKernelInputs,
    _exp_skip_base,
    _exp_skip_limit,
    _follow_on_path_block,
    _heaviest_distinct,
    _segment_tables,
    follow_on_path,
    road_logged_rollouts,
    road_plan_outputs,
    road_plan_terms,
    road_rollout_costs,
)

VEHICLE = BicycleParameters()
FOOTPRINT = Footprint.of(VEHICLE)
HORIZON = 20
DT = 0.1


def planner_for(cost: RoadCostConfig, seed: int = 0, **options):
    spec = RoadPlannerSpec(cost=cost, vehicle=VEHICLE, horizon_steps=HORIZON, dt_s=DT, seed=seed)
    return make_planner("mppi", spec, **options)


def kernel_costs(planner, problem: RoadPlanningProblem, controls: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The kernel's costs ``(M,)`` and states ``(M, H, 5)`` of ``(M, H, 2)`` control sequences."""
    costs, states = np.empty(len(controls)), np.empty((len(controls), controls.shape[1], 5))
    road_rollout_costs(
        planner._kernel_inputs(problem), np.ascontiguousarray(controls.transpose(1, 2, 0)), costs, states
    )
    return costs, states


def turning_problem(rng: np.random.Generator, others_count: int = 3) -> tuple[RoadPlanningProblem, np.ndarray]:
    """The t-junction's left turn, entered at 6 m/s; others and the ego prediction sit on the sampled paths."""
    reference = make_road_scenario("t-junction").references[1]
    path = reference.path
    position, heading = path.pose_at(np.array(50.0))
    state = np.array([*position, float(heading) + 0.02, 6.0, 0.0])
    times = DT * np.arange(1, HORIZON + 1)
    circles = np.empty((HORIZON, others_count, 3, 2))
    covariances = np.empty((HORIZON, others_count, 2, 2))
    for o in range(others_count):
        centre, yaw = path.pose_at(50.0 + rng.uniform(2.0, 6.0) * times + rng.uniform(-1.0, 4.0))
        lateral = rng.normal(0.0, 0.8)
        centre = centre + lateral * np.stack((-np.sin(yaw), np.cos(yaw)), axis=1)
        circles[:, o] = FOOTPRINT.circles(centre, yaw)
        roots = rng.normal(0.0, 0.4, (HORIZON, 2, 2))
        covariances[:, o] = roots @ roots.transpose(0, 2, 1) + (0.1 + 0.2 * times)[:, None, None] * np.eye(2)
    means, _ = path.pose_at(50.0 + 5.0 * times)
    prediction = Prediction.gaussian(means, (0.3 + 0.5 * times)[:, None, None] ** 2 * np.eye(2))
    problem = RoadPlanningProblem(
        state, reference, prediction, PredictedVehicles(circles, covariances, FOOTPRINT.radius_m), FOOTPRINT
    )
    return problem, state


EVERY_TERM = RoadCostConfig(
    predictability_weight=5.0, acceleration_weight=0.05, steer_rate_weight=0.5, planned_position_std_m=0.12
)


def sampled_controls(rng: np.random.Generator, count: int) -> np.ndarray:
    """Steering rates biased left for half the samples and right for the others: both edges get passed."""
    bias = np.where(np.arange(count) % 2 == 0, 0.3, -0.3)[:, None]
    acceleration = rng.normal(0.0, 2.0, (count, HORIZON))
    steer_rate = bias + rng.normal(0.0, 0.15, (count, HORIZON))
    return np.clip(
        np.stack((acceleration, steer_rate), axis=-1), VEHICLE.control_bounds.low, VEHICLE.control_bounds.high
    )


def test_kernel_costs_equal_the_numpy_evaluator_with_every_term_active():
    rng = np.random.default_rng(0)
    problem, state = turning_problem(rng)
    controls = sampled_controls(rng, 400)
    planner = planner_for(EVERY_TERM)
    costs, kernel_states = kernel_costs(planner, problem, controls)
    states = bicycle_rollout(state, controls, DT, VEHICLE)
    np.testing.assert_allclose(kernel_states, states[:, 1:], rtol=0, atol=1e-10)
    terms = road_cost_terms(states, controls, problem, EVERY_TERM)
    # Every term is active on many samples, the boundary on both sides.
    _, d = problem.reference.path.project(states[:, 1:, :2])
    assert np.mean(d.max(axis=1) > 0.85) > 0.2 and np.mean(d.min(axis=1) < -0.85) > 0.2
    assert np.mean(terms["boundary"] > 0) > 0.5
    assert np.mean(terms["collision"] > 1e-3 * EVERY_TERM.collision_weight) > 0.5
    for name in ("lateral", "speed", "predictability", "effort"):
        assert np.all(terms[name] > 0), name
    assert np.all(terms["progress"] < 0)
    np.testing.assert_allclose(costs, sum(terms.values()), rtol=1e-9)


@pytest.mark.parametrize("name", term_names(ROAD_TERMS))
def test_each_declared_term_alone_equals_its_numpy_term_in_the_kernel(name):
    """Driven by ``ROAD_TERMS``: with every other declared weight zero, the kernel's cost is the
    evaluator's ``name`` term, which is active, and the evaluator's other terms vanish."""
    rng = np.random.default_rng(0)
    problem, state = turning_problem(rng)
    controls = sampled_controls(rng, 400)
    cost = with_only(EVERY_TERM, ROAD_TERMS, name)
    costs, _ = kernel_costs(planner_for(cost), problem, controls)
    terms = road_cost_terms(bicycle_rollout(state, controls, DT, VEHICLE), controls, problem, cost)
    assert tuple(terms) == term_names(ROAD_TERMS)
    assert np.mean(terms[name] != 0) > 0.5, name
    for other in set(terms) - {name}:
        np.testing.assert_array_equal(terms[other], 0.0, err_msg=other)
    np.testing.assert_allclose(costs, terms[name], rtol=1e-9, atol=1e-12)


def test_the_kernel_computes_no_undeclared_term_and_takes_every_declared_weight():
    # With every declared weight zero the kernel's cost must vanish: a cost it added beyond the
    # declaration would show here.
    rng = np.random.default_rng(0)
    problem, _ = turning_problem(rng)
    zero = replace(with_only(EVERY_TERM, ROAD_TERMS, "effort"), acceleration_weight=0.0, steer_rate_weight=0.0)
    costs, _ = kernel_costs(planner_for(zero), problem, sampled_controls(rng, 64))
    np.testing.assert_array_equal(costs, 0.0)
    # Every declared weight reaches the kernel under its config name, except lambda, which the
    # KL tables carry as lambda gamma^k.
    declared = set(weights_of(EVERY_TERM, ROAD_TERMS)) - {"predictability_weight"}
    assert declared <= set(RoadKernelInputs._fields)


def test_kernel_parity_detects_a_changed_weight_and_a_dropped_vehicle():
    rng = np.random.default_rng(1)
    problem, state = turning_problem(rng)
    controls = sampled_controls(rng, 64)
    states = bicycle_rollout(state, controls, DT, VEHICLE)
    expected = sum(road_cost_terms(states, controls, problem, EVERY_TERM).values())
    costs, _ = kernel_costs(planner_for(replace(EVERY_TERM, boundary_weight=51.0)), problem, controls)
    assert not np.allclose(costs, expected, rtol=1e-6)
    fewer = replace(
        problem,
        others=PredictedVehicles(
            problem.others.circles[:, :2], problem.others.covariances[:, :2], problem.others.radius_m
        ),
    )
    costs, _ = kernel_costs(planner_for(EVERY_TERM), fewer, controls)
    assert not np.allclose(costs, expected, rtol=1e-6)


def straight_road(length_m: float = 300.0) -> ReferencePath:
    x = np.array([0.0, length_m])
    lane = Lane(1, np.stack((x, [1.75, 1.75]), axis=1), np.stack((x, [-1.75, -1.75]), axis=1))
    return ReferencePath.from_route(RoadNetwork((lane,)), (1,), "ego")


def drive(planner, reference: ReferencePath, state: np.ndarray, steps: int, others=None, prediction=None):
    """A closed loop of one vehicle: ``(steps + 1, 5)`` states and the plans."""
    states, plans = [state], []
    for _ in range(steps):
        problem = RoadPlanningProblem(
            states[-1],
            reference,
            prediction,
            others if others is not None else PredictedVehicles.none(HORIZON),
            FOOTPRINT,
        )
        plan = planner.plan(problem)
        plans.append(plan)
        states.append(bicycle_step(states[-1], plan.controls[0], DT, VEHICLE))
    return np.array(states), plans


def test_free_road_converges_to_the_optimal_speed_of_the_stage_cost():
    # On the centre line with (almost) no steering noise only progress and speed matter: the plan's
    # cost is sum_k [-w_p v_k dt + w_v (v_k - v_target)^2], minimised at v* = v_target + w_p dt / (2 w_v).
    cost = RoadCostConfig()
    optimum = cost.target_speed_mps + cost.progress_weight * DT / (2 * cost.speed_weight)  # 6.3 m/s
    for seed in (0, 1):
        planner = planner_for(cost, seed=seed, noise_covariance=((4.0, 0.0), (0.0, 1e-4)))
        states, _ = drive(planner, straight_road(), np.array([5.0, 0.0, 0.0, 2.0, 0.0]), 100)
        assert np.mean(states[40:, 3]) == pytest.approx(optimum, abs=0.15)


def test_free_road_with_the_default_noise_keeps_its_lane_near_the_target_speed():
    # With the authors' steering noise, faster samples drift further sideways, so the planner settles a
    # little below v* (measured 5.6-5.9 m/s) while it pulls an offset start back onto the centre line.
    cost = RoadCostConfig()
    for seed in (0, 1):
        states, plans = drive(planner_for(cost, seed=seed), straight_road(), np.array([5.0, 0.4, 0.05, 2.0, 0.0]), 80)
        assert cost.target_speed_mps - 1.0 < np.mean(states[-20:, 3]) < cost.target_speed_mps + 0.5
        assert np.all(np.abs(states[:, 1]) + VEHICLE.width_m / 2 < 1.75)  # the body stays inside the lane
        assert np.max(np.abs(states[-20:, 1])) < 0.25  # and settles near the centre line
        assert all(plan.status == "ok" for plan in plans)


def test_same_seed_same_plan_other_seed_other_plan_and_threads_do_not_matter():
    rng = np.random.default_rng(2)
    problem, _ = turning_problem(rng)
    first = planner_for(EVERY_TERM, seed=7).plan(problem)
    again = planner_for(EVERY_TERM, seed=7).plan(problem)
    threaded = planner_for(EVERY_TERM, seed=7, num_threads=2).plan(problem)
    other = planner_for(EVERY_TERM, seed=8).plan(problem)
    np.testing.assert_array_equal(first.controls, again.controls)
    np.testing.assert_array_equal(first.controls, threaded.controls)
    assert not np.allclose(first.controls, other.controls)


def test_plans_respect_the_control_box_and_the_state_limits():
    rng = np.random.default_rng(3)
    problem, _ = turning_problem(rng)
    planner = planner_for(EVERY_TERM, noise_covariance=((400.0, 0.0), (0.0, 10.0)))  # noise far beyond the box
    bounds = VEHICLE.control_bounds
    for _ in range(5):
        plan = planner.plan(problem)
        assert np.all(plan.controls >= np.asarray(bounds.low)) and np.all(plan.controls <= np.asarray(bounds.high))
        assert np.all((plan.states[:, 3] >= 0) & (plan.states[:, 3] <= VEHICLE.max_speed_mps))
        assert np.all(np.abs(plan.states[:, 4]) <= VEHICLE.max_steer_rad)
        np.testing.assert_allclose(plan.states, bicycle_rollout(problem.state, plan.controls, DT, VEHICLE))
    assert np.any(np.abs(plan.controls) >= 0.99 * np.asarray(bounds.high))  # the plan reached the box's faces


def stopped_vehicle(x: float, horizon: int = HORIZON) -> PredictedVehicles:
    circles = np.broadcast_to(FOOTPRINT.circles(np.array([x, 0.0]), 0.0), (horizon, 1, 3, 2))
    return PredictedVehicles(circles, np.broadcast_to(0.05 * np.eye(2), (horizon, 1, 2, 2)), FOOTPRINT.radius_m)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_vehicle_stopped_ahead_in_the_lane_is_not_hit(seed):
    obstacle_x = 40.0
    states, _ = drive(
        planner_for(RoadCostConfig(), seed=seed),
        straight_road(),
        np.array([5.0, 0.0, 0.0, 6.0, 0.0]),
        120,
        others=stopped_vehicle(obstacle_x),
    )
    ego = FOOTPRINT.corners(states[:, :2], states[:, 2])
    obstacle = FOOTPRINT.corners(np.array([obstacle_x, 0.0]), 0.0)
    assert not np.any(box_overlap(ego, np.broadcast_to(obstacle, ego.shape)))
    # It stops behind it (it has no room to pass inside the lane) instead of standing far back.
    assert np.all(states[:, 0] < obstacle_x - VEHICLE.length_m)
    assert states[-1, 3] < 0.5 and states[-1, 0] > obstacle_x - VEHICLE.length_m - 10.0


def plan_kl(plan, prediction: Prediction) -> float:
    """Undiscounted sum of the per-step KL of the plan against the ego prediction (lambda = 1, gamma = 1)."""
    config = RoadCostConfig(predictability_weight=1.0, discount=1.0)
    problem = RoadPlanningProblem(
        plan.states[0], straight_road(), prediction, PredictedVehicles.none(HORIZON), FOOTPRINT
    )
    return float(road_cost_terms(plan.states, plan.controls, problem, config)["predictability"])


def test_predictability_weight_pulls_the_plan_toward_the_ego_prediction():
    # Predicted to slow to 3 m/s in the lane; without the KL the planner would keep its ~6.3 m/s.
    start = np.array([5.0, 0.0, 0.0, 6.0, 0.0])
    times = DT * np.arange(1, HORIZON + 1)
    distance = 6.0 * times - 0.5 * 1.5 * np.minimum(times, 2.0) ** 2
    prediction = Prediction.gaussian(
        np.stack((5.0 + distance, np.zeros(HORIZON)), axis=1), np.broadcast_to(0.5**2 * np.eye(2), (HORIZON, 2, 2))
    )
    problem = RoadPlanningProblem(start, straight_road(), prediction, PredictedVehicles.none(HORIZON), FOOTPRINT)
    for seed in (0, 1, 2):
        free = planner_for(RoadCostConfig(), seed=seed).plan(problem)
        pulled = planner_for(RoadCostConfig(predictability_weight=5.0), seed=seed).plan(problem)
        assert plan_kl(pulled, prediction) < 0.5 * plan_kl(free, prediction)
        assert pulled.states[-1, 0] < free.states[-1, 0]  # it slows, as predicted


def test_bad_input_is_rejected_naming_the_field():
    rng = np.random.default_rng(4)
    problem, state = turning_problem(rng)
    planner = planner_for(EVERY_TERM)
    with pytest.raises(ValueError, match="state: contains NaN"):
        RoadPlanningProblem(np.array([np.nan, 0, 0, 1, 0]), problem.reference, None, problem.others, FOOTPRINT)
    with pytest.raises(ValueError, match=r"state: expected a bicycle state of shape \(5,\)"):
        RoadPlanningProblem(state[:3], problem.reference, None, problem.others, FOOTPRINT)
    short = PredictedVehicles(problem.others.circles[:5], problem.others.covariances[:5], FOOTPRINT.radius_m)
    with pytest.raises(ValueError, match="others: predicted over 5 steps, the plan needs 20"):
        planner.plan(replace(problem, others=short))
    means = problem.ego_prediction.means[:, 0]
    covariances = problem.ego_prediction.covariances[:, 0]
    two_modes = Prediction(
        np.full((HORIZON, 2), 0.5), np.stack((means, means + 1.0), axis=1), np.stack((covariances, covariances), axis=1)
    )
    with pytest.raises(ValueError, match="ego_prediction: expected one Gaussian over >= 20 steps, got 2 modes"):
        planner.plan(replace(problem, ego_prediction=two_modes))
    with pytest.raises(ValueError, match="ego_prediction: expected one Gaussian over >= 20 steps, got 1 modes over 5"):
        planner.plan(replace(problem, ego_prediction=Prediction.gaussian(means[:5], covariances[:5])))
    with pytest.raises(ValueError, match="unknown MPPI option"):
        planner_for(EVERY_TERM, samples=10)
    with pytest.raises(KeyError, match=r"unknown planner\(s\) nope; valid planners: .*mppi"):
        make_planner("nope", RoadPlannerSpec(cost=EVERY_TERM))


def test_warm_start_shifts_by_one_step_and_repeats_the_last_control():
    rng = np.random.default_rng(5)
    problem, _ = turning_problem(rng)
    planner = planner_for(EVERY_TERM)
    plan = planner.plan(problem)
    np.testing.assert_array_equal(planner.nominal_controls, np.concatenate((plan.controls[1:], plan.controls[-1:])))
    # The logged rollouts: the 16 heaviest samples, heaviest first, each starting at the current state.
    assert plan.rollouts.shape == (16, HORIZON + 1, 5)
    np.testing.assert_array_equal(plan.rollouts[:, 0], np.broadcast_to(problem.state, (16, 5)))
    assert np.all(np.diff(plan.rollout_weights) <= 0) and plan.rollout_weights.sum() <= 1.0 + 1e-12


@pytest.mark.parametrize("other_circle_count", [1, 5])
def test_kernel_parity_holds_for_other_footprints_than_the_planners_vehicle(other_circle_count):
    """The ego's box (a narrower, shorter car) and the others' circle count come from the problem,
    not from the planner's vehicle: the kernel must read them there, as the evaluator does."""
    rng = np.random.default_rng(7)
    problem, state = turning_problem(rng)
    small = Footprint(3.6, 1.2, count=2)
    others_footprint = Footprint(5.0, 2.0, count=other_circle_count)
    times = DT * np.arange(1, HORIZON + 1)
    centre, yaw = problem.reference.path.pose_at(52.0 + 4.0 * times)
    circles = others_footprint.circles(centre, yaw)[:, None]  # (H, 1, C, 2)
    covariances = ((0.2 + 0.3 * times) ** 2)[:, None, None, None] * np.eye(2)
    others = PredictedVehicles(circles, covariances, others_footprint.radius_m)
    problem = replace(problem, footprint=small, others=others)
    controls = sampled_controls(rng, 200)
    costs, _ = kernel_costs(planner_for(EVERY_TERM), problem, controls)
    states = bicycle_rollout(state, controls, DT, VEHICLE)
    terms = road_cost_terms(states, controls, problem, EVERY_TERM)
    assert np.mean(terms["collision"] > 1e-3) > 0.3 and np.mean(terms["boundary"] > 0) > 0.3
    np.testing.assert_allclose(costs, sum(terms.values()), rtol=1e-9)


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs at least two cores to compare thread counts")
def test_the_thread_count_does_not_change_the_kernel_or_the_plan():
    """The kernel's samples are split into fixed blocks: 1, 2 or all threads give the same numbers."""
    rng = np.random.default_rng(8)
    problem, _ = turning_problem(rng)
    controls = sampled_controls(rng, 400)
    planner = planner_for(EVERY_TERM)
    outputs = []
    for threads in (1, 2, numba.config.NUMBA_NUM_THREADS):
        with kernel_threads(threads):
            outputs.append(kernel_costs(planner, problem, controls))
    for costs, states in outputs[1:]:
        np.testing.assert_array_equal(costs, outputs[0][0])
        np.testing.assert_array_equal(states, outputs[0][1])
    plans = [planner_for(EVERY_TERM, seed=3, num_threads=threads).plan(problem) for threads in (1, 2, None)]
    for plan in plans[1:]:
        np.testing.assert_array_equal(plan.controls, plans[0].controls)
        np.testing.assert_array_equal(plan.rollouts, plans[0].rollouts)


def _block_projection(x, y, vertices, arc_lengths, window, segment):
    """``_follow_on_path_block`` on copies of the inputs: ``(s, d, segment)``, each ``(count,)``.

    Called from Python, not through a test-local ``@numba.njit`` wrapper: the kernel's functions are
    ``cache=True``, so this loads their compiled code from the kernel's cache instead of compiling the
    (inlined) search again in every test run (about 9 s of CPU for the two wrappers this replaced).
    """
    s, d = np.empty(x.shape[0]), np.empty(x.shape[0])
    segment = segment.copy()
    segments = _segment_tables(vertices, arc_lengths)
    _follow_on_path_block(x.copy(), y.copy(), vertices, arc_lengths, segments, window, segment, s, d)
    return s, d, segment


def _one_by_one(x, y, vertices, arc_lengths, window, segment):
    """The scalar ``follow_on_path`` point by point (the oracle): ``(s, d, segment)``, each ``(count,)``."""
    s, d, best = np.empty(x.shape[0]), np.empty(x.shape[0]), np.empty(x.shape[0], dtype=np.int64)
    for m in range(x.shape[0]):
        s[m], d[m], best[m] = follow_on_path(x[m], y[m], vertices, arc_lengths, segment[m], window)
    return s, d, best


@pytest.mark.parametrize("window", [2, 5, 6, 9])
def test_the_block_projection_equals_follow_on_path_bit_for_bit(window):
    """The kernel's vectorised window search (with its fallback at the window's edges) against the scalar one,
    from every segment of the turning path, for points on and off the road, ahead of and behind the segment.
    Windows of up to 6 (8 segments) take the eight-at-once search away from the path's end, wider ones
    the scalar loop; the default road settings' window is 5."""
    path = make_road_scenario("t-junction").references[1].path
    vertices, arc = path.vertices, path.arc_lengths
    rng = np.random.default_rng(9)
    count = 4000
    segment = rng.integers(0, vertices.shape[0] - 1, count)
    along = arc[segment] + rng.uniform(-3.0, 6.0, count)
    centre, yaw = path.pose_at(np.clip(along, 0.0, arc[-1]))
    lateral = rng.normal(0.0, 3.0, count)
    x, y = centre[:, 0] - lateral * np.sin(yaw), centre[:, 1] + lateral * np.cos(yaw)
    block = _block_projection(x, y, vertices, arc, window, segment)
    scalar = _one_by_one(x, y, vertices, arc, window, segment)
    for ours, theirs in zip(block, scalar):
        np.testing.assert_array_equal(ours, theirs)
    moved = np.abs(block[2] - segment)
    assert np.any(moved > window) and np.any(block[2] < segment - 1)  # both fallbacks were exercised


def test_the_per_path_inputs_kept_between_steps_follow_a_new_path_and_cost():
    """``_kernel_inputs`` keeps the path's arrays and the weights between steps: planning on another path,
    or with another cost config, gives exactly what a fresh planner gives."""
    rng = np.random.default_rng(4)
    problem, _ = turning_problem(rng)
    references = make_road_scenario("t-junction").references
    other_path = replace(
        problem, reference=references[0], state=np.array([*references[0].path.vertices[40], 0.0, 6.0, 0.0])
    )
    planner = planner_for(EVERY_TERM, seed=3)
    planner.plan(problem)
    planner.reset()
    moved = planner.plan(other_path)
    fresh = planner_for(EVERY_TERM, seed=3).plan(other_path)
    np.testing.assert_array_equal(moved.controls, fresh.controls)
    assert moved.cost_breakdown == fresh.cost_breakdown
    reweighted = replace(EVERY_TERM, lateral_weight=EVERY_TERM.lateral_weight + 1.0)
    planner.cost = reweighted
    planner.reset()
    assert planner._kernel_inputs(other_path).lateral_weight == reweighted.lateral_weight


# --- the kernel's second outputs: logged rollouts re-rolled, the plan's breakdown compiled (issue 16) ------


def test_logged_rollouts_are_the_kernels_states_to_the_bit_and_storing_none_changes_no_cost():
    """``road_logged_rollouts`` re-rolls chosen samples one by one; the kernel's block loops must give
    the same bits. Oracle: the kernel's own stored states (and, within rounding, ``bicycle_rollout``)."""
    rng = np.random.default_rng(11)
    problem, state = turning_problem(rng)
    controls = sampled_controls(rng, 400)
    # A short car turning hard: some steps turn by more than the series rotation's 0.5 rad, so the exact
    # cos/sin fallback is exercised (the default car turns by at most 0.31 rad a step).
    vehicle = BicycleParameters(front_axle_m=0.6, rear_axle_m=0.6, max_steer_rad=0.9)
    controls[::7, :, 1] = vehicle.control_bounds.high[1]
    problem = replace(problem, state=np.array([*state[:3], 8.0, 0.55]))
    spec = RoadPlannerSpec(cost=EVERY_TERM, vehicle=vehicle, horizon_steps=HORIZON, dt_s=DT, seed=0)
    planner = make_planner("mppi", spec)
    inputs = planner._kernel_inputs(problem)
    kernel_controls = np.ascontiguousarray(controls.transpose(1, 2, 0))
    costs, states = np.empty(400), np.empty((400, HORIZON, 5))
    road_rollout_costs(inputs, kernel_controls, costs, states)
    turn = np.diff(states[:, :, 2], axis=1, prepend=problem.state[2])
    assert np.any(np.abs(turn) > 0.5) and np.any(np.abs(turn) <= 0.5)
    unstored = np.empty(400)
    road_rollout_costs(inputs, kernel_controls, unstored, np.empty((0, HORIZON, 5)))
    np.testing.assert_array_equal(unstored, costs)
    order = np.array([0, 399, 7, 3, 200, 101, 14])
    logged = np.empty((len(order), HORIZON + 1, 5))
    road_logged_rollouts(inputs.state, inputs.dt_s, inputs.parameters, kernel_controls, order, logged)
    np.testing.assert_array_equal(logged[:, 0], np.broadcast_to(problem.state, (len(order), 5)))
    np.testing.assert_array_equal(logged[:, 1:], states[order])
    exact = bicycle_rollout(problem.state, controls[order], DT, vehicle)
    np.testing.assert_allclose(logged, exact, rtol=0, atol=1e-9)


def test_the_three_circle_collision_loop_equals_the_general_one_to_the_bit():
    """Three circles a side take their own loop. Oracle: the general loop on the same circles plus a
    repeated one (a fourth circle equal to the third), whose smallest quadratic form is the same number."""
    rng = np.random.default_rng(12)
    problem, _ = turning_problem(rng)
    circles = problem.others.circles
    repeated = replace(
        problem,
        others=PredictedVehicles(
            np.concatenate((circles, circles[:, :, -1:]), axis=2), problem.others.covariances, problem.others.radius_m
        ),
    )
    controls = sampled_controls(rng, 400)
    planner = planner_for(EVERY_TERM)
    three, _ = kernel_costs(planner, problem, controls)
    general, _ = kernel_costs(planner, repeated, controls)
    np.testing.assert_array_equal(three, general)
    # And the collision term is active: without the others the costs differ.
    alone, _ = kernel_costs(planner, replace(problem, others=PredictedVehicles.none(HORIZON)), controls)
    assert np.mean(np.abs(three - alone) > 1e-3) > 0.3


def _compiled_terms(planner, problem, states, controls, cost=None):
    tables = RoadCostTables.build(problem, cost or planner.cost, HORIZON)
    terms = np.empty(len(PLAN_TERM_NAMES))
    road_plan_terms(planner._kernel_inputs(problem, tables), states, controls, terms)
    return dict(zip(PLAN_TERM_NAMES, terms))


@pytest.mark.parametrize("case", ["every term", "kl off", "no others", "other footprints"])
def test_the_compiled_plan_breakdown_equals_the_numpy_evaluator(case):
    """``road_plan_terms`` (the plan's breakdown) against ``road_cost_terms``, term by term, on plans
    where every term is active (both lane edges, the collision, the KL), to rounding."""
    rng = np.random.default_rng(13)
    problem, state = turning_problem(rng)
    cost = EVERY_TERM
    if case == "kl off":
        cost = replace(EVERY_TERM, predictability_weight=0.0)
    elif case == "no others":
        problem = replace(problem, others=PredictedVehicles.none(HORIZON))
    elif case == "other footprints":
        others_footprint = Footprint(5.0, 2.0, count=4)
        times = DT * np.arange(1, HORIZON + 1)
        centre, yaw = problem.reference.path.pose_at(52.0 + 4.0 * times)
        covariances = ((0.2 + 0.3 * times) ** 2)[:, None, None, None] * np.eye(2)
        others = PredictedVehicles(
            others_footprint.circles(centre, yaw)[:, None], covariances, others_footprint.radius_m
        )
        problem = replace(problem, footprint=Footprint(3.6, 1.2, count=2), others=others)
    planner = planner_for(cost)
    controls = sampled_controls(rng, 60)
    states = bicycle_rollout(state, controls, DT, VEHICLE)
    expected = road_cost_terms(states, controls, problem, cost)
    assert tuple(expected) == PLAN_TERM_NAMES
    active = {name for name in PLAN_TERM_NAMES if np.mean(expected[name] != 0) > 0.5}
    wanted = set(PLAN_TERM_NAMES) - ({"predictability"} if case == "kl off" else set())
    wanted -= {"collision"} if case == "no others" else set()
    assert active == wanted
    for m in range(len(controls)):
        ours = _compiled_terms(planner, problem, states[m], np.ascontiguousarray(controls[m]), cost)
        for name in PLAN_TERM_NAMES:
            np.testing.assert_allclose(ours[name], expected[name][m], rtol=1e-12, atol=1e-12, err_msg=name)


def test_the_plans_states_breakdown_and_logged_rollouts_come_from_one_call_as_before():
    """``road_plan_outputs``: the plan's states are ``bicycle_rollout``'s to the bit, its breakdown the
    evaluator's to rounding, and a non-finite plan is reported (the planner then uses the evaluator)."""
    rng = np.random.default_rng(14)
    problem, _ = turning_problem(rng)
    planner = planner_for(EVERY_TERM, seed=5)
    for _ in range(3):
        plan = planner.plan(problem)
        np.testing.assert_array_equal(plan.states, bicycle_rollout(problem.state, plan.controls, DT, VEHICLE))
        expected = road_cost_terms(plan.states, plan.controls, problem, EVERY_TERM)
        assert tuple(plan.cost_breakdown) == tuple(expected)
        for name, value in expected.items():
            np.testing.assert_allclose(plan.cost_breakdown[name], value, rtol=1e-12, atol=1e-12, err_msg=name)
    inputs = planner._kernel_inputs(problem)
    controls = plan.controls.copy()
    controls[3, 0] = np.nan
    states, terms = np.empty((HORIZON + 1, 5)), np.full(len(PLAN_TERM_NAMES), -1.0)
    logged = np.empty((2, HORIZON + 1, 5))
    order = np.array([5, 9])
    assert not road_plan_outputs(inputs, controls, planner._controls, order, states, terms, logged)
    np.testing.assert_array_equal(terms, -1.0)  # untouched: the caller falls back to the evaluator
    assert np.isnan(states[4:, 3]).all() and np.isfinite(states[:4]).all()  # the speed from step 4 on
    expected = np.empty_like(logged)
    road_logged_rollouts(inputs.state, inputs.dt_s, inputs.parameters, planner._controls, order, expected)
    np.testing.assert_array_equal(logged, expected)


def test_the_compiled_choice_of_logged_samples_is_heaviest_or_declines_on_ties():
    """``_heaviest_distinct`` against ``planners.mppi.planner.heaviest``: equal whenever it accepts, and
    it accepts exactly when the ``count + 1`` largest weights are distinct (a tie there leaves the
    choice to numpy's selection: the planner then calls ``heaviest``)."""
    rng = np.random.default_rng(3)
    for trial in range(300):
        size = int(rng.integers(1, 60))
        weights = rng.random(size)
        if trial % 3 == 1:  # coarse values: ties everywhere, at the cut and inside
            weights = np.round(weights * 8) / 8
        if trial % 3 == 2:  # mostly underflowed to 0, as a peaked softmax gives
            weights[rng.random(size) < 0.8] = 0.0
        count = int(rng.integers(0, size + 1))
        order = np.empty(count, dtype=np.int64)
        accepted = _heaviest_distinct(weights, count, order)
        largest = np.sort(weights)[::-1][: count + 1]
        distinct = count == 0 or (count < size and bool(np.all(largest[:-1] > largest[1:])))
        assert accepted == distinct
        if accepted and count:
            np.testing.assert_array_equal(order, heaviest(weights, count))


def test_plans_log_the_heaviest_samples_whichever_way_they_were_chosen():
    """The plan's logged rollouts and weights are those of ``heaviest`` of the last iteration's weights,
    and equal ``road_logged_rollouts`` of them: chosen in the compiled call, and by the fallback when
    the heaviest weights tie (weights set by hand, then the plan's outputs built from them)."""
    reference = make_road_scenario("t-junction").references[1]
    position, heading = reference.path.pose_at(np.array(40.0))
    state = np.array([*position, float(heading), 5.0, 0.0])
    problem = RoadPlanningProblem(state, reference, None, PredictedVehicles.none(HORIZON), FOOTPRINT)
    planner = planner_for(RoadCostConfig(), seed=1)
    count = planner.config.num_logged_rollouts

    def check(plan):
        order = heaviest(planner._weights, count)
        np.testing.assert_array_equal(plan.rollout_weights, planner._weights[order])
        expected = np.empty_like(plan.rollouts)
        road_logged_rollouts(state, DT, VEHICLE.as_array(), planner._controls, order, expected)
        np.testing.assert_array_equal(plan.rollouts, expected)

    for _ in range(3):
        weights_before = planner._weights.copy()
        check(planner.plan(problem))
        assert not np.array_equal(weights_before, planner._weights)
    tables = RoadCostTables.build(problem, planner.cost, HORIZON)
    inputs = planner._kernel_inputs(problem, tables)
    planner._weights[:] = np.round(planner._weights * 50) / 50  # ties among the heaviest
    assert not _heaviest_distinct(planner._weights, count, np.empty(count, dtype=np.int64))
    check(planner._finished_plan(problem, 0.0, planner.cost, tables, inputs, 0, 1, True, 1.0))


def test_the_collision_exponentials_the_kernel_skips_are_exactly_zero():
    """The kernel skips ``exp(-q / 2)`` beyond ``_EXP_ZERO_QUADRATIC``: there it is exactly +0 (checked
    densely from the threshold on, and at the far end), so a vehicle that far changes no cost by a bit
    (the costs equal those without it), while one at the threshold's near side still counts."""
    beyond = np.concatenate(
        (_EXP_ZERO_QUADRATIC + np.linspace(0.0, 200.0, 200_001), np.geomspace(1.6e3, 1e300, 1001), [np.inf])
    )
    values = np.array([math.exp(-0.5 * q) for q in beyond])
    assert np.all(values == 0.0) and not np.any(np.signbit(values))
    assert math.exp(-0.5 * 1480.0) > 0.0  # the threshold is at the edge, not far inside the zeros
    rng = np.random.default_rng(21)
    problem, _ = turning_problem(rng, others_count=1)
    controls = sampled_controls(rng, 64)
    planner = planner_for(EVERY_TERM)
    alone = replace(problem, others=PredictedVehicles.none(HORIZON))
    baseline, _ = kernel_costs(planner, alone, controls)
    covariances = np.broadcast_to(0.5 * np.eye(2), (HORIZON, 1, 2, 2)).copy()
    for shift_m, counts in ((2000.0, False), (0.0, True)):  # q about 2e6 (skipped), or overlapping
        moved = PredictedVehicles(problem.others.circles + np.array([shift_m, 0.0]), covariances, 1.0)
        costs, _ = kernel_costs(planner, replace(problem, others=moved), controls)
        assert np.array_equal(costs, baseline) != counts


def _cost_bits(cost: float) -> np.int64:
    return np.array([cost]).view(np.int64)[0]


def test_the_collision_exponentials_skipped_below_the_cost_spacing_change_no_cost():
    """``_exp_skip_limit``: past it, ``cost + scale * exp(-q / 2)`` is exactly ``cost`` (so the kernel's
    skip changes no bit), for costs of every sign and binade, at and just past powers of two (where the
    spacing towards zero halves) and just below the next; not vacuous: 16 times that term (``q`` smaller
    by ``8 ln 2``) changes every cost. A zero, subnormal, infinite or NaN cost gets the underflow bound."""
    rng = np.random.default_rng(5)
    exponents = np.arange(-1000, 1001, 23)
    checked = 0
    for exponent in exponents:
        for mantissa in (1.0, 1.0 + 2.0**-52, 1.5, 2.0 - 2.0**-52, float(rng.uniform(1.0, 2.0))):
            for sign in (1.0, -1.0):
                cost = sign * math.ldexp(mantissa, int(exponent))
                for scale in (1e-6, 0.37, 1.0, 20.0, 3e4):
                    limit = _exp_skip_limit(_cost_bits(cost), _exp_skip_base(scale))
                    if limit == _EXP_ZERO_QUADRATIC:
                        continue  # the underflow bound (exp is +0 there: the test above)
                    assert limit <= 1400.0  # e^(-q/2) normal
                    for q in (limit, math.nextafter(limit, math.inf), limit + 1e-3, limit + 3.0):
                        term = scale * math.exp(-0.5 * q)
                        assert cost + term == cost, (cost, scale, q)
                    larger = scale * math.exp(-0.5 * (limit - 8.0 * math.log(2.0)))
                    assert cost + larger != cost, (cost, scale, limit)
                    checked += 1
    assert checked > 2000
    for special in (0.0, 5e-324, 2.0**-1030, math.inf, -math.inf, math.nan):
        assert _exp_skip_limit(_cost_bits(special), _exp_skip_base(1.0)) == _EXP_ZERO_QUADRATIC
    # A zero weight skips every finite q: the term is +0 and a cost is never -0.
    assert _exp_skip_limit(_cost_bits(1.0), _exp_skip_base(0.0)) == -math.inf


def test_the_shared_compiled_functions_get_the_kernels_argument_types(monkeypatch):
    """numba compiles a function once per argument types (the writeable flag and the layout included):
    ``project`` (the evaluator's projection) must hand ``project_points_pruned`` the types of the plan
    breakdown's call in ``road_plan_terms`` (fresh C-contiguous points and outputs, the planner's
    read-only path arrays), and ``bicycle_rollout`` must hand ``bicycle_advance`` the planner's read-only
    parameters, as ``road_plan_outputs`` does; else each compiles a second time on a fresh clone. The
    callers' arguments are recorded here, whatever the caller's own arrays (writeable, strided)."""
    from pa_compare.compiled import projection, rollouts

    seen = {"project": [], "rollout": []}
    original_project, original_loop = projection.project_points_pruned, rollouts._bicycle_rollout_loop

    def recorded(name, original):
        def call(*args):
            seen[name].append(tuple(numba.typeof(value) for value in args))
            return original(*args)

        return call

    monkeypatch.setattr(projection, "project_points_pruned", recorded("project", original_project))
    monkeypatch.setattr(rollouts, "_bicycle_rollout_loop", recorded("rollout", original_loop))
    problem, _ = turning_problem(np.random.default_rng(3))
    planner = planner_for(EVERY_TERM)
    inputs = planner._kernel_inputs(problem)
    path = problem.reference.path
    states = bicycle_rollout(problem.state, np.zeros((HORIZON, 2)), DT, VEHICLE)
    writeable_vertices, writeable_lengths = path.vertices.copy(), path.arc_lengths.copy()
    for points in (states[:, :2], np.ascontiguousarray(states[:, :2])):
        projection.project(points, path.vertices, path.arc_lengths)
        projection.project(points, writeable_vertices, writeable_lengths)
    fresh_points, fresh_out = numba.typeof(np.empty((HORIZON + 1, 2))), numba.typeof(np.empty(HORIZON + 1))
    kernel_call = (fresh_points, numba.typeof(inputs.vertices), numba.typeof(inputs.arc_lengths), fresh_out, fresh_out)
    assert seen["project"] and set(seen["project"]) == {kernel_call}
    assert seen["rollout"] and {types[3] for types in seen["rollout"]} == {numba.typeof(inputs.parameters)}
