"""Closed-loop behaviour of the road scenarios at the calibrated defaults (seeded), against the paper's
qualitative result: deadlocks at lambda = 0 that vanish at lambda > 0, the convention of the
predictor (right of way goes first) adopted, no collisions.

The T-junction deadlock trend is pinned as a rate over seeds (marked ``slow``; ``.ci/run`` runs it in
its own step), not on one seed, so a numerical change that flips a single seed does not break it.
Measured (``t-junction``, MPPI, defaults, seeds 0-29, 15 s episodes): lambda = 0 deadlocks in
9 of 30 runs (seeds 2, 6, 8, 9, 11, 13, 22, 24, 29; docs/design.md, "Table 2: what we get"), lambda = 5
in none, with no collision and the main road first in all 30. In seeds 0-19 (the ones pinned here)
lambda = 0 deadlocks in 6 of 20, and every deadlock is detected by 9.2 s (the stall starts at 5.2-6.2 s
and lasts the 3 s ``deadlock_time_s``), so the pinned episodes last 12 s instead of 15 s. The other
tests here run one or two full episodes each.
"""

from dataclasses import replace

import numpy as np
import pytest

from pa_compare.experiment.sweep import Run
from pa_compare.families.road.episode import run_road_episode
from pa_compare.families.road.scenario import make_road_scenario

TREND_SEEDS = tuple(range(20))
TREND_MAX_TIME_S = 12.0  # every measured lambda = 0 deadlock is detected by 9.2 s


def run(scenario: str, lambda_value: float, seed: int):
    return run_road_episode(Run(scenario, "mppi", lambda_value, seed, 0))


@pytest.fixture(scope="module")
def t_junction_trend():
    """``{(lambda, seed): (metrics, log)}`` of 12 s T-junction episodes at lambda 0 and 5, seeds 0-19."""
    scenarios = {"t-junction": replace(make_road_scenario("t-junction"), max_time_s=TREND_MAX_TIME_S)}
    return {
        (lambda_value, seed): run_road_episode(Run("t-junction", "mppi", lambda_value, seed, 0), scenarios)
        for lambda_value in (0.0, 5.0)
        for seed in TREND_SEEDS
    }


@pytest.mark.slow
def test_the_t_junction_deadlocks_at_lambda_0_in_a_fair_share_of_seeds_in_front_of_the_conflict_point(
    t_junction_trend,
):
    deadlocked = [seed for seed in TREND_SEEDS if t_junction_trend[0.0, seed][0]["deadlock"] == 1.0]
    # Measured 6 of 20 (30% over 30 seeds); at least 3 of 20 leaves room for a few seeds to flip.
    assert len(deadlocked) >= 3, deadlocked
    assert all(t_junction_trend[0.0, seed][0]["collision"] == 0.0 for seed in TREND_SEEDS)
    for seed in deadlocked:
        metrics, log = t_junction_trend[0.0, seed]
        first, second, first_s, second_s = log.conflicts[0]
        # Both stand short of the crossing at the end: neither went through.
        assert log.progress_m[-1, first] < first_s and log.progress_m[-1, second] < second_s, seed
        assert np.all(log.states[-1, :, 3] < log.deadlock_speed_mps), seed
        assert np.isnan(metrics["priority_first"]), seed


@pytest.mark.slow
def test_at_lambda_5_no_seed_deadlocks_and_the_main_road_goes_first(t_junction_trend):
    # Measured: 0 of 30 deadlocks, 0 collisions, the main road first in all 30.
    for seed in TREND_SEEDS:
        metrics, _ = t_junction_trend[5.0, seed]
        assert metrics["deadlock"] == 0.0 and metrics["collision"] == 0.0, seed
        assert metrics["priority_first"] == 1.0, seed
    # The seeds that deadlock at lambda = 0 flow at lambda = 5 and get further.
    for seed in TREND_SEEDS:
        if t_junction_trend[0.0, seed][0]["deadlock"] == 1.0:
            assert t_junction_trend[5.0, seed][0]["distance_m"] > 2 * t_junction_trend[0.0, seed][0]["distance_m"]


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


class ConstantVelocityModel:
    """A stand-in for a learned road predictor: every vehicle keeps its speed along its heading, one
    Gaussian per step. Counts its calls so the test can check how the closed loop uses it."""

    def __init__(self, horizon_steps: int, dt_s: float) -> None:
        self.horizon_steps, self.dt_s = horizon_steps, dt_s
        self.resets, self.calls = 0, 0

    def reset(self) -> None:
        self.resets += 1

    def predict(self, joint_state):
        from pa_compare.core.types import Prediction
        from pa_compare.prediction.road import RoadPredictions

        self.calls += 1
        times = self.dt_s * np.arange(1, self.horizon_steps + 1)
        predictions, headings, modes = [], [], []
        for x, y, yaw, speed, _ in joint_state:
            means = np.stack((x + speed * np.cos(yaw) * times, y + speed * np.sin(yaw) * times), axis=1)
            predictions.append(Prediction.gaussian(means, (0.5 + 0.5 * times)[:, None, None] ** 2 * np.eye(2)))
            headings.append(np.full(self.horizon_steps, yaw))
            modes.append(np.stack((means, means)))
        return RoadPredictions(tuple(predictions), np.array(headings), np.ones(len(joint_state)), np.array(modes))


def test_a_different_prediction_model_plugs_into_the_closed_loop():
    from pa_compare.families.road.closed_loop import make_road_predictor, simulate_road
    from pa_compare.families.road.episode import make_vehicle_planners

    scenario = replace(make_road_scenario("t-junction"), max_time_s=1.0)
    model = ConstantVelocityModel(scenario.horizon_steps, scenario.dt_s)
    planners = make_vehicle_planners(scenario, "mppi", 2.5, 0)
    log = simulate_road(scenario, planners, scenario.initial_states(0), prediction_model=model)
    assert model.resets == 1 and model.calls == log.num_steps
    # What the planners were given is what the model said, step by step.
    for step in (0, log.num_steps - 1):
        expected = model.predict(log.states[step]).means
        np.testing.assert_allclose(log.prediction_means[step], expected, rtol=0, atol=1e-12)
    # Conflict points come from the roads, so "who went first" is scored whatever model predicted.
    rule_based = make_road_predictor(scenario)
    assert log.conflicts == tuple((c.first, c.second, c.first_s_m, c.second_s_m) for c in rule_based.conflicts)
