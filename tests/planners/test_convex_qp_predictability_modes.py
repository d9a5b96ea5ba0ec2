"""The convex QP's predictability modes (issue 13): fixed unchanged, adaptive lambda_t from the probe
cloud, lexicographic refused.

Oracles: the default planner (an explicit fixed mode gives the same plans bit for bit), the spread
rule recomputed by hand on the same probe cloud, and a second planner: the fixed programme at
lambda = lambda_t gives the adaptive call's plan bit for bit.
"""

from dataclasses import replace

import numpy as np
import pytest

from pa_compare.core.types import PlanningProblem  # noqa: E402
from pa_compare.costs.predictability_modes import (  # noqa: E402
    FIXED,
    PredictabilityMode,
    probe_cloud_costs,
    robust_spread,
)
from pa_compare.experiment.sweep import Run  # noqa: E402
from pa_compare.families.single_agent.episode import single_agent_episode  # noqa: E402
from pa_compare.families.single_agent.scenario import SingleAgentScenario  # noqa: E402
from pa_compare.prediction.observer import GoalObserver  # noqa: E402
from planners.convex_qp.planner import make_convex_qp  # noqa: E402


def _problem():
    scenario = SingleAgentScenario()
    state = np.asarray(scenario.start_state, dtype=float)
    prediction = GoalObserver(scenario.observer_config()).predict(state[:2])
    return scenario, PlanningProblem(state=state, goal=np.array(scenario.goals[1]), ego_prediction=prediction)


def test_an_explicit_fixed_mode_is_the_default_programme():
    scenario, problem = _problem()
    spec = scenario.planner_spec(5.0, 0)
    default, explicit = make_convex_qp(spec), make_convex_qp(spec, predictability=FIXED)
    for _ in range(2):
        np.testing.assert_array_equal(default.plan(problem).controls, explicit.plan(problem).controls)
    assert default.predictability_lambda == explicit.predictability_lambda == 5.0


def test_adaptive_lambda_t_is_the_spread_rule_over_the_probe_cloud_and_the_plan_the_fixed_one_at_it():
    scenario, problem = _problem()
    spec = scenario.planner_spec(1.0, 0)
    mode = PredictabilityMode("adaptive")
    planner = make_convex_qp(spec, predictability=mode)
    plan = planner.plan(problem)
    # the cloud a fresh planner draws around its own (identical) cold guess
    oracle = make_convex_qp(spec, predictability=mode)
    task, kl = probe_cloud_costs(
        problem,
        oracle._guess_controls(),
        replace(spec.cost, predictability_weight=1.0),
        oracle.config.bounds,
        oracle.config.dt_s,
        oracle._probe_rng,
    )
    expected = mode.rho * robust_spread(task) / robust_spread(kl)  # no other agents: no closeness factor
    assert expected > 0 and np.isclose(planner.predictability_lambda, expected, rtol=1e-12)
    fixed = make_convex_qp(replace(spec, cost=replace(spec.cost, predictability_weight=planner.predictability_lambda)))
    fixed_plan = fixed.plan(problem)
    np.testing.assert_array_equal(plan.controls, fixed_plan.controls)
    assert plan.cost_breakdown == fixed_plan.cost_breakdown  # the KL term weighted by lambda_t


def test_adaptive_closed_loop_logs_a_varying_lambda_t():
    scenario = replace(SingleAgentScenario(), max_time_s=3.0)
    metrics, log = single_agent_episode(scenario, Run("single-agent", "convex_qp", 0.3, 0, 0, "adaptive"))
    assert np.all(np.isfinite(log.predictability_lambdas)) and np.all(log.predictability_lambdas > 0)
    assert np.ptp(log.predictability_lambdas) > 0
    assert np.isfinite(metrics["mean_prediction_kl"])


def test_bad_modes_are_refused_naming_the_setting():
    scenario, _ = _problem()
    spec = scenario.planner_spec(1.0, 0)
    with pytest.raises(ValueError, match="predictability: the convex QP has no lexicographic mode"):
        make_convex_qp(spec, predictability=PredictabilityMode("lexicographic"))
    with pytest.raises(ValueError, match="predictability: expected a PredictabilityMode"):
        make_convex_qp(spec, predictability="adaptive")
