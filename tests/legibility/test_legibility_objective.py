"""The legibility objective: log-odds identity, descent direction, argmin, numpy/CasADi parity, bad input."""

import casadi
import numpy as np
import pytest
from scipy.optimize import minimize

from legibility.objective import (
    LegibilityConfig,
    LegibilityTerm,
    goal_legibility_term,
    passing_side_legibility_term,
)
from legibility.observer import BoltzmannObserver
from pa_compare.planning.interface import CandidateGoals

A, B = (20.0, 10.0), (20.0, -10.0)


def ab_goals(**changes):
    settings = dict(
        positions=(A, B), true_goal_index=1, prior=(0.7, 0.3), start_position=(0.0, 0.0), goal_tolerance_m=0.7
    )
    settings.update(changes)
    return CandidateGoals(**settings)


def random_term(rng, goals=3, **config):
    positions = tuple(map(tuple, rng.uniform(-20, 20, (goals, 2))))
    candidate = CandidateGoals(
        positions, int(rng.integers(goals)), tuple(rng.dirichlet(np.ones(goals))), tuple(rng.uniform(-3, 3, 2)), 0.1
    )
    settings = dict(alpha=rng.uniform(0.2, 3.0), legibility_weight=rng.uniform(0.1, 3.0), beta=rng.uniform(0.1, 2.0))
    settings.update(config)
    return goal_legibility_term(candidate, LegibilityConfig(**settings))


def test_with_two_goals_the_log_odds_bracket_is_v_b_minus_v_a():
    term = goal_legibility_term(ab_goals())
    points = np.random.default_rng(0).uniform(-30, 30, (100, 2))
    closed_form = np.linalg.norm(points - B, axis=-1) - np.linalg.norm(points - A, axis=-1)
    np.testing.assert_allclose(term.legibility_cost(points), closed_form, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_the_log_odds_bracket_is_minus_log_odds_over_beta_plus_a_constant(seed):
    # Oracle: the Boltzmann posterior computed directly, log P(*) - log sum_{c != *} P(c).
    rng = np.random.default_rng(seed)
    term = random_term(rng, goals=4)
    points = rng.uniform(-25, 25, (200, 2))
    log_posterior = term.observer.log_posterior(points)
    others = np.delete(log_posterior, term.true_index, axis=-1)
    log_odds = log_posterior[:, term.true_index] - np.log(np.sum(np.exp(others), axis=-1))
    residual = term.legibility_cost(points) + log_odds / term.observer.beta
    np.testing.assert_allclose(residual, residual[0], atol=1e-9 * (1 + abs(residual[0])))


def test_the_dragan_bracket_is_one_minus_the_posterior_of_the_true_goal():
    rng = np.random.default_rng(3)
    term = random_term(rng, form="dragan")
    points = rng.uniform(-25, 25, (50, 2))
    np.testing.assert_allclose(term.legibility_cost(points), 1 - term.observer.posterior(points)[:, term.true_index])


def finite_difference_gradient(function, point, step=1e-6):
    return np.array([(function(point + step * e) - function(point - step * e)) / (2 * step) for e in np.eye(2)])


def test_the_descent_direction_of_the_log_odds_cost_at_the_start_points_away_from_a():
    term = goal_legibility_term(ab_goals())
    start = np.zeros(2)
    gradient = finite_difference_gradient(lambda x: term.legibility_cost(x), start)
    unit = lambda v: np.asarray(v) / np.linalg.norm(v)  # noqa: E731
    # Closed form: grad (V_B - V_A) = u_A - u_B, with u_g the unit vector from x toward g.
    np.testing.assert_allclose(gradient, unit(A) - unit(B), atol=1e-8)
    assert np.dot(-gradient, A) < 0  # the descent direction points away from A
    # The full stage cost (alpha V_B included) descends toward B's side but turned further from A
    # than the straight line to B is: a smaller cosine with the direction of A.
    full = finite_difference_gradient(lambda x: term.stage_cost(x[None, :])[0], start)
    assert np.dot(unit(-full), unit(A)) < np.dot(unit(B), unit(A))
    assert np.dot(-full, B) > 0


@pytest.mark.parametrize("form", ["log_odds", "dragan"])
@pytest.mark.parametrize("seed", range(4))
def test_the_argmin_of_the_stage_cost_is_the_true_goal_for_positive_alpha(seed, form):
    rng = np.random.default_rng(seed)
    term = random_term(rng, goals=3, form=form)
    true_goal = np.asarray(term.observer.via_points[term.true_index])
    cost = lambda x: float(term.stage_cost(np.asarray(x)[None, :])[0])  # noqa: E731
    # Property at many random points: nothing beats the true goal.
    points = rng.uniform(-40, 40, (5000, 2))
    assert np.all(term.stage_cost(points[:, None, :])[:, 0] >= cost(true_goal) - 1e-9)
    # And a local optimiser from random starts converges to it.
    for start in rng.uniform(-30, 30, (3, 2)):
        result = minimize(cost, start, method="Nelder-Mead", options={"xatol": 1e-7, "fatol": 1e-10, "maxiter": 4000})
        np.testing.assert_allclose(result.x, true_goal, atol=1e-3)


def test_at_alpha_zero_the_whole_ray_beyond_b_would_be_optimal():
    # Why alpha > 0 is enforced: the legibility bracket alone is flat along the ray from A through B.
    term = goal_legibility_term(ab_goals())
    beyond = np.asarray(B) + np.outer([0.0, 5.0, 50.0], np.subtract(B, A) / np.linalg.norm(np.subtract(B, A)))
    np.testing.assert_allclose(term.legibility_cost(beyond), -np.linalg.norm(np.subtract(A, B)))
    with pytest.raises(ValueError, match="alpha"):
        LegibilityConfig(alpha=0.0)


def casadi_values(term, points, step):
    position = casadi.SX.sym("p", 2, 1)
    function = casadi.Function("f", [position], [term.symbolic(position, step)])
    return np.array([float(function(point)) for point in points])


PARITY_CASES = {
    "log_odds two goals": lambda rng: goal_legibility_term(ab_goals()),
    "log_odds four goals geometric": lambda rng: random_term(rng, goals=4, schedule="geometric", schedule_decay=0.8),
    "dragan three goals": lambda rng: random_term(rng, goals=3, form="dragan"),
    "dragan geometric": lambda rng: random_term(rng, goals=2, form="dragan", schedule="geometric"),
    "passing side": lambda rng: passing_side_legibility_term((0, 0), (10, 0), (5, 0.3), 1.5, "left"),
    "zero prior goal": lambda rng: goal_legibility_term(
        CandidateGoals(((20, 10), (20, -10), (0, 20)), 1, (0.7, 0.3, 0.0), (0, 0), 0.7)
    ),
}


@pytest.mark.parametrize("case", PARITY_CASES)
def test_numpy_and_symbolic_forms_agree(case):
    rng = np.random.default_rng(7)
    term = PARITY_CASES[case](rng)
    horizon = 6
    positions = rng.uniform(-25, 25, (horizon, 2))
    expected = term.numpy(positions)
    got = np.array([casadi_values(term, positions[k - 1 : k], k)[0] for k in range(1, horizon + 1)])
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-10)
    assert np.ptp(expected) > 0  # the comparison is not between constants


def test_the_geometric_schedule_weights_step_k_by_decay_to_the_k_minus_1():
    term = goal_legibility_term(
        ab_goals(), LegibilityConfig(schedule="geometric", schedule_decay=0.5, legibility_weight=2.0)
    )
    positions = np.tile([[3.0, -4.0]], (4, 1))
    np.testing.assert_allclose(term.numpy(positions), 2.0 * 0.5 ** np.arange(4) * term.legibility_cost(positions[0]))


def test_the_passing_side_term_pushes_the_start_toward_the_chosen_side():
    # Neighbour straight ahead on the start -> goal line: descent goes left for "left", right for "right".
    for side, sign in (("left", 1.0), ("right", -1.0)):
        term = passing_side_legibility_term((0, 0), (10, 0), (5, 0), 1.0, side)
        gradient = finite_difference_gradient(lambda x: term.legibility_cost(x), np.array([0.0, 0.0]))
        assert sign * -gradient[1] > 0.1
        # And the observer's belief in that side rises when the ego moves that way.
        posterior = term.observer.posterior(np.array([[1.0, sign * 0.5], [1.0, -sign * 0.5]]))[:, term.true_index]
        assert posterior[0] > 0.5 > posterior[1]


def test_bad_input_names_the_field():
    with pytest.raises(ValueError, match="alpha"):
        LegibilityConfig(alpha=-1.0)
    with pytest.raises(ValueError, match="form: unknown form 'legible'; valid: log_odds, dragan"):
        LegibilityConfig(form="legible")
    with pytest.raises(ValueError, match="schedule"):
        LegibilityConfig(schedule="linear")
    with pytest.raises(ValueError, match="true_goal_index"):
        ab_goals(true_goal_index=2)
    with pytest.raises(ValueError, match="goals: entries 0 and 1 are 0.5 m apart"):
        ab_goals(positions=((20.0, 0.0), (20.0, 0.5)))
    observer = BoltzmannObserver.for_goals((A, B), (0.7, 0.3), (0, 0), 0.3125)
    with pytest.raises(ValueError, match="true_goal_index"):
        LegibilityTerm(observer, 5)
    with pytest.raises(ValueError, match="prior"):
        LegibilityTerm(BoltzmannObserver.for_goals((A, B), (0.0, 1.0), (0, 0), 0.3125), 1)
    with pytest.raises(ValueError, match="passing_side"):
        passing_side_legibility_term((0, 0), (10, 0), (5, 0), 1.0, "over")
