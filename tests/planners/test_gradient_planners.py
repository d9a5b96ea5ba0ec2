"""CasADi MPC and convex QP: bad input, failures with fallback, warm starts, obstacles, the QP's models."""

from dataclasses import replace

import numpy as np
import pytest

from pa_compare.compiled.rollouts import unicycle_rollout
from pa_compare.core.types import Obstacles, PlanningProblem, Prediction
from pa_compare.costs.unicycle import CostConfig, PredictabilityTables, smoothed_distance
from pa_compare.families.single_agent.closed_loop import simulate_single_agent
from pa_compare.families.single_agent.metrics import planner_failures
from pa_compare.families.single_agent.scenario import SingleAgentScenario
from pa_compare.planning.interface import PlannerSpec
from pa_compare.planning.registry import make_planner
from pa_compare.prediction.observer import GoalObserver
from planners.convex_qp.planner import ConvexQPPlanner, _position_jacobian

GRADIENT_PLANNERS = ["casadi_mpc", "convex_qp"]
SCENARIO = SingleAgentScenario()


def single_agent_problem(position=(0.0, 0.0), heading=0.0):
    prediction = GoalObserver(SCENARIO.observer_config()).predict(np.asarray(position, float))
    return PlanningProblem(np.array([*position, heading]), np.array(SCENARIO.goals[1]), prediction)


def spec(predictability_weight=10.0, **cost_changes):
    return replace(
        SCENARIO.planner_spec(predictability_weight, 0),
        cost=replace(SCENARIO.cost, predictability_weight=predictability_weight, **cost_changes),
    )


@pytest.mark.parametrize("name", GRADIENT_PLANNERS)
def test_bad_input_is_rejected_naming_the_field_before_any_solve(name):
    with pytest.raises(ValueError, match="horizon_steps"):
        make_planner(name, PlannerSpec(spec().cost, horizon_steps=0))
    with pytest.raises(ValueError, match="kl_method"):
        make_planner(name, spec(kl_method="monte_carlo"))
    with pytest.raises(ValueError, match="goal"):
        PlanningProblem(np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="covariances"):
        Prediction(np.ones((20, 1)), np.zeros((20, 1, 2)), np.broadcast_to(np.diag([1.0, -1.0]), (20, 1, 2, 2)))
    with pytest.raises(ValueError, match="valid"):
        make_planner(name, spec(), no_such_option=1)
    planner = make_planner(name, replace(spec(), horizon_steps=30))
    with pytest.raises(ValueError, match="ego_prediction"):  # the observer predicts 20 steps
        planner.plan(single_agent_problem())


@pytest.mark.parametrize(
    "name, options", [("casadi_mpc", {"max_iterations": 1}), ("convex_qp", {"osqp_max_iterations": 1})]
)
def test_a_failed_solve_is_reported_and_the_shifted_previous_plan_is_executed(name, options):
    planner = make_planner(name, spec())
    first = planner.plan(single_agent_problem())
    assert first.status == "ok"
    failing = make_planner(name, spec(), **options)
    failing._previous_controls = first.controls  # as if the previous step had solved
    problem = single_agent_problem(position=tuple(first.states[1, :2]), heading=first.states[1, 2])
    plan = failing.plan(problem)
    assert plan.status.startswith("failed")
    shifted = np.concatenate((first.controls[1:], first.controls[-1:]))
    np.testing.assert_allclose(plan.controls, shifted)
    np.testing.assert_allclose(plan.states, unicycle_rollout(problem.state, shifted, SCENARIO.dt_s))


@pytest.mark.parametrize(
    "name, options", [("casadi_mpc", {"max_iterations": 1}), ("convex_qp", {"osqp_max_iterations": 1})]
)
def test_the_closed_loop_goes_on_after_failures_and_counts_them(name, options):
    planner = make_planner(name, spec(), **options)
    log = simulate_single_agent(replace(SCENARIO, max_time_s=1.0), planner)
    assert log.num_steps == 5
    # Every solve is cut off, so every step falls back and is counted (an independent count).
    assert planner_failures(log) == 5
    assert all(status.startswith("failed") for status in log.plan_statuses)


def test_a_warm_started_solve_reaches_the_cold_solution():
    problem = single_agent_problem()
    warm = make_planner("casadi_mpc", spec(), tolerance=1e-10, acceptable_tolerance=1e-10)
    first = warm.plan(problem)
    next_problem = single_agent_problem(position=tuple(first.states[1, :2]), heading=first.states[1, 2])
    warm_plan = warm.plan(next_problem)
    cold_plan = make_planner("casadi_mpc", spec(), tolerance=1e-10, acceptable_tolerance=1e-10).plan(next_problem)
    assert warm_plan.status == cold_plan.status == "ok"
    assert warm_plan.total_cost == pytest.approx(cold_plan.total_cost, rel=1e-7)


@pytest.mark.parametrize("name", GRADIENT_PLANNERS)
def test_plans_keep_clear_of_an_obstacle_on_the_straight_line(name):
    horizon = 20
    centre = np.array([3.0, 0.0])
    obstacles = Obstacles(np.broadcast_to(centre, (horizon, 1, 2)), np.array([1.0]))
    # The goal lies beyond the horizon's reach: planned positions sitting on the goal put the
    # distance term's kink inside the NLP, which costs IPOPT hundreds of iterations (docs/design.md).
    problem = PlanningProblem(np.zeros(3), np.array([12.0, 0.2]), obstacles=obstacles)
    planner = make_planner(name, PlannerSpec(CostConfig(collision_weight=1000.0)))
    plan = planner.plan(problem)
    for _ in range(5):  # a few warm steps from the same state let the QP's linearisation settle
        plan = planner.plan(problem)
    assert plan.status == "ok"
    clearance = np.linalg.norm(plan.states[:, :2] - centre, axis=-1).min()
    assert clearance > 0.95
    assert plan.states[-1, 0] > 5.0  # it went around, not stopped short


@pytest.mark.parametrize("name", GRADIENT_PLANNERS)
def test_the_controls_respect_the_bounds_and_the_same_inputs_give_the_same_plan(name):
    plans = [make_planner(name, spec()).plan(single_agent_problem()) for _ in range(2)]
    low, high = np.asarray(SCENARIO.bounds.low), np.asarray(SCENARIO.bounds.high)
    assert np.all(plans[0].controls >= low) and np.all(plans[0].controls <= high)
    np.testing.assert_array_equal(plans[0].controls, plans[1].controls)


def test_the_qp_linearisation_matches_finite_differences_of_the_rollout():
    rng = np.random.default_rng(4)
    state = np.array([1.0, -2.0, 0.7])
    controls = np.column_stack((rng.uniform(0.2, 1.5, 8), rng.uniform(-1.0, 1.0, 8)))
    jacobian = _position_jacobian(unicycle_rollout(state, controls, 0.2), controls, 0.2)
    h = 1e-6
    for column in range(16):
        step = np.zeros(16)
        step[column] = h
        delta = np.stack((step[:8], step[8:]), axis=-1)
        difference = unicycle_rollout(state, controls + delta, 0.2) - unicycle_rollout(state, controls - delta, 0.2)
        np.testing.assert_allclose(jacobian[:, :, column], difference[1:, :2] / (2 * h), atol=1e-7)


@pytest.mark.parametrize("kl_method", ["variational", "weighted"])
def test_the_qp_position_model_bounds_the_exact_terms_and_touches_them_at_the_reference(kl_method):
    """Every convexified term is a majoriser: model - exact is >= 0 everywhere and 0 (with zero slope) at the reference."""
    problem = single_agent_problem(position=(4.0, 0.5), heading=0.1)
    cost = replace(SCENARIO.cost, predictability_weight=10.0, kl_method=kl_method)
    planner = ConvexQPPlanner(make_planner("convex_qp", PlannerSpec(cost)).config, cost)
    tables = PredictabilityTables.build(problem.ego_prediction, cost, 20)
    rng = np.random.default_rng(9)
    reference = problem.state[:2] + np.cumsum(rng.uniform(0.1, 0.3, size=(20, 2)), axis=0)
    hessians, gradients = planner._position_quadratics(problem, reference, tables)
    steps = np.arange(1, 21)

    def exact(positions):  # goal + predictability per step, (..., 20, 2) -> (..., 20)
        goal = cost.goal_weight * smoothed_distance(positions - problem.goal, cost.goal_smoothing_m)
        return goal + cost.predictability_weight * cost.discount**steps * tables.per_step_kl(positions, kl_method)

    def model(positions):
        return 0.5 * np.einsum("...hi,hij,...hj->...h", positions, hessians, positions) + np.einsum(
            "hi,...hi->...h", gradients, positions
        )

    gap_at_reference = model(reference) - exact(reference)
    for _ in range(200):
        point = reference + rng.normal(scale=2.0, size=reference.shape)
        assert np.all(model(point) - exact(point) >= gap_at_reference - 1e-9)
    h = 1e-6
    for axis in range(2):
        step = np.zeros(2)
        step[axis] = h
        slope = (
            model(reference + step) - exact(reference + step) - model(reference - step) + exact(reference - step)
        ) / (2 * h)
        np.testing.assert_allclose(slope, 0.0, atol=1e-5)


def test_the_legibility_objective_plugs_into_the_casadi_mpc():
    """Same NLP, legibility term instead of predictability: the belief in B rises sooner, B is still reached."""
    from pa_compare.families.single_agent.metrics import max_lateral_swing_m, t_belief_0p5_s

    legible = simulate_single_agent(SCENARIO, make_planner("legibility_mpc", SCENARIO.planner_spec(0.0, 0)))
    plain = simulate_single_agent(SCENARIO, make_planner("casadi_mpc", SCENARIO.planner_spec(0.0, 0)))
    assert legible.reached_goal and plain.reached_goal
    # The goal distance's rounded-off kink keeps IPOPT converging on the last steps too.
    assert planner_failures(legible) == planner_failures(plain) == 0
    assert t_belief_0p5_s(legible) < t_belief_0p5_s(plain)
    assert max_lateral_swing_m(legible) > max_lateral_swing_m(plain) + 0.5


def test_the_shifted_multipliers_predict_the_next_steps_multipliers():
    """The warm start's multipliers must be laid out like the NLP's: closer to the next solve's than zeros."""

    from planners.casadi_mpc.planner import shift_bound_multipliers, shift_defect_multipliers

    planner = make_planner("casadi_mpc", spec(), tolerance=1e-10, acceptable_tolerance=1e-10)
    first = planner.plan(single_agent_problem())
    nlp = next(iter(planner._nlps.values()))
    problem = single_agent_problem(position=tuple(first.states[1, :2]), heading=first.states[1, 2])
    shifted_controls = np.concatenate((first.controls[1:], first.controls[-1:]))

    def solve(p):
        return nlp.cold(
            x0=nlp.pack(shifted_controls, unicycle_rollout(p.state, shifted_controls, 0.2)),
            p=nlp.parameters(p, 20),
            lbx=nlp.lbx,
            ubx=nlp.ubx,
            lbg=0.0,
            ubg=0.0,
        )

    now = solve(single_agent_problem())
    later = solve(problem)
    lam_g_now, lam_g_next = np.asarray(now["lam_g"]).ravel(), np.asarray(later["lam_g"]).ravel()
    assert np.linalg.norm(lam_g_next) > 1.0  # the dynamics constraints carry real multipliers
    error = np.linalg.norm(shift_defect_multipliers(lam_g_now, 20) - lam_g_next)
    assert error < 0.5 * np.linalg.norm(lam_g_next)
    lam_x = np.asarray(later["lam_x"]).ravel()
    assert shift_bound_multipliers(lam_x, 20).shape == lam_x.shape
    step = shift_defect_multipliers(np.arange(60.0), 20).reshape(20, 3)
    np.testing.assert_array_equal(step[0], [3.0, 4.0, 5.0])  # defect rows are steps: row 0 takes step 1's


@pytest.mark.parametrize("name", GRADIENT_PLANNERS)
def test_a_swapped_cost_is_what_the_planner_optimises_next(name):
    """Weights are baked into the built NLP / compiled QP: a new cost of the same structure must rebuild them."""
    base = single_agent_problem()
    centre = np.array([2.0, -0.6])
    problem = PlanningProblem(
        base.state, base.goal, base.ego_prediction, Obstacles(np.broadcast_to(centre, (20, 1, 2)), np.array([1.0]))
    )
    planner = make_planner(name, spec(predictability_weight=5.0, collision_weight=10.0))
    planner.plan(problem)
    planner.cost = replace(planner.cost, predictability_weight=10.0, collision_weight=1000.0)
    planner.reset()
    swapped = planner.plan(problem)
    fresh = make_planner(name, spec(predictability_weight=10.0, collision_weight=1000.0)).plan(problem)
    stale = make_planner(name, spec(predictability_weight=5.0, collision_weight=10.0)).plan(problem)
    assert np.abs(stale.controls - fresh.controls).max() > 1e-3  # the swap matters
    np.testing.assert_allclose(swapped.controls, fresh.controls, atol=1e-9)
