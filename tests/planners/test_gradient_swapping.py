"""The gradient planners on the swapping tasks' problem (``unicycle_game``).

Each agent plans against the shared game prediction: the closed-form KL to the game's Gaussian of
itself, the soft separation (squared hinge) from the game's per-step predictions of the others, goal
and effort. The problems here are two agents with hand-made game-like predictions (straight lines, or
a symmetric sidestep that keeps the game's separation), so the structure is known; the last tests run
the real closed loop with the real game.
"""

from dataclasses import replace

import numpy as np
import pytest

from pa_compare.compiled.rollouts import unicycle_rollout
from pa_compare.core.horizon import shift_one_step
from pa_compare.core.types import Obstacles, PlanningProblem, Prediction
from pa_compare.costs.unicycle import CostConfig, PredictabilityTables, evaluate_cost_terms
from pa_compare.families.swapping.closed_loop import simulate_multi_agent
from pa_compare.families.swapping.episode import make_agent_planners
from pa_compare.families.swapping.metrics import multi_planner_failures
from pa_compare.families.swapping.scenario import make_swap_scenario
from pa_compare.planning.interface import PlannerSpec, ProblemKind
from pa_compare.planning.registry import make_planner, planners_for

GRADIENT_PLANNERS = ["casadi_mpc", "convex_qp"]
HORIZON, DT = 20, 0.2
GAME_STD_M = 0.2  # the game's prediction std (GameConfig.prediction_std_m)
SEPARATION_M = 1.1  # SwapScenario.planner_collision_radius_m
SOFT_TOLERANCE_M = 0.05  # how far the squared hinge (weight 100 / m^2) lets a plan into the disc
TIMES = DT * np.arange(1, HORIZON + 1)


def game_spec(predictability_weight=2.5, **cost_changes):
    cost = CostConfig(
        goal_weight=1.0,
        collision_weight=100.0,
        predictability_weight=predictability_weight,
        discount=0.9,
        planned_position_std_m=0.1,
        **cost_changes,
    )
    return PlannerSpec(cost=cost, horizon_steps=HORIZON, dt_s=DT, kind=ProblemKind.UNICYCLE_GAME)


def game_problem(ego_means, other_means, goal=(7.0, 0.0)):
    """Agent 0 at the origin facing +x: the game's Gaussian of itself, and of the other as a disc."""
    covariance = np.broadcast_to(GAME_STD_M**2 * np.eye(2), (HORIZON, 2, 2))
    return PlanningProblem(
        state=np.zeros(3),
        goal=np.asarray(goal, float),
        ego_prediction=Prediction.gaussian(ego_means, covariance),
        obstacles=Obstacles(np.asarray(other_means, float)[:, None, :], np.array([SEPARATION_M])),
    )


def far_apart_problem():
    """The other agent drives a parallel lane 10 m away: collision never active."""
    ego = np.stack((1.0 * TIMES, 0.05 * TIMES), axis=-1)
    other = np.stack((1.0 * TIMES, np.full(HORIZON, 10.0)), axis=-1)
    return game_problem(ego, other, goal=(8.0, 0.0))


def head_on_problem():
    """A two-agent swap on a line: the game predicts a symmetric sidestep (about 1.5 m apart at best),
    while the straight line to the goal runs through the other agent."""
    sidestep = 0.75 * np.exp(-(((TIMES - 3.5) / 1.2) ** 2))
    ego = np.stack((TIMES, sidestep), axis=-1)
    other = np.stack((7.0 - TIMES, -sidestep), axis=-1)
    return game_problem(ego, other)


def clearance(plan, problem):
    """``(H, O)`` distance of every planned position from every predicted centre (m)."""
    return np.linalg.norm(plan.states[1:, None, :2] - problem.obstacles.centres[:HORIZON], axis=-1)


def precise(name, spec, qp_iterations=300):
    if name == "casadi_mpc":
        return make_planner(name, spec, tolerance=1e-12, acceptable_tolerance=1e-12)
    return make_planner(
        name,
        spec,
        first_step_iterations=qp_iterations,
        convergence_tolerance=1e-10,
        model_decrease_tolerance=1e-14,
        osqp_tolerance=1e-10,
        osqp_max_iterations=200_000,
        proximal_weight=1e-3,
    )


@pytest.mark.parametrize("name", GRADIENT_PLANNERS)
def test_both_planners_declare_the_game_kind(name):
    assert name in planners_for(ProblemKind.UNICYCLE_GAME)
    plan = make_planner(name, game_spec()).plan(far_apart_problem())
    assert plan.status == "ok"
    # Non-sampling planners log no rollouts, shaped like a sampler's: (0, H + 1, 3) and (0,).
    assert plan.rollouts.shape == (0, HORIZON + 1, 3)
    assert plan.rollout_weights.shape == (0,)


@pytest.mark.parametrize("predictability_weight", [0.0, 2.5])
def test_with_the_collision_inactive_the_qp_and_ipopt_agree(predictability_weight):
    """Far apart, the cost is goal + the Gaussian KL (exactly quadratic in the QP): the same optimum."""
    problem, spec = far_apart_problem(), game_spec(predictability_weight)
    qp_plan = precise("convex_qp", spec).plan(problem)
    ipopt_plan = precise("casadi_mpc", spec).plan(problem)
    assert qp_plan.status == "ok" and ipopt_plan.status == "ok"
    assert qp_plan.cost_breakdown["collision"] == 0.0 == ipopt_plan.cost_breakdown["collision"]
    assert np.all(clearance(ipopt_plan, problem) > SEPARATION_M + 5.0)
    assert qp_plan.total_cost == pytest.approx(ipopt_plan.total_cost, rel=1e-5)
    np.testing.assert_allclose(qp_plan.controls, ipopt_plan.controls, atol=1e-3)
    if predictability_weight:
        assert ipopt_plan.cost_breakdown["predictability"] > 1.0, "the KL must matter, or the test is weak"
        # Its value is the closed-form KL to the game's Gaussian with lambda gamma^k.
        tables = PredictabilityTables.build(problem.ego_prediction, spec.cost, HORIZON)
        per_step = tables.per_step_kl(ipopt_plan.states[1:, :2], "variational")
        expected = float(np.sum(tables.step_weights * per_step))
        assert ipopt_plan.cost_breakdown["predictability"] == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("name", GRADIENT_PLANNERS)
def test_with_the_collision_active_the_plan_keeps_the_separation(name):
    """At lambda 0 nothing but the separation keeps the plan off the straight line through the other."""
    problem, spec = head_on_problem(), game_spec(0.0)
    unaware = make_planner(name, spec).plan(replace(problem, obstacles=None))
    assert clearance(unaware, problem).min() < 0.6, "without the obstacle the plan must run into it"
    plan = make_planner(name, spec).plan(problem)
    assert plan.status == "ok"
    assert clearance(plan, problem).min() > SEPARATION_M - SOFT_TOLERANCE_M
    assert plan.cost_breakdown["collision"] > 0.0, "the hinge must be active, or the test is weak"


def test_with_the_collision_active_the_two_planners_find_the_same_plan():
    problem, spec = head_on_problem(), game_spec(0.0)
    # The SQP takes all its iterations here (no stopping rule fires), about 10 ms each. After 100 it is
    # 6e-8 (relative cost) and 3e-4 m from IPOPT's plan, after 300 4e-11 and 1e-5 m: well inside the
    # tolerances below either way, and a third of the time.
    qp_plan = precise("convex_qp", spec, qp_iterations=100).plan(problem)
    ipopt_plan = precise("casadi_mpc", spec).plan(problem)
    assert qp_plan.total_cost == pytest.approx(ipopt_plan.total_cost, rel=1e-4)
    np.testing.assert_allclose(qp_plan.states[1:, :2], ipopt_plan.states[1:, :2], atol=0.02)


def test_the_qp_half_planes_match_the_evaluators_collision_where_active():
    """About a reference that cuts into the discs, the QP's collision model (half-planes tangent to
    the clearance, least slack) has the evaluator's value and gradient in the controls."""
    problem = head_on_problem()
    spec = game_spec(2.5)
    planner = make_planner("convex_qp", spec)
    reference = np.tile([1.0, 0.0], (HORIZON, 1))  # straight through the other agent
    tables = PredictabilityTables.build(problem.ego_prediction, spec.cost, HORIZON)
    qp = planner._qp(1)
    planner._set_parameters(qp, problem, reference, tables)
    rows = qp.parameters["clearance_rows"].value
    needed = qp.parameters["clearance_needed"].value
    weight = spec.cost.collision_weight

    def exact(controls):
        states = unicycle_rollout(problem.state, controls, DT)
        return float(evaluate_cost_terms(states, controls, problem, spec.cost)["collision"])

    active = needed > 0
    assert 3 <= active.sum() < HORIZON, "some steps must be active and some not"
    assert weight * np.sum(np.maximum(needed, 0.0) ** 2) == pytest.approx(exact(reference), rel=1e-12)
    # Gradient in du = [dv_0..dv_{H-1}, domega_0..domega_{H-1}] of w sum max(needed - rows du, 0)^2.
    model_gradient = -2.0 * weight * (np.maximum(needed, 0.0) @ rows)
    step = 1e-6
    numeric = np.empty(2 * HORIZON)
    for index in range(2 * HORIZON):
        bump = np.zeros(2 * HORIZON)
        bump[index] = step
        delta = np.stack((bump[:HORIZON], bump[HORIZON:]), axis=-1)
        numeric[index] = (exact(reference + delta) - exact(reference - delta)) / (2 * step)
    np.testing.assert_allclose(model_gradient, numeric, rtol=1e-5, atol=1e-5 * np.abs(numeric).max())
    # And it over-estimates the hinge in position space (tangent planes under-estimate the clearance).
    positions = unicycle_rollout(problem.state, reference, DT)[1:, :2]
    rng = np.random.default_rng(0)
    centres = problem.obstacles.centres[:HORIZON, 0]
    normals = (positions - centres) / np.linalg.norm(positions - centres, axis=-1, keepdims=True)
    for _ in range(20):
        moved = positions + rng.normal(scale=0.3, size=positions.shape)
        hinge = np.maximum(SEPARATION_M - np.linalg.norm(moved - centres, axis=-1), 0.0)
        model = np.maximum(SEPARATION_M - np.sum(normals * (moved - centres), axis=-1), 0.0)
        assert np.all(model >= hinge - 1e-12)


@pytest.mark.parametrize(
    "name, options", [("casadi_mpc", {"max_iterations": 1}), ("convex_qp", {"osqp_max_iterations": 1})]
)
def test_a_failed_solve_on_a_game_problem_executes_the_shifted_previous_plan(name, options):
    problem = head_on_problem()
    first = make_planner(name, game_spec()).plan(problem)
    assert first.status == "ok"
    failing = make_planner(name, game_spec(), **options)
    failing._previous_controls = first.controls  # as if the previous step had solved
    later = replace(problem, state=first.states[1])
    plan = failing.plan(later)
    assert plan.status.startswith("failed")
    shifted = shift_one_step(first.controls)
    np.testing.assert_allclose(plan.controls, shifted)
    np.testing.assert_allclose(plan.states, unicycle_rollout(later.state, shifted, DT))
    assert plan.rollouts.shape == (0, HORIZON + 1, 3)


@pytest.mark.parametrize(
    "name, options", [("casadi_mpc", {"max_iterations": 1}), ("convex_qp", {"osqp_max_iterations": 1})]
)
def test_failures_inside_a_multi_agent_episode_are_counted_and_the_run_goes_on(name, options):
    scenario = make_swap_scenario("circle-2", max_time_s=0.8)
    scenario = replace(scenario, planner_options={name: options})
    planners = make_agent_planners(scenario, name, 2.5, 0)
    seen = []
    log = simulate_multi_agent(
        scenario, planners, scenario.initial_states(0), on_step=lambda step, joint, game, plans: seen.append(plans)
    )
    assert log.num_steps == 4
    assert multi_planner_failures(log) == 4 * 2  # every solve is cut off, every agent-step counted
    assert all(status.startswith("failed") for row in log.plan_statuses for status in row)
    for before, after in zip(seen, seen[1:]):
        for agent in range(2):
            np.testing.assert_allclose(after[agent].controls, shift_one_step(before[agent].controls))
    np.testing.assert_allclose(log.controls[:, :, :], [[plan.controls[0] for plan in plans] for plans in seen])
    assert log.rollouts.shape[2] == 0


@pytest.mark.parametrize("name", GRADIENT_PLANNERS)
def test_a_short_swapping_episode_runs_with_the_real_game(name):
    scenario = make_swap_scenario("circle-2", max_time_s=2.0)
    log = simulate_multi_agent(scenario, make_agent_planners(scenario, name, 2.5, 0), scenario.initial_states(0))
    assert log.num_steps == 10
    assert all(status == "ok" for row in log.plan_statuses for status in row)
    assert log.plan_states.shape == (10, 2, HORIZON + 1, 3)
    assert log.rollouts.shape[:3] == (10, 2, 0)
    # Both drive towards their goals.
    start = np.linalg.norm(log.states[0, :, :2] - log.goals, axis=-1)
    end = np.linalg.norm(log.states[-1, :, :2] - log.goals, axis=-1)
    assert np.all(end < start - 1.0)
