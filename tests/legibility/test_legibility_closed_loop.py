"""The legible planner closed loop, seeded, against the same planner with w_leg = 0 (issue 4).

Every episode is scored by the experiment's Bayes observer (prior 0.7 / 0.3), whatever the planner
optimised. Pins the calibrated defaults of legibility/objective.py.
"""

from dataclasses import replace

import numpy as np
import pytest

from pa_compare.families.single_agent.closed_loop import simulate_single_agent
from pa_compare.families.single_agent.metrics import lateral_offsets_m, single_agent_metrics
from pa_compare.families.single_agent.scenario import SingleAgentScenario
from pa_compare.planning.registry import make_planner

SEED = 0
SCENARIO = SingleAgentScenario()
MIRRORED = replace(SCENARIO, goals=((20.0, -10.0), (20.0, 10.0)))  # A and B swap sides


def episode(scenario, planner, lambda_value=0.0, **options):
    options = {**scenario.planner_options[planner], **options}
    return simulate_single_agent(scenario, make_planner(planner, scenario.planner_spec(lambda_value, SEED), **options))


@pytest.fixture(scope="module")
def logs():
    return {
        "legible": episode(SCENARIO, "legibility"),
        "no_legibility": episode(SCENARIO, "legibility", legibility_weight=0.0),
        "mirrored": episode(MIRRORED, "legibility"),
        "lambda_0": episode(SCENARIO, "mppi", 0.0),
        "lambda_10": episode(SCENARIO, "mppi", 10.0),
    }


@pytest.fixture(scope="module")
def metrics(logs):
    return {name: single_agent_metrics(log) for name, log in logs.items()}


def test_with_w_leg_zero_the_legible_planner_is_the_plain_planner(logs):
    # Second implementation: the same sampler and goal term, no predictability, must give lambda = 0.
    np.testing.assert_array_equal(logs["no_legibility"].states, logs["lambda_0"].states)


def test_the_legible_path_swings_away_from_a(logs, metrics):
    assert metrics["legible"]["max_lateral_swing_m"] > 1.5
    assert metrics["legible"]["max_lateral_swing_m"] > metrics["no_legibility"]["max_lateral_swing_m"] + 1.5
    # Away from A = further to negative y than the reference path, early on.
    assert logs["legible"].states[:40, 1].min() < logs["no_legibility"].states[:40, 1].min() - 1.0


def test_the_belief_in_b_reaches_half_and_0p8_sooner(metrics):
    for threshold in ("t_belief_0p5_s", "t_belief_0p8_s"):
        assert metrics["legible"][threshold] < metrics["no_legibility"][threshold] - 0.5
    assert metrics["legible"]["dragan_legibility_score"] > metrics["no_legibility"]["dragan_legibility_score"]


def test_the_goal_is_still_reached_on_a_path_at_most_25_percent_longer(logs, metrics):
    assert logs["legible"].reached_goal
    assert metrics["legible"]["path_length_m"] <= 1.25 * metrics["no_legibility"]["path_length_m"]


def test_mirroring_the_goals_mirrors_the_swing(logs, metrics):
    assert logs["mirrored"].reached_goal
    # The swing is now toward positive y (away from the mirrored A), of a similar size.
    assert logs["mirrored"].states[:40, 1].max() > 1.5
    assert abs(metrics["mirrored"]["max_lateral_swing_m"] - metrics["legible"]["max_lateral_swing_m"]) < 1.0
    mirrored_path = logs["mirrored"].states[:, :2] * [1.0, -1.0]
    steps = min(len(mirrored_path), logs["legible"].num_steps + 1)
    assert np.max(np.abs(mirrored_path[:steps] - logs["legible"].states[:steps, :2])) < 1.5
    assert np.all(lateral_offsets_m(logs["mirrored"]) > -0.5)  # never crosses to A's side


def test_the_papers_ordering_of_the_belief_switch(metrics):
    assert (
        metrics["legible"]["t_belief_0p5_s"]
        < metrics["lambda_0"]["t_belief_0p5_s"]
        < metrics["lambda_10"]["t_belief_0p5_s"]
    )
