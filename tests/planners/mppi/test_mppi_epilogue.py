"""The unicycle planner's compiled epilogue (``planners/mppi/kernel.py``: ``plan_cost_terms``,
``heaviest_distinct``, ``_pairwise_sum``) is the numpy code it replaced, bit for bit.

Oracles: ``np.sum`` itself, the numpy evaluator ``evaluate_cost_terms`` (the reference whose values are
recorded), ``planner.heaviest`` (numpy's ``argpartition`` and stable sort), and, for whole plans, the
numpy epilogue of before written out here (``unicycle_rollout``, the evaluator, ``heaviest``,
``shift_one_step``) applied to the planner's own last samples and weights.
"""

import numpy as np
import pytest

from pa_compare.compiled.rollouts import unicycle_rollout
from pa_compare.core.horizon import shift_one_step
from pa_compare.core.types import Obstacles, PlanningProblem, Prediction
from pa_compare.costs.unicycle import CostConfig, PredictabilityTables, evaluate_cost_terms
from pa_compare.prediction.observer import GoalObserver, GoalObserverConfig
from planners.mppi.kernel import _pairwise_sum, heaviest_distinct, plan_cost_terms
from planners.mppi.planner import MPPIConfig, MPPIPlanner, heaviest

TERMS = ("goal", "control_effort", "collision", "predictability")


def wide_range_values(rng, count):
    """Numbers spread over 16 decades, so that any other order of the additions rounds differently."""
    return rng.standard_normal(count) * 10.0 ** rng.integers(-8, 8, count)


def test_pairwise_sum_is_numpys_sum_bit_for_bit():
    """Every length class (below 8, up to 128, the split halves above), at an offset into the array;
    a plain running sum of the same numbers differs in most cases, so the test can tell the orders apart."""
    rng = np.random.default_rng(0)
    differs_from_running_sum = 0
    lengths = [*range(0, 140), 255, 256, 257, 700, 1031, 4099]
    for length in lengths:
        values = wide_range_values(rng, length + 3)
        expected = np.sum(values[3:])
        assert _pairwise_sum(values, 3, length) == expected, length
        running = 0.0
        for value in values[3:]:
            running += value
        differs_from_running_sum += running != expected
    assert differs_from_running_sum > len(lengths) // 2


def random_case(rng, horizon, modes, obstacles, weight):
    """A trajectory, a problem and a cost whose every term is active (the KL ``weighted``)."""
    controls = rng.standard_normal((horizon, 2)) * 10.0 ** rng.integers(-2, 2)
    state = rng.standard_normal(3)
    weights = rng.random((horizon, modes))
    weights /= weights.sum(axis=1, keepdims=True)
    factors = rng.standard_normal((horizon, modes, 2, 2)) * 0.3
    covariances = factors @ factors.transpose(0, 1, 3, 2) + 0.05 * np.eye(2)
    prediction = Prediction(weights, rng.standard_normal((horizon, modes, 2)) * 3.0, covariances)
    obstacle_set = (
        Obstacles(rng.standard_normal((horizon, obstacles, 2)) * 2.0, rng.random(obstacles) * 3.0)
        if obstacles
        else None
    )
    problem = PlanningProblem(state, rng.standard_normal(2) * 10.0, prediction, obstacle_set)
    cost = CostConfig(
        goal_weight=float(rng.random() * 2),
        goal_smoothing_m=float(rng.random()),
        control_effort_weights=(float(rng.random()), float(rng.random())),
        collision_weight=float(rng.random() * 100),
        predictability_weight=weight,
        discount=float(0.05 + 0.95 * rng.random()),
        planned_position_std_m=float(0.05 + 0.3 * rng.random()),
        kl_method="weighted",
    )
    return unicycle_rollout(state, controls, 0.2), controls, problem, cost


@pytest.mark.parametrize("weight", [0.0, 3.7])
def test_plan_cost_terms_equal_the_numpy_evaluator_bit_for_bit(weight):
    """Horizons across numpy's summation classes (1 to 140 steps), 1 to 10 modes (pairwise over
    modes from 8 on), 0 to 3 obstacles, the KL on and off."""
    rng = np.random.default_rng(1 + int(weight))
    for case in range(150):
        horizon, modes, obstacles = int(rng.integers(1, 141)), int(rng.integers(1, 11)), case % 4
        states, controls, problem, cost = random_case(rng, horizon, modes, obstacles, weight)
        tables = (
            PredictabilityTables.build(problem.ego_prediction, cost, horizon)
            if weight
            else PredictabilityTables.disabled(horizon)
        )
        expected = evaluate_cost_terms(states, controls, problem, cost, tables=tables)
        centres = problem.obstacles.centres if obstacles else np.zeros((horizon, 0, 2))
        radii = problem.obstacles.radii if obstacles else np.zeros(0)
        got = plan_cost_terms(
            states, controls, problem.goal, cost.goal_weight, cost.goal_smoothing_m,
            np.array(cost.control_effort_weights), np.ascontiguousarray(centres), radii, cost.collision_weight,
            weight, cost.discount ** np.arange(1, horizon + 1), np.ascontiguousarray(tables.weights),
            np.ascontiguousarray(tables.means), np.ascontiguousarray(tables.precisions),
            np.ascontiguousarray(tables.offsets),
        )  # fmt: skip
        for name, value in zip(TERMS, got, strict=True):
            assert value == float(expected[name]), (case, name, value, float(expected[name]))


def test_heaviest_distinct_is_numpys_selection_or_declines_on_ties():
    """Unique answers equal ``heaviest``; with a tie among the ``R + 1`` largest, or a NaN, it declines."""
    rng = np.random.default_rng(2)
    answered = declined = 0
    for case in range(600):
        samples = int(rng.integers(1, 500))
        count = int(rng.integers(1, samples + 1))
        weights = rng.random(samples) if case % 2 else np.round(rng.random(samples), 2)  # rounded: ties
        order = np.empty(count, dtype=np.intp)
        ranked = np.sort(weights)[::-1][: count + 1]
        tie = bool(np.any(ranked[1:] == ranked[:-1]))
        assert heaviest_distinct(weights, order) == (not tie), case
        if tie:
            declined += 1
        else:
            answered += 1
            np.testing.assert_array_equal(order, heaviest(weights, count))
    assert answered > 100 and declined > 100
    assert not heaviest_distinct(np.array([0.5, np.nan, 0.2]), np.empty(1, dtype=np.intp))


GOAL = np.array([20.0, -10.0])


def closed_loop_problem(horizon, position, obstacles):
    prediction = GoalObserver(GoalObserverConfig(horizon_steps=horizon)).predict(np.asarray(position))
    blocking = Obstacles(np.tile([[1.0, 0.1], [2.0, -0.4]], (horizon, 1, 1)), np.array([0.8, 1.2]))
    return PlanningProblem(np.array([*position, 0.1]), GOAL, prediction, blocking if obstacles else None)


@pytest.mark.parametrize(
    ("kl_method", "weight", "obstacles", "noise", "correlation", "logged"),
    [
        ("weighted", 4.0, True, "numpy", 0.0, 32),
        ("weighted", 4.0, False, "philox", 0.7, 32),
        ("weighted", 0.0, True, "numpy", 0.7, 300),
        ("variational", 4.0, True, "philox", 0.0, 300),  # the evaluator's own path (no compiled variational KL)
    ],
)
def test_plans_equal_the_numpy_epilogue_bit_for_bit(kl_method, weight, obstacles, noise, correlation, logged):
    """Planned states, the cost breakdown, the logged rollouts and their weights, and the next warm
    start, over steps with a ``reset``. Logging all 300 samples, the first step after each reset has
    tied weights (the nominal is the zero action, samples 0 and 1 are equal), so numpy's ``heaviest``
    answers there; logging 32, the compiled selection answers."""
    horizon = 12
    cost = CostConfig(
        control_effort_weights=(0.3, 0.7), collision_weight=50.0, predictability_weight=weight, kl_method=kl_method
    )
    config = MPPIConfig(
        num_samples=300,
        horizon_steps=horizon,
        warmup_iterations=1,
        noise=noise,
        noise_correlation=correlation,
        num_logged_rollouts=logged,
    )
    planner = MPPIPlanner(config, cost)
    position, tied_steps = (0.0, 0.0), 0
    for step in range(4):
        if step == 2:
            planner.reset()
        problem = closed_loop_problem(horizon, position, obstacles)
        plan = planner.plan(problem)
        np.testing.assert_array_equal(plan.states, unicycle_rollout(problem.state, plan.controls, config.dt_s))
        tables = (
            PredictabilityTables.build(problem.ego_prediction, cost, horizon)
            if weight
            else PredictabilityTables.disabled(horizon)
        )
        expected = evaluate_cost_terms(plan.states, plan.controls, problem, cost, tables=tables)
        assert plan.cost_breakdown == {name: float(value) for name, value in expected.items()}
        weights, samples = planner._weights, planner._controls  # the last (only) iteration's
        order = heaviest(weights, config.num_logged_rollouts)
        tied_steps += not heaviest_distinct(weights, np.empty(config.num_logged_rollouts, dtype=np.intp))
        expected_rollouts = unicycle_rollout(problem.state, samples[:, :, order].transpose(2, 0, 1), config.dt_s)
        np.testing.assert_array_equal(plan.rollouts, expected_rollouts)
        np.testing.assert_array_equal(plan.rollout_weights, weights[order])
        np.testing.assert_array_equal(planner.nominal_controls, shift_one_step(plan.controls))
        position = tuple(plan.states[1, :2])
    # Logging all samples, numpy answers at least after each reset (here, with the weights of the
    # default temperature underflowing to 0, at every step); logging 32, the compiled selection does.
    assert tied_steps >= 2 if logged == config.num_samples else tied_steps < 4
