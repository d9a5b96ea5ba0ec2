"""Closed-loop behaviour of the road scenarios at the calibrated defaults (seeded), against the paper's
qualitative result: deadlocks at lambda = 0 that vanish at lambda > 0, the convention of the
predictor (right of way goes first) adopted, no collisions. Each test runs one or two full episodes."""

import numpy as np
import pytest

from pa_compare.experiment.sweep import Run
from pa_compare.families.road.episode import run_road_episode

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
    from dataclasses import replace

    from pa_compare.families.road.closed_loop import make_road_predictor, simulate_road
    from pa_compare.families.road.episode import make_vehicle_planners
    from pa_compare.families.road.scenario import make_road_scenario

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
