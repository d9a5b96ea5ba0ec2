"""Closed-loop behaviour of the road scenarios at the calibrated defaults (seeded), against the paper's
qualitative result: deadlocks at lambda = 0 that vanish at lambda > 0, the convention of the
predictor (right of way goes first) adopted, no collisions. Each test runs one or two full episodes."""

import numpy as np
import pytest

from pa_compare.episodes_road import run_road_episode
from pa_compare.sweep import Run

# A seed whose T-junction run deadlocks at lambda = 0 (found in the 30-run Table 2 sweep).
DEADLOCK_SEED = 2


def run(scenario: str, lambda_value: float, seed: int):
    return run_road_episode(Run(scenario, "mppi", lambda_value, seed, 0))


def test_the_t_junction_deadlocks_at_lambda_0_in_front_of_the_conflict_point():
    metrics, log = run("t-junction", 0.0, DEADLOCK_SEED)
    assert metrics["deadlock"] == 1.0 and metrics["collision"] == 0.0
    first, second, first_s, second_s = log.conflicts[0]
    # Both stand short of the crossing at the end: neither went through.
    assert log.progress_m[-1, first] < first_s and log.progress_m[-1, second] < second_s
    assert np.all(log.states[-1, :, 3] < log.deadlock_speed_mps)
    assert np.isnan(metrics["priority_first"])


def test_the_same_start_flows_at_lambda_5_with_the_main_road_first():
    metrics, log = run("t-junction", 5.0, DEADLOCK_SEED)
    assert metrics["deadlock"] == 0.0 and metrics["collision"] == 0.0
    assert metrics["priority_first"] == 1.0
    assert metrics["reached_fraction"] == 1.0


@pytest.mark.parametrize("seed", [0, 1])
def test_in_the_merge_at_lambda_5_the_merging_vehicle_yields(seed):
    metrics, _ = run("lane-merge", 5.0, seed)
    assert metrics["priority_first"] == 1.0 and metrics["collision"] == 0.0 and metrics["deadlock"] == 0.0


def test_three_vehicles_cross_and_merge_without_collision():
    metrics, log = run("t-junction-3", 5.0, 0)
    assert log.num_vehicles == 3
    assert metrics["collision"] == 0.0 and metrics["reached_fraction"] == 1.0


def test_the_same_run_twice_gives_the_same_bits():
    _, first = run("lane-merge", 2.5, 4)
    _, second = run("lane-merge", 2.5, 4)
    assert np.array_equal(first.states, second.states)
    assert np.array_equal(first.plan_states, second.plan_states)
    assert np.array_equal(first.prediction_means, second.prediction_means)
