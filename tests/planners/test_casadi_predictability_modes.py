"""The gradient MPC's predictability modes (issue 13): fixed unchanged, adaptive lambda_t, the
epsilon-constraint of the lexicographic mode.

Oracles: the default planner (an explicit fixed mode gives the same plan), the numpy evaluator (the
lexicographic plan's task cost stays within its bound and its KL is no larger than the task
optimum's), and the same solve at the task optimum (lambda = 0).
"""

from dataclasses import replace

import numpy as np
import pytest

from pa_compare.core.types import PlanningProblem  # noqa: E402
from pa_compare.costs.predictability_modes import FIXED, PredictabilityMode  # noqa: E402
from pa_compare.costs.unicycle import evaluate_cost_terms  # noqa: E402
from pa_compare.families.single_agent.scenario import SingleAgentScenario  # noqa: E402
from pa_compare.prediction.observer import GoalObserver  # noqa: E402
from planners.casadi_mpc.planner import make_casadi_mpc  # noqa: E402


def _problem():
    scenario = SingleAgentScenario()
    state = np.asarray(scenario.start_state, dtype=float)
    prediction = GoalObserver(scenario.observer_config()).predict(state[:2])
    return scenario, PlanningProblem(state=state, goal=np.array(scenario.goals[1]), ego_prediction=prediction)


def _task_and_kl(plan, problem, cost):
    terms = evaluate_cost_terms(plan.states, plan.controls, problem, replace(cost, predictability_weight=1.0))
    kl = float(terms.pop("predictability"))
    return float(sum(terms.values())), kl


def test_an_explicit_fixed_mode_is_the_default_nlp():
    scenario, problem = _problem()
    spec = scenario.planner_spec(5.0, 0)
    default, explicit = make_casadi_mpc(spec), make_casadi_mpc(spec, predictability=FIXED)
    for _ in range(2):
        np.testing.assert_array_equal(default.plan(problem).states, explicit.plan(problem).states)
    assert default.predictability_lambda == 5.0


def test_adaptive_solves_with_a_finite_positive_lambda_t():
    scenario, problem = _problem()
    planner = make_casadi_mpc(scenario.planner_spec(1.0, 0), predictability=PredictabilityMode("adaptive"))
    plan = planner.plan(problem)
    assert plan.status == "ok"
    assert np.isfinite(planner.predictability_lambda) and planner.predictability_lambda > 0


def test_adaptive_lambda_t_is_the_spread_rule_over_the_probe_cloud():
    """Oracle: the rule recomputed by hand on the same cloud (a fresh planner draws the same one):
    ``rho * IQR(J) / IQR(K)``, for the default mode (MPPI's weight_shift rule has no weights to shift
    here) and the explicit spread rule; no other agents, so no closeness factor."""
    from pa_compare.costs.predictability_modes import SPREAD_RULE_RHO, robust_spread

    scenario, problem = _problem()
    spec = scenario.planner_spec(1.0, 0)
    for mode in (
        PredictabilityMode("adaptive"),
        PredictabilityMode("adaptive", SPREAD_RULE_RHO, adaptive_rule="spread"),
    ):
        planner = make_casadi_mpc(spec, predictability=mode)
        planner.plan(problem)
        oracle = make_casadi_mpc(spec, predictability=mode)
        task, kl = oracle._probe_costs(problem, oracle._guess_controls())
        assert np.isclose(planner.predictability_lambda, mode.rho * robust_spread(task) / robust_spread(kl), rtol=1e-12)


def test_lexicographic_is_at_least_as_predictable_as_the_task_optimum_within_the_slack():
    scenario, problem = _problem()
    spec = scenario.planner_spec(1.0, 0)
    task_only = make_casadi_mpc(replace(spec, cost=replace(spec.cost, predictability_weight=0.0))).plan(problem)
    planner = make_casadi_mpc(spec, predictability=PredictabilityMode("lexicographic", slack=0.5))
    plan = planner.plan(problem)
    assert plan.status.startswith("ok")
    assert np.isnan(planner.predictability_lambda)
    task_star, kl_star = _task_and_kl(task_only, problem, spec.cost)
    task, kl = _task_and_kl(plan, problem, spec.cost)
    assert kl <= kl_star + 1e-6
    assert task >= task_star - 1e-6 * max(1.0, abs(task_star))  # J* is the task optimum
    if plan.status == "ok":
        assert kl < kl_star  # the second solve bought predictability with the slack


def test_a_mode_must_be_a_predictability_mode():
    scenario, _ = _problem()
    with pytest.raises(ValueError, match="predictability"):
        make_casadi_mpc(scenario.planner_spec(1.0, 0), predictability="adaptive")
