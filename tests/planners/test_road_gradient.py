"""The road gradient and convex planners (``casadi_mpc`` and ``convex_qp`` on ``bicycle_road``).

- Oracle: a convex road instance with a known optimum (a straight lane, a Gaussian prediction of
  the ego along it, no other vehicle). Starting on the centre line and aligned with it, the optimum
  keeps the steering at 0, so the bicycle's positions are linear in the accelerations and the cost
  (progress, speed, Gaussian KL) is a strictly convex quadratic in them: solved here by a linear
  system. IPOPT and the QP reach it to relative 1e-5; seeded MPPI comes within 2%.
- Faults: a solver failure inside a road episode is reported in the plan's status, the vehicle
  executes its shifted previous plan, and the episode goes on (``planner_failures`` counts it).
- Registration: both planners solve ``bicycle_road``; unknown options raise.
"""

from __future__ import annotations

import numpy as np
import pytest

from pa_compare.compiled.rollouts import bicycle_rollout
from pa_compare.core.dynamics import BicycleParameters
from pa_compare.core.horizon import shift_one_step
from pa_compare.core.roads import Polyline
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
from pa_compare.families.road.closed_loop import simulate_road
from pa_compare.families.road.episode import make_vehicle_planners
from pa_compare.families.road.metrics import planner_failures
from pa_compare.families.road.scenario import t_junction
from pa_compare.planning.interface import ProblemKind, RoadPlannerSpec
from pa_compare.planning.registry import make_planner, planners_for
from planners.convex_qp.road import bicycle_jacobians

HORIZON = 20
DT = 0.1
VEHICLE = BicycleParameters()


def straight_lane_problem() -> tuple[RoadPlanningProblem, RoadPlannerSpec]:
    path = Polyline(np.array([[0.0, 0.0], [300.0, 0.0]])).resampled(0.5)
    count = len(path.vertices)
    reference = ReferencePath(path, np.full(count, 1.75), np.full(count, 1.75), 0.5)
    steps = np.arange(1, HORIZON + 1)
    # The prediction drives at 5 m/s with a small surge, so the optimum is at no bound.
    means = np.column_stack((20.0 + 5.0 * DT * steps + 0.3 * np.sin(steps / 3.0), np.zeros(HORIZON)))
    prediction = Prediction.gaussian(means, np.broadcast_to(np.diag([0.3, 0.2]), (HORIZON, 2, 2)))
    footprint = Footprint.of(VEHICLE)
    problem = RoadPlanningProblem(
        np.array([20.0, 0.0, 0.0, 4.0, 0.0]), reference, prediction, PredictedVehicles.none(HORIZON), footprint
    )
    cost = RoadCostConfig(predictability_weight=2.5, acceleration_weight=0.02)
    return problem, RoadPlannerSpec(cost=cost, vehicle=VEHICLE, horizon_steps=HORIZON, dt_s=DT, seed=3)


def known_optimum(problem: RoadPlanningProblem, cost: RoadCostConfig) -> tuple[np.ndarray, float]:
    """The accelerations minimising the straight-line cost (steering 0), by a linear solve, and the cost."""
    tables = RoadCostTables.build(problem, cost, HORIZON)
    x0, v0 = problem.state[0], problem.state[3]
    lower = DT * np.tril(np.ones((HORIZON, HORIZON)))
    # v_k = v0 + dt sum_{j<k} a_j (k = 1..H); x_k = x0 + dt sum_{j<k} v_j (v_0 = v0).
    speed_map = lower  # dv_{1..H} / da
    position_map = DT * np.tril(np.ones((HORIZON, HORIZON))) @ np.vstack((np.zeros(HORIZON), speed_map[:-1]))
    speed_offset = np.full(HORIZON, v0)
    position_offset = x0 + DT * v0 * np.arange(1, HORIZON + 1)
    kl = tables.kl_step_weights * tables.kl_precisions[:, 0, 0]
    hessian = (
        2.0 * cost.speed_weight * speed_map.T @ speed_map
        + position_map.T @ (kl[:, None] * position_map)
        + 2.0 * cost.acceleration_weight * np.eye(HORIZON)
    )
    gradient = (
        -cost.progress_weight * position_map[-1]
        + 2.0 * cost.speed_weight * speed_map.T @ (speed_offset - cost.target_speed_mps)
        + position_map.T @ (kl * (position_offset - tables.kl_means[:, 0]))
    )
    acceleration = np.linalg.solve(hessian, -gradient)
    controls = np.column_stack((acceleration, np.zeros(HORIZON)))
    states = bicycle_rollout(problem.state, controls, DT, VEHICLE)
    assert np.all(np.abs(acceleration) < VEHICLE.max_acceleration_mps2) and np.all(states[:, 3] > 0.0)
    return controls, float(sum(road_cost_terms(states, controls, problem, cost).values()))


@pytest.fixture(scope="module")
def oracle():
    problem, spec = straight_lane_problem()
    controls, optimum = known_optimum(problem, spec.cost)
    return problem, spec, controls, optimum


def precise(name: str, spec: RoadPlannerSpec, solver: str | None = None):
    if name == "casadi_mpc":
        return make_planner(
            name, spec, tolerance=1e-11, acceptable_tolerance=1e-11, max_iterations=500, solver=solver or "fatrop"
        )
    return make_planner(
        name,
        spec,
        first_step_iterations=100,
        convergence_tolerance=1e-12,
        model_decrease_tolerance=1e-14,
        osqp_tolerance=1e-10,
        osqp_max_iterations=50_000,
        proximal_weight=1e-6,
    )


def test_the_known_optimum_is_a_stationary_point_of_the_road_cost(oracle):
    problem, spec, controls, optimum = oracle
    rng = np.random.default_rng(0)
    for _ in range(20):  # a convex quadratic along the straight line: every perturbation costs more
        perturbed = controls + np.column_stack((rng.normal(0, 0.05, HORIZON), np.zeros(HORIZON)))
        states = bicycle_rollout(problem.state, perturbed, DT, VEHICLE)
        assert sum(road_cost_terms(states, perturbed, problem, spec.cost).values()) > optimum


@pytest.mark.parametrize(("name", "solver"), [("casadi_mpc", "fatrop"), ("casadi_mpc", "ipopt"), ("convex_qp", None)])
def test_the_nlp_and_the_qp_reach_the_known_optimum(oracle, name, solver):
    problem, spec, controls, optimum = oracle
    plan = precise(name, spec, solver).plan(problem)
    assert plan.status == "ok"
    assert plan.total_cost == pytest.approx(optimum, rel=1e-5)
    np.testing.assert_allclose(plan.controls, controls, atol=2e-3)


def test_the_nlp_and_the_qp_agree_with_each_other(oracle):
    problem, spec, _, _ = oracle
    costs = [precise(name, spec).plan(problem).total_cost for name in ("casadi_mpc", "convex_qp")]
    assert costs[0] == pytest.approx(costs[1], rel=1e-5)


def test_seeded_mppi_comes_within_two_percent(oracle):
    problem, spec, _, optimum = oracle
    plan = make_planner("mppi", spec, warmup_iterations=30).plan(problem)
    assert plan.total_cost >= optimum - 1e-9 * abs(optimum)
    assert plan.total_cost - optimum <= 0.02 * abs(optimum)


# --- faults ---------------------------------------------------------------------------------------

FAILING_STEP = 4


def inject_failure(planner, name: str, failing_call: int) -> None:
    """Make ``planner``'s solver fail at its ``failing_call``-th ``plan`` call (0-based), as IPOPT / OSQP report it."""
    calls = {"plan": -1}
    original_plan = planner.plan

    def plan(problem):
        calls["plan"] += 1
        return original_plan(problem)

    if name == "casadi_mpc":
        original = planner._solve

        def solve(*args):
            if calls["plan"] == failing_call:
                return "failed: IPOPT Infeasible_Problem_Detected", None, None
            return original(*args)

        planner._solve = solve
    else:
        original = planner._step

        def solve(*args):
            if calls["plan"] == failing_call:
                return None, "primal infeasible", 0.0
            return original(*args)

        planner._step = solve
    planner.plan = plan


@pytest.mark.parametrize("name", ["casadi_mpc", "convex_qp"])
def test_a_solver_failure_in_a_road_episode_executes_the_shifted_previous_plan(name):
    scenario = t_junction(max_time_s=1.0)
    planners = make_vehicle_planners(scenario, name, 2.5, 0)
    inject_failure(planners[1], name, FAILING_STEP)
    plans = []
    log = simulate_road(
        scenario, planners, scenario.initial_states(0), on_step=lambda step, joint, predictions, p: plans.append(p)
    )
    assert len(log.states) == scenario.num_steps + 1  # the run went on
    statuses = [row[1] for row in log.plan_statuses]
    assert statuses[FAILING_STEP].startswith("failed: ")
    assert all(status == "ok" for step, status in enumerate(statuses) if step != FAILING_STEP)
    assert all(row[0] == "ok" for row in log.plan_statuses)
    assert planner_failures(log) == 1
    failed, previous = plans[FAILING_STEP][1], plans[FAILING_STEP - 1][1]
    np.testing.assert_allclose(failed.controls, shift_one_step(previous.controls), atol=1e-12)
    np.testing.assert_allclose(log.controls[FAILING_STEP, 1], previous.controls[1], atol=1e-12)
    assert np.all(np.isfinite(failed.states)) and np.isfinite(failed.total_cost)
    # The next step solves again, warm from what was executed.
    assert plans[FAILING_STEP + 1][1].status == "ok"


@pytest.mark.parametrize(
    ("solver", "status"),
    [
        ("ipopt", "failed: IPOPT Maximum_Iterations_Exceeded"),
        ("fatrop", "failed: fatrop return code 1; IPOPT Maximum_Iterations_Exceeded"),  # its IPOPT retry too
    ],
)
def test_a_real_nlp_failure_is_reported_and_the_cold_guess_executed(solver, status):
    problem, spec = straight_lane_problem()
    plan = make_planner("casadi_mpc", spec, max_iterations=1, solver=solver).plan(problem)
    assert plan.status == status
    np.testing.assert_array_equal(plan.controls, np.zeros((HORIZON, 2)))  # no previous plan: hold speed


def test_a_real_osqp_failure_is_reported_and_the_cold_guess_executed():
    problem, spec = straight_lane_problem()
    plan = make_planner("convex_qp", spec, osqp_max_iterations=1).plan(problem)
    assert plan.status.startswith("failed: OSQP")
    np.testing.assert_array_equal(plan.controls, np.zeros((HORIZON, 2)))


def test_the_qp_linearisation_is_the_rollout_jacobian():
    rng = np.random.default_rng(4)
    state = np.array([1.0, 2.0, 0.3, 5.0, 0.1])
    controls = rng.normal(0.0, [1.0, 0.1], (HORIZON, 2))
    jacobians = bicycle_jacobians(bicycle_rollout(state, controls, DT, VEHICLE), DT, VEHICLE)
    step = 1e-6
    for column in range(2 * HORIZON):
        delta = np.zeros(2 * HORIZON)
        delta[column] = step
        delta = delta.reshape(2, HORIZON).T
        numeric = (
            bicycle_rollout(state, controls + delta, DT, VEHICLE)
            - bicycle_rollout(state, controls - delta, DT, VEHICLE)
        ) / (2 * step)
        np.testing.assert_allclose(jacobians[:, :, column], numeric, atol=1e-7)


# --- registration ---------------------------------------------------------------------------------


def test_both_planners_solve_roads():
    assert {"casadi_mpc", "convex_qp", "mppi"} <= set(planners_for(ProblemKind.BICYCLE_ROAD))


@pytest.mark.parametrize("name", ["casadi_mpc", "convex_qp"])
def test_unknown_road_options_raise_naming_the_valid_ones(name):
    _, spec = straight_lane_problem()
    with pytest.raises(ValueError, match="unknown .* option"):
        make_planner(name, spec, num_samples=3)


@pytest.mark.parametrize("name", ["casadi_mpc", "convex_qp"])
def test_plans_on_a_replayed_conflict_are_finite_and_within_the_limits(name):
    scenario = t_junction(max_time_s=1.5)
    planners = make_vehicle_planners(scenario, name, 5.0, 1)
    log = simulate_road(scenario, planners, scenario.initial_states(1))
    assert planner_failures(log) == 0
    assert np.all(np.isfinite(log.plan_states))
    assert np.all(log.plan_states[..., 3] >= 0.0) and np.all(log.plan_states[..., 3] <= VEHICLE.max_speed_mps)
    assert np.all(np.abs(log.controls[..., 1]) <= VEHICLE.max_steer_rate_radps + 1e-12)


def test_a_failed_fatrop_solve_is_retried_with_ipopt():
    problem, spec = straight_lane_problem()
    planner = make_planner("casadi_mpc", spec)
    original, solvers = planner._run, []

    def run(solver, arguments, nlp, name):
        solvers.append(name)
        if name == "fatrop":
            return "failed: fatrop return code 1", None, None
        return original(solver, arguments, nlp, name)

    planner._run = run
    plan = planner.plan(problem)
    assert plan.status == "ok"
    assert solvers[:2] == ["fatrop", "ipopt"]
    assert make_planner("casadi_mpc", spec, ipopt_fallback=False, max_iterations=1).plan(problem).status == (
        "failed: fatrop return code 1"
    )
