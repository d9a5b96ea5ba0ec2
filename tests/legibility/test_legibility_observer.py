"""The Boltzmann observer: prior at the start, path independence, the two lines of the A/B geometry,
and its first-order equivalence with the single-agent Bayes observer."""

import numpy as np
import pytest

from legibility.observer import BoltzmannObserver, observer_equivalent_beta
from pa_compare.prediction.observer import GoalObserver, GoalObserverConfig

A, B = np.array([20.0, 10.0]), np.array([20.0, -10.0])
START = np.zeros(2)


def ab_observer(beta=0.3125, prior=(0.7, 0.3)):
    return BoltzmannObserver.for_goals([A, B], prior, START, beta)


def random_goals_observer(rng, goals=4):
    prior = rng.dirichlet(np.ones(goals))
    return BoltzmannObserver.for_goals(
        rng.uniform(-20, 20, (goals, 2)), prior, rng.uniform(-5, 5, 2), rng.uniform(0.1, 2.0)
    )


def test_the_posterior_equals_the_prior_at_the_start():
    rng = np.random.default_rng(0)
    for _ in range(20):
        observer = random_goals_observer(rng)
        np.testing.assert_allclose(observer.posterior(np.asarray(observer.start_position)), observer.prior, rtol=1e-12)


def sequential_posterior(observer, path, step_cost):
    """A second implementation: Bayes along the path with the Boltzmann path likelihood.

    Each step multiplies choice c's weight by ``exp(-beta (step_cost(c, x_t, x_{t+1}) + V_c(x_{t+1}) - V_c(x_t)))``,
    the likelihood of the step for an agent that is noisily optimal for c.
    """
    log_belief = np.log(np.asarray(observer.prior))
    for here, there in zip(path[:-1], path[1:]):
        values = observer.cost_to_go(there) - observer.cost_to_go(here)
        log_belief = log_belief - observer.beta * (step_cost(here, there) + values)
    belief = np.exp(log_belief - log_belief.max())
    return belief / belief.sum()


def random_path(rng, start, end, points=25):
    """A wiggly path from ``start`` to ``end``."""
    s = np.linspace(0, 1, points)[:, None]
    wiggle = np.sin(np.pi * s * rng.integers(1, 4, size=2)) * rng.normal(0, 3, 2)
    return start + s * (end - start) + wiggle


def test_the_posterior_is_path_independent_when_the_running_cost_is_goal_independent():
    rng = np.random.default_rng(1)
    observer = random_goals_observer(rng, goals=3)
    end = rng.uniform(-10, 10, 2)
    length = lambda here, there: np.linalg.norm(there - here) * np.ones(3)  # noqa: E731
    beliefs = [
        sequential_posterior(observer, random_path(rng, np.asarray(observer.start_position), end), length)
        for _ in range(4)
    ]
    for belief in beliefs:
        np.testing.assert_allclose(belief, observer.posterior(end), rtol=1e-9)


def test_path_independence_fails_for_a_goal_dependent_running_cost():
    # The check above can fail: a running cost that differs per goal makes the path matter.
    rng = np.random.default_rng(2)
    observer = random_goals_observer(rng, goals=3)
    end = rng.uniform(-10, 10, 2)
    weights = np.array([1.0, 2.0, 3.0])
    goal_dependent = lambda here, there: np.linalg.norm(there - here) * weights  # noqa: E731
    first, second = (
        sequential_posterior(observer, random_path(rng, np.asarray(observer.start_position), end), goal_dependent)
        for _ in range(2)
    )
    assert not np.allclose(first, second, rtol=1e-3)


def test_the_belief_in_b_rises_monotonically_along_the_straight_line_to_b():
    line = START + np.linspace(0, 1, 200)[:, None] * (B - START)
    belief_in_b = ab_observer().posterior(line)[:, 1]
    assert np.all(np.diff(belief_in_b) > 0)
    # The Bayes observer of the experiment agrees (its modes stop at the goals; stay short of B).
    bayes = GoalObserver(GoalObserverConfig())
    beliefs = [bayes.beliefs[1]]
    for here, there in zip(line[:-1], line[1:150]):
        beliefs.append(bayes.update(bayes.predict(here), there)[1])
    assert np.all(np.diff(beliefs) > 0)


def test_the_belief_is_constant_along_the_bisector():
    bisector = np.stack((np.linspace(0, 30, 100), np.zeros(100)), axis=1)
    np.testing.assert_allclose(ab_observer().posterior(bisector), np.tile([0.7, 0.3], (100, 1)), rtol=1e-12)
    bayes = GoalObserver(GoalObserverConfig())
    for here, there in zip(bisector[:-1], bisector[1:60]):
        np.testing.assert_allclose(bayes.update(bayes.predict(here), there), [0.7, 0.3], rtol=1e-12)


def smooth_path(rng, duration_s, dt_s):
    """A random smooth path in the half-plane x in [0, 10] (far from both goals), speed about 1.2 m/s."""
    t = np.arange(0.0, duration_s + dt_s / 2, dt_s)[:, None]
    frequencies, phases, amplitudes = rng.uniform(0.1, 0.4, 2), rng.uniform(0, 2 * np.pi, 2), rng.uniform(1, 3, 2)
    lateral = np.sum(amplitudes * np.sin(frequencies * t + phases), axis=1) - np.sum(amplitudes * np.sin(phases))
    return np.stack((1.0 * t[:, 0], lateral), axis=1)


def bayes_minus_boltzmann_log_odds(path, dt_s, speed_mps=1.0, likelihood_std_m=0.8):
    """Final log-odds of B vs A: the Bayes observer's minus the Boltzmann model's (beta = v dt / sigma^2)."""
    config = GoalObserverConfig(predicted_speed_mps=speed_mps, likelihood_std_m=likelihood_std_m, dt_s=dt_s)
    bayes = GoalObserver(config)
    for here, there in zip(path[:-1], path[1:]):
        belief = bayes.update(bayes.predict(here), there)
    boltzmann = ab_observer(beta=observer_equivalent_beta(speed_mps, dt_s, likelihood_std_m))
    log_posterior = boltzmann.log_posterior(path[-1])
    bayes_log_odds = np.log(belief[1] / belief[0])
    return bayes_log_odds - (log_posterior[1] - log_posterior[0]), bayes_log_odds - np.log(0.3 / 0.7)


@pytest.mark.parametrize("seed", range(5))
def test_bayes_and_boltzmann_observers_agree_to_first_order_in_the_step(seed):
    errors = []
    for dt_s in (0.2, 0.1, 0.05):
        path = smooth_path(np.random.default_rng(seed), duration_s=8.0, dt_s=dt_s)
        error, change = bayes_minus_boltzmann_log_odds(path, dt_s)
        # Both scale with beta (proportional to dt): compare relative to the log-odds change.
        errors.append(abs(error / change))
    assert errors[0] < 0.05  # within 5% at the experiment's step
    # First order: halving the step halves the relative error.
    for coarse, fine in zip(errors[:-1], errors[1:]):
        assert 0.35 < fine / coarse < 0.65


def test_observer_rejects_bad_input():
    with pytest.raises(ValueError, match="beta"):
        ab_observer(beta=0.0)
    with pytest.raises(ValueError, match="prior"):
        ab_observer(prior=(0.7, 0.7))
    with pytest.raises(ValueError, match="via_points"):
        BoltzmannObserver.for_goals([A], (1.0,), START, 1.0)
