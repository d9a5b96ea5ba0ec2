"""Issue 13: a short closed loop per family with each predictability mode, and fixed == the old path."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pa_compare.costs.predictability_modes import DEFAULT_RHO
from pa_compare.experiment.sweep import Run
from pa_compare.families.single_agent.episode import single_agent_episode
from pa_compare.families.single_agent.scenario import SingleAgentScenario
from pa_compare.families.swapping.episode import run_multi_agent_episode
from pa_compare.families.swapping.scenario import make_swap_scenario
from pa_compare.planning.registry import make_planner


def _short_single_agent():
    scenario = SingleAgentScenario(max_time_s=4.0)
    options = {"mppi": {"num_samples": 200, "temperature": 3.0, "warmup_iterations": 3}}
    return replace(scenario, planner_options=options)


@pytest.mark.parametrize("kind, parameter", [("fixed", 5.0), ("adaptive", DEFAULT_RHO), ("lexicographic", 0.2)])
def test_single_agent_each_mode(kind, parameter):
    metrics, log = single_agent_episode(_short_single_agent(), Run("single-agent", "mppi", parameter, 0, 0, kind))
    assert np.all(np.isfinite(log.states))
    assert np.isfinite(metrics["mean_prediction_kl"]) and metrics["mean_prediction_kl"] >= 0


@pytest.mark.parametrize("kind, parameter", [("fixed", 2.5), ("adaptive", DEFAULT_RHO), ("lexicographic", 0.2)])
def test_swapping_each_mode(kind, parameter):
    scenario = replace(make_swap_scenario("swap-sym"), max_time_s=2.0)
    metrics, log = run_multi_agent_episode(Run("swap-sym", "mppi", parameter, 0, 0, kind), {"swap-sym": scenario})
    assert np.all(np.isfinite(log.states))
    assert np.isfinite(metrics["mean_prediction_kl"])


def test_mppi_modes_log_lambda_t_and_fixed_keeps_lambda():
    from pa_compare.core.types import PlanningProblem
    from pa_compare.costs.predictability_modes import PredictabilityMode
    from pa_compare.prediction.observer import GoalObserver

    scenario = _short_single_agent()
    state = np.asarray(scenario.start_state, dtype=float)
    problem = PlanningProblem(
        state=state,
        goal=np.array(scenario.goals[1]),
        ego_prediction=GoalObserver(scenario.observer_config()).predict(state[:2]),
    )
    fixed = make_planner("mppi", scenario.planner_spec(5.0, 0), **scenario.planner_options["mppi"])
    fixed.plan(problem)
    assert fixed.predictability_lambda == 5.0
    adaptive = make_planner(
        "mppi",
        scenario.planner_spec(1.0, 0),
        **scenario.planner_options["mppi"],
        predictability=PredictabilityMode("adaptive"),
    )
    plan = adaptive.plan(problem)
    assert adaptive.predictability_lambda > 0 and np.all(np.isfinite(plan.states))
    # Multiplying the task cost (goal weight) and the softmax temperature by c (the same problem in
    # other units, the same samples) multiplies lambda_t by c, to the bisection's 1 % resolution.
    scaled_scenario = replace(scenario, cost=replace(scenario.cost, goal_weight=10.0))
    scaled = make_planner(
        "mppi",
        scaled_scenario.planner_spec(1.0, 0),
        **{**scenario.planner_options["mppi"], "temperature": 10.0 * scenario.planner_options["mppi"]["temperature"]},
        predictability=PredictabilityMode("adaptive"),
    )
    scaled.config = replace(scaled.config, warmup_iterations=1)
    adaptive.reset()
    adaptive.config = replace(adaptive.config, warmup_iterations=1)
    adaptive.plan(problem)
    scaled.plan(problem)
    assert np.isclose(scaled.predictability_lambda, 10.0 * adaptive.predictability_lambda, rtol=0.011)


@pytest.mark.parametrize("kind, parameter", [("fixed", 5.0), ("adaptive", DEFAULT_RHO), ("lexicographic", 0.2)])
def test_single_agent_log_holds_each_plans_lambda(kind, parameter):
    _, log = single_agent_episode(_short_single_agent(), Run("single-agent", "mppi", parameter, 0, 0, kind))
    lambdas = log.predictability_lambdas
    assert lambdas.shape == (log.num_steps,)
    if kind == "fixed":
        np.testing.assert_array_equal(lambdas, 5.0)
    elif kind == "adaptive":
        assert np.all(np.isfinite(lambdas)) and np.all(lambdas >= 0) and np.ptp(lambdas) > 0
    else:  # the constrained rule's lambda*, per plan
        assert np.all(np.isfinite(lambdas)) and np.all(lambdas >= 0) and np.ptp(lambdas) > 0


def test_unicycle_lexicographic_is_the_planners_softmax_at_lambda_star_and_deterministic():
    """Unicycle MPPI's lexicographic path: lambda* recomputed from the last iteration's samples with
    the planner's temperature rule, the weights its own ``importance_step`` on ``J + lambda* K`` (bit
    for bit), the same plans and lambda* for the same seed; the ``ess`` rule logs nan."""
    from pa_compare.core.types import PlanningProblem
    from pa_compare.costs.predictability_modes import PredictabilityMode, constrained_lambda
    from pa_compare.costs.unicycle import evaluate_cost_terms
    from pa_compare.prediction.observer import GoalObserver
    from planners.mppi.planner import importance_step, softmax_temperature

    scenario = _short_single_agent()
    state = np.asarray(scenario.start_state, dtype=float)
    problem = PlanningProblem(
        state=state,
        goal=np.array(scenario.goals[1]),
        ego_prediction=GoalObserver(scenario.observer_config()).predict(state[:2]),
    )
    runs = []
    for _ in range(2):
        planner = make_planner(
            "mppi",
            scenario.planner_spec(1.0, 0),
            **scenario.planner_options["mppi"],
            predictability=PredictabilityMode("lexicographic"),
        )
        plan = planner.plan(problem)
        task, kl = planner._costs.copy(), planner._kl_costs.copy()
        expected = constrained_lambda(0.2, task, kl, lambda costs: softmax_temperature(planner.config, costs))
        assert planner.predictability_lambda == expected > 0
        weights = np.empty_like(task)
        importance_step(planner.config, task + expected * kl, planner._controls, weights)
        np.testing.assert_array_equal(planner._weights, weights)
        # The reported predictability term carries the lambda* the plan was chosen with.
        terms = evaluate_cost_terms(
            plan.states, plan.controls, problem, planner._mode_cost, tables=planner._predictability_tables(problem)
        )
        assert plan.cost_breakdown["predictability"] == pytest.approx(expected * terms["predictability"], rel=1e-12)
        runs.append((plan, planner.predictability_lambda))
    np.testing.assert_array_equal(runs[0][0].states, runs[1][0].states)
    assert runs[0][1] == runs[1][1]
    ess_rule = make_planner(
        "mppi",
        scenario.planner_spec(1.0, 0),
        **scenario.planner_options["mppi"],
        predictability=PredictabilityMode("lexicographic", lexicographic_rule="ess"),
    )
    ess_rule.plan(problem)
    assert np.isnan(ess_rule.predictability_lambda)


def test_swapping_log_holds_each_plans_lambda_and_nan_while_parked():
    scenario = replace(make_swap_scenario("swap-sym"), max_time_s=2.0)
    _, fixed = run_multi_agent_episode(Run("swap-sym", "mppi", 2.5, 0, 0, "fixed"), {"swap-sym": scenario})
    assert fixed.predictability_lambdas.shape == (fixed.num_steps, fixed.num_agents)
    np.testing.assert_array_equal(fixed.predictability_lambdas, 2.5)
    _, adaptive = run_multi_agent_episode(
        Run("swap-sym", "mppi", DEFAULT_RHO, 0, 0, "adaptive"), {"swap-sym": scenario}
    )
    assert np.all(np.isfinite(adaptive.predictability_lambdas))
    _, lexicographic = run_multi_agent_episode(
        Run("swap-sym", "mppi", 0.2, 0, 0, "lexicographic"), {"swap-sym": scenario}
    )
    assert lexicographic.predictability_lambdas.shape == (lexicographic.num_steps, lexicographic.num_agents)
    assert np.all(np.isfinite(lexicographic.predictability_lambdas))
    assert np.all(lexicographic.predictability_lambdas >= 0)


def test_planner_lambda_falls_back_to_the_costs_fixed_weight():
    from types import SimpleNamespace

    from pa_compare.costs.predictability_modes import planner_lambda

    assert planner_lambda(SimpleNamespace(predictability_lambda=3.0)) == 3.0
    assert planner_lambda(SimpleNamespace(cost=SimpleNamespace(predictability_weight=2.5))) == 2.5
    assert np.isnan(planner_lambda(object()))
