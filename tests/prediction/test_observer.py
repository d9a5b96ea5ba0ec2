"""The goal observer: predictions and the Bayes belief update against hand computations."""

import numpy as np
import pytest

from pa_compare.prediction.observer import GoalObserver, GoalObserverConfig, constant_velocity_means


def test_constant_velocity_means_head_for_each_goal_and_stop_there():
    goals = np.array([[3.0, 4.0], [0.0, -1.0]])
    means = constant_velocity_means(np.zeros(2), goals, speed_mps=1.0, dt_s=1.0, horizon_steps=6)
    assert means.shape == (6, 2, 2)
    np.testing.assert_allclose(means[0, 0], [0.6, 0.8])
    np.testing.assert_allclose(means[4:, 0], [[3.0, 4.0], [3.0, 4.0]])  # 5 m away: reached at k = 5
    np.testing.assert_allclose(means[:, 1], np.broadcast_to([0.0, -1.0], (6, 2)))  # 1 m away


def test_prediction_weights_are_the_prior_at_the_start():
    observer = GoalObserver(GoalObserverConfig())
    prediction = observer.predict(np.zeros(2))
    np.testing.assert_allclose(prediction.weights, np.tile([0.7, 0.3], (20, 1)))
    np.testing.assert_allclose(prediction.covariances[3, 1], 0.09 * np.eye(2))


def test_belief_update_matches_a_hand_computation():
    config = GoalObserverConfig(
        goals=((20.0, 10.0), (20.0, -10.0)), prior=(0.7, 0.3), likelihood_std_m=0.8, predicted_speed_mps=1.0, dt_s=0.2
    )
    observer = GoalObserver(config)
    prediction = observer.predict(np.zeros(2))
    observed = np.array([0.2, -0.05])
    # Hand computation: one-step means are 0.2 m along each unit goal direction.
    unit = np.array([20.0, 10.0]) / np.hypot(20.0, 10.0)
    mean_a, mean_b = 0.2 * unit, 0.2 * unit * [1, -1]
    like_a = np.exp(-np.sum((observed - mean_a) ** 2) / (2 * 0.64))
    like_b = np.exp(-np.sum((observed - mean_b) ** 2) / (2 * 0.64))
    expected_b = 0.3 * like_b / (0.7 * like_a + 0.3 * like_b)
    beliefs = observer.update(prediction, observed)
    assert beliefs[1] == pytest.approx(expected_b, rel=1e-12)
    assert beliefs.sum() == pytest.approx(1.0)


def test_belief_never_underflows_and_can_recover():
    observer = GoalObserver(GoalObserverConfig(likelihood_std_m=0.05))
    for _ in range(400):  # drive the belief in B far below what a float64 probability can hold
        prediction = observer.predict(np.zeros(2))
        observer.update(prediction, prediction.means[0, 0])
    assert observer._log_beliefs[1] < -800 and np.isfinite(observer._log_beliefs).all()
    assert observer.beliefs[0] == 1.0
    for _ in range(800):
        prediction = observer.predict(np.zeros(2))
        observer.update(prediction, prediction.means[0, 1])
    assert observer.beliefs[1] > 0.99


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"prior": (0.5, 0.6)}, "prior"),
        ({"prior": (1.0,)}, "prior"),
        ({"likelihood_std_m": 0.0}, "likelihood_std_m"),
        ({"goals": ((1.0, 2.0, 3.0),)}, "goals"),
        ({"predicted_speed_mps": float("nan")}, "predicted_speed_mps"),
    ],
)
def test_bad_observer_config_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        GoalObserverConfig(**kwargs)
