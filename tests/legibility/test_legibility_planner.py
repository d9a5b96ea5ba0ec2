"""The legible planner's factory, options and place in the sweep."""

from dataclasses import replace

import numpy as np
import pytest

from legibility.objective import LegibilityTerm
from pa_compare.core.types import PlanningProblem
from pa_compare.experiment.sweep import plan_runs
from pa_compare.families.single_agent.scenario import SingleAgentScenario
from pa_compare.planning.interface import ProblemKind
from pa_compare.planning.registry import make_planner, uses_predictability_weight
from pa_compare.prediction.observer import GoalObserver, GoalObserverConfig

SCENARIO = SingleAgentScenario()


def test_the_factory_swaps_the_predictability_term_for_the_legibility_term():
    planner = make_planner(
        "legibility", SCENARIO.planner_spec(10.0, 0), alpha=2.0, legibility_weight=0.3, form="dragan", num_samples=64
    )
    assert planner.cost.predictability_weight == 0.0
    assert planner.cost.goal_weight == 2.0
    (term,) = planner.cost.stage_terms
    assert isinstance(term, LegibilityTerm)
    assert (term.config.form, term.config.legibility_weight, term.true_index) == ("dragan", 0.3, 1)
    assert planner.config.num_samples == 64
    # Everything else is the scenario's cost.
    assert (
        replace(planner.cost, predictability_weight=10.0, goal_weight=1.0, stage_terms=())
        == SCENARIO.planner_spec(10.0, 0).cost
    )


def test_bad_options_and_missing_goals_are_named():
    with pytest.raises(ValueError, match="unknown legibility planner option.*wleg.*valid: .*legibility_weight"):
        make_planner("legibility", SCENARIO.planner_spec(0.0, 0), wleg=1.0)
    with pytest.raises(ValueError, match="alpha"):
        make_planner("legibility", SCENARIO.planner_spec(0.0, 0), alpha=0.0)
    with pytest.raises(ValueError, match="candidate_goals"):
        make_planner("legibility", replace(SCENARIO.planner_spec(0.0, 0), candidate_goals=None))
    with pytest.raises(ValueError, match="true_goal_index"):
        replace(SCENARIO, true_goal_index=2)
    with pytest.raises(ValueError, match="goals: entries 0 and 1"):
        replace(SCENARIO, goals=((20.0, 0.0), (20.0, 0.6)))


def test_a_problem_aimed_at_another_goal_is_refused():
    planner = make_planner("legibility", SCENARIO.planner_spec(0.0, 0), num_samples=16)
    prediction = GoalObserver(GoalObserverConfig()).predict(np.zeros(2))
    with pytest.raises(ValueError, match="goal: the problem's goal"):
        planner.plan(PlanningProblem(np.zeros(3), np.array([20.0, 10.0]), prediction))


def test_the_sweep_runs_the_legibility_planner_once_per_seed():
    assert not uses_predictability_weight("legibility") and uses_predictability_weight("mppi")
    runs = plan_runs(
        "single-agent", ["mppi", "legibility"], [0.0, 2.0, 10.0], runs=2, seed=5, kind=ProblemKind.UNICYCLE_SINGLE
    )
    legible = [(run.predictability_weight, run.seed) for run in runs if run.planner == "legibility"]
    assert legible == [(0.0, 5), (0.0, 6)]
    assert len(runs) == 3 * 2 + 2


def test_the_legible_planner_is_deterministic():
    scenario = replace(SCENARIO, max_time_s=2.0)
    from pa_compare.families.single_agent.closed_loop import simulate_single_agent

    first, second = (
        simulate_single_agent(
            scenario,
            make_planner("legibility", scenario.planner_spec(0.0, 3), **scenario.planner_options["legibility"]),
        )
        for _ in range(2)
    )
    np.testing.assert_array_equal(first.states, second.states)
