"""Three planners, one convex problem: the QP and IPOPT agree on the optimum, MPPI comes within 2%.

With the turn rate fixed at 0 (bounds [0, 0]) the unicycle keeps its heading and its positions are
linear in the speeds, the Gaussian (and ``weighted`` mixture) KL is quadratic in the positions, and
the control effort is quadratic: a box-constrained convex QP with a unique optimum.
"""

import numpy as np
import pytest

from pa_compare.compiled.rollouts import unicycle_rollout
from pa_compare.core.dynamics import ControlBounds
from pa_compare.core.types import PlanningProblem, Prediction
from pa_compare.costs.unicycle import CostConfig, evaluate_cost_terms, total_cost
from pa_compare.planning.interface import PlannerSpec
from pa_compare.planning.registry import make_planner

HORIZON = 15
DT = 0.2
FIXED_HEADING = ControlBounds(low=(0.0, 0.0), high=(1.6, 0.0))


def convex_problem(modes=1, goal_weight=0.0):
    rng = np.random.default_rng(5 + modes)
    steps = np.arange(1, HORIZON + 1)
    # Predicted positions drift off the line of travel, so the optimum is neither at rest nor at full speed.
    base = np.stack((0.9 * DT * steps, 0.3 * np.sin(steps / 4.0)), axis=-1)
    means = base[:, None, :] + rng.normal(scale=0.3, size=(1, modes, 2))
    a = rng.normal(size=(modes, 2, 2))
    covariances = np.broadcast_to(0.2 * (a @ np.swapaxes(a, -1, -2)) + 0.05 * np.eye(2), (HORIZON, modes, 2, 2))
    weights = np.broadcast_to(rng.dirichlet(np.ones(modes)), (HORIZON, modes))
    problem = PlanningProblem(
        state=np.array([0.0, 0.0, 0.25]),
        goal=np.array([4.0, 1.0]),
        ego_prediction=Prediction(weights, means, covariances),
    )
    cost = CostConfig(
        goal_weight=goal_weight,
        control_effort_weights=(0.4, 0.0),
        predictability_weight=3.0,
        discount=0.9,
        planned_position_std_m=0.1,
        kl_method="weighted",
    )
    return problem, PlannerSpec(cost=cost, horizon_steps=HORIZON, dt_s=DT, bounds=FIXED_HEADING)


def exact_cost(problem, spec, controls):
    states = unicycle_rollout(problem.state, controls, DT)
    return float(total_cost(evaluate_cost_terms(states, controls, problem, spec.cost)))


def precise_qp(spec):
    return make_planner(
        "convex_qp",
        spec,
        first_step_iterations=300,
        convergence_tolerance=1e-10,
        model_decrease_tolerance=1e-14,
        osqp_tolerance=1e-10,
        osqp_max_iterations=200_000,
        proximal_weight=1e-3,
    )


def precise_ipopt(spec):
    return make_planner("casadi_mpc", spec, tolerance=1e-12, acceptable_tolerance=1e-12)


@pytest.mark.parametrize("modes, goal_weight", [(1, 0.0), (3, 0.0), (2, 0.5)])
def test_qp_and_ipopt_reach_the_same_optimum(modes, goal_weight):
    """(2, 0.5) adds the goal distance, convex but not quadratic: the QP iterates its bound to the optimum."""
    problem, spec = convex_problem(modes, goal_weight)
    qp_plan = precise_qp(spec).plan(problem)
    ipopt_plan = precise_ipopt(spec).plan(problem)
    assert qp_plan.status == "ok" and ipopt_plan.status == "ok"
    assert qp_plan.total_cost == pytest.approx(ipopt_plan.total_cost, rel=1e-5)
    np.testing.assert_allclose(qp_plan.controls, ipopt_plan.controls, atol=1e-3)
    speeds = ipopt_plan.controls[:, 0]
    assert 0.05 < speeds.mean() < 1.55, "the optimum must be interior on average, or the test is weak"


def test_mppi_comes_within_two_percent_of_the_optimal_cost():
    problem, spec = convex_problem(modes=1)
    optimum = precise_ipopt(spec).plan(problem).total_cost
    mppi = make_planner(
        "mppi",
        spec,
        num_samples=4000,
        temperature=0.02,
        warmup_iterations=150,
        noise_covariance=((0.05, 0.0), (0.0, 0.05)),
    )
    mppi_cost = mppi.plan(problem).total_cost
    assert optimum <= mppi_cost <= 1.02 * optimum
    # The 2% band is discriminating: standing still or cruising at half speed is far outside it.
    for speed in (0.0, 0.8):
        assert exact_cost(problem, spec, np.tile([speed, 0.0], (HORIZON, 1))) > 1.1 * optimum
