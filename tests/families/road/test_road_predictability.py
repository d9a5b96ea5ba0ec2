"""Issue 13 on the road: ``mean_prediction_kl`` on a hand-built log, and lambda_t in the episode log.

Oracle for the metric: the closed-form KL of two 2-D Gaussians,
``KL(N(x, q^2 I) || N(mu, s^2 I)) = q^2 / s^2 - 1 + |x - mu|^2 / (2 s^2) + 2 ln(s / q)``, ``q = 0.1 m``.
"""

from dataclasses import replace

import numpy as np
import pytest

from pa_compare.experiment.sweep import Run
from pa_compare.families.road.episode import run_road_episode
from pa_compare.families.road.metrics import mean_prediction_kl, prediction_kls, road_metrics
from pa_compare.families.road.scenario import make_road_scenario
from tests.road_fakes import HORIZON, road_log, states_from


def _kl(distance: float, std: float, planned: float = 0.1) -> float:
    return planned**2 / std**2 - 1.0 + distance**2 / (2 * std**2) + 2 * np.log(std / planned)


def test_mean_prediction_kl_compares_each_next_position_with_the_one_step_prediction_made_before():
    steps = 4
    x = np.stack((np.arange(steps + 1) * 1.0, np.arange(steps + 1) * 2.0), axis=1)  # (T + 1, 2)
    log = road_log(states_from(x, np.zeros_like(x), np.zeros_like(x), np.ones_like(x)))
    means = np.zeros((steps, 2, HORIZON, 2))
    # Vehicle 0 is predicted exactly at its next position; vehicle 1 0.5 m off to the side, std 0.5 m.
    means[:, 0, 0] = np.stack((x[1:, 0], np.zeros(steps)), axis=1)
    means[:, 1, 0] = np.stack((x[1:, 1], np.full(steps, 0.5)), axis=1)
    means[:, :, 1:] = 99.0  # later horizon steps are not scored
    covariances = np.tile(np.eye(2), (steps, 2, HORIZON, 1, 1))
    covariances[:, 0, 0] *= 0.1**2
    covariances[:, 1, 0] *= 0.5**2
    log = replace(log, prediction_means=means, prediction_covariances=covariances)
    kls = prediction_kls(log)
    assert kls.shape == (steps, 2)
    np.testing.assert_allclose(kls[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(kls[:, 1], _kl(0.5, 0.5))
    assert mean_prediction_kl(log) == pytest.approx(_kl(0.5, 0.5) / 2)
    assert road_metrics(log)["mean_prediction_kl"] == pytest.approx(_kl(0.5, 0.5) / 2)


def test_a_prediction_one_step_late_costs_more_than_the_right_one():
    steps = 3
    x = np.repeat((np.arange(steps + 1) * 1.0)[:, None], 2, axis=1)
    log = road_log(states_from(x, np.zeros_like(x), np.zeros_like(x), np.ones_like(x)))
    right = np.zeros((steps, 2, HORIZON, 2))
    right[:, :, 0, 0] = x[1:]
    late = right.copy()
    late[:, :, 0, 0] = x[:-1]  # predicts the current position, not the next one
    covariances = np.tile(0.3**2 * np.eye(2), (steps, 2, HORIZON, 1, 1))
    on_time = mean_prediction_kl(replace(log, prediction_means=right, prediction_covariances=covariances))
    delayed = mean_prediction_kl(replace(log, prediction_means=late, prediction_covariances=covariances))
    assert on_time == pytest.approx(_kl(0.0, 0.3))
    assert delayed == pytest.approx(_kl(1.0, 0.3))


@pytest.mark.parametrize("kind, parameter", [("fixed", 2.5), ("adaptive", 0.5), ("lexicographic", 0.2)])
def test_the_road_log_holds_each_plans_lambda(kind, parameter):
    scenario = replace(make_road_scenario("t-junction"), max_time_s=1.0)
    metrics, log = run_road_episode(Run("t-junction", "mppi", parameter, 0, 0, kind), {"t-junction": scenario})
    assert log.predictability_lambdas.shape == (log.num_steps, log.num_vehicles)
    assert np.isfinite(metrics["mean_prediction_kl"]) and metrics["mean_prediction_kl"] >= 0
    if kind == "fixed":
        np.testing.assert_array_equal(log.predictability_lambdas, 2.5)
    else:  # adaptive: lambda_t; lexicographic (constrained rule): lambda*; both move online
        assert np.all(np.isfinite(log.predictability_lambdas)) and np.all(log.predictability_lambdas >= 0)
        assert np.ptp(log.predictability_lambdas) > 0
