"""The paper's single-agent behaviour, closed loop and seeded (docs/design.md, "Experiment settings" and "Calibration notes").

lambda = 0 reaches B and convinces the observer; lambda = 40 reinforces the wrong belief and never
reaches B; a larger lambda slows the belief change toward B.
"""

import numpy as np
import pytest

from pa_compare.families.single_agent.closed_loop import simulate_single_agent
from pa_compare.families.single_agent.metrics import single_agent_metrics
from pa_compare.families.single_agent.scenario import SingleAgentScenario
from pa_compare.planning.registry import make_planner

SEEDS = (0, 1)


@pytest.fixture(scope="module")
def episodes():
    scenario = SingleAgentScenario()
    logs = {}
    for lambda_value in (0.0, 10.0, 15.0, 20.0, 40.0):
        for seed in SEEDS:
            planner = make_planner(
                "mppi", scenario.planner_spec(lambda_value, seed), **scenario.planner_options["mppi"]
            )
            logs[lambda_value, seed] = simulate_single_agent(scenario, planner)
    return logs


@pytest.mark.parametrize("seed", SEEDS)
def test_without_predictability_the_robot_reaches_b_and_the_observer_believes_it(episodes, seed):
    metrics = single_agent_metrics(episodes[0.0, seed])
    assert metrics["reached_goal"]
    assert metrics["final_belief_true_goal"] > 0.9
    assert np.linalg.norm(episodes[0.0, seed].states[-1, :2] - [20.0, -10.0]) <= 0.7


@pytest.mark.parametrize("seed", SEEDS)
def test_a_dominant_predictability_term_never_reaches_b_and_drifts_toward_a(episodes, seed):
    log = episodes[40.0, seed]
    assert not log.reached_goal
    assert log.num_steps == 300  # ran out the 60 s
    assert log.states[-1, 1] > 5.0  # ended on A's side
    assert single_agent_metrics(log)["final_belief_true_goal"] < 0.1


@pytest.mark.parametrize("seed", SEEDS)
def test_the_belief_in_b_rises_more_slowly_with_lambda_10(episodes, seed):
    fast, slow = episodes[0.0, seed], episodes[10.0, seed]
    assert slow.reached_goal
    fast_metrics, slow_metrics = single_agent_metrics(fast), single_agent_metrics(slow)
    assert slow_metrics["t_belief_0p5_s"] > fast_metrics["t_belief_0p5_s"] + 2.0
    assert slow_metrics["t_belief_0p8_s"] > fast_metrics["t_belief_0p8_s"] + 2.0
    # Pointwise over the first episode's duration, the slow belief never gets ahead.
    steps = fast.num_steps + 1
    assert np.all(slow.beliefs[:steps, 1] <= fast.beliefs[:steps, 1] + 1e-3)


@pytest.mark.parametrize("seed", SEEDS)
def test_lambda_15_still_reaches_b_but_later_than_lambda_10(episodes, seed):
    assert episodes[15.0, seed].reached_goal
    assert episodes[15.0, seed].num_steps > episodes[10.0, seed].num_steps + 25  # over 5 s later


@pytest.mark.parametrize("seed", SEEDS)
def test_lambda_20_stalls_between_the_goals_with_the_belief_held_down(episodes, seed):
    log = episodes[20.0, seed]
    assert not log.reached_goal
    assert abs(log.states[-1, 1]) < 4.0  # near the bisector, far from both goals (y = +-10)
    assert log.beliefs[:, 1].max() < 0.5  # the observer was never convinced


def test_same_seed_gives_the_same_episode(episodes):
    scenario = SingleAgentScenario()
    planner = make_planner("mppi", scenario.planner_spec(10.0, SEEDS[0]), **scenario.planner_options["mppi"])
    again = simulate_single_agent(scenario, planner)
    np.testing.assert_array_equal(again.states, episodes[10.0, SEEDS[0]].states)
    np.testing.assert_array_equal(again.beliefs, episodes[10.0, SEEDS[0]].beliefs)
