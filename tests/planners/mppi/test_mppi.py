"""MPPI: kernel/evaluator parity, importance weights, determinism, bounds, warm start, bad input."""

from dataclasses import replace

import numba
import numpy as np
import pytest
from scipy.special import softmax

from pa_compare.compiled.rollouts import unicycle_rollout
from pa_compare.core.dynamics import ControlBounds
from pa_compare.core.types import Obstacles, PlanningProblem, Prediction
from pa_compare.costs.terms import UNICYCLE_TERMS, term_names, weights_of, with_only
from pa_compare.costs.unicycle import CostConfig, PredictabilityTables, evaluate_cost_terms, total_cost
from pa_compare.prediction.observer import GoalObserver, GoalObserverConfig
from planners.mppi.kernel import (
    SERIES_ROTATION_MAX_ANGLE,
    UnicycleCostInputs,
    _cos_sin_small,
    importance_update,
    rollout_costs,
    sample_controls,
    uses_series_rotation,
)
from planners.mppi.planner import MPPIConfig, MPPIPlanner

GOAL_B = np.array([20.0, -10.0])


def observer_problem(position=(0.0, 0.0), heading=0.0, obstacles=None):
    observer = GoalObserver(GoalObserverConfig())
    prediction = observer.predict(np.asarray(position))
    return PlanningProblem(np.array([*position, heading]), GOAL_B, prediction, obstacles)


def obstacle_problem():
    """Every term active: KL, control effort, and obstacles sitting on the sampled paths."""
    centres = np.tile([[1.0, 0.1], [2.0, -0.4]], (20, 1, 1))
    return observer_problem(obstacles=Obstacles(centres, np.array([0.8, 1.2])))


def kernel_costs(problem, controls, cost, horizon, rotation_by_series=True):
    """The kernel's costs of ``(M, H, 2)`` control sequences (dt 0.2 s), from the planner's own inputs."""
    planner = MPPIPlanner(MPPIConfig(horizon_steps=horizon, dt_s=0.2), cost)
    tables = PredictabilityTables.build(problem.ego_prediction, cost, horizon)
    inputs = planner._kernel_cost_inputs(problem, tables)._replace(rotation_by_series=rotation_by_series)
    costs = np.empty(controls.shape[0])
    rollout_costs(problem.state, np.ascontiguousarray(controls.transpose(1, 2, 0)), inputs, costs)
    return costs


EVERY_TERM = CostConfig(
    control_effort_weights=(0.3, 0.7),
    collision_weight=50.0,
    predictability_weight=4.0,
    planned_position_covariance=((0.02, 0.005), (0.005, 0.01)),
)


def active_controls(count=256):
    """Sampled sequences that drive through ``obstacle_problem``'s obstacles: every term is active."""
    rng = np.random.default_rng(0)
    return ControlBounds().clip(rng.normal([0.8, 0.0], [0.6, 0.8], size=(count, 20, 2)))


@pytest.mark.parametrize("rotation_by_series", [True, False])
@pytest.mark.parametrize("kl_method", ["weighted", "variational"])
def test_kernel_costs_equal_the_numpy_evaluator_with_every_term_active(kl_method, rotation_by_series):
    problem = obstacle_problem()
    cost = replace(EVERY_TERM, kl_method=kl_method)
    controls = active_controls()
    terms = evaluate_cost_terms(unicycle_rollout(problem.state, controls, 0.2), controls, problem, cost)
    assert np.mean(terms["collision"] > 0) > 0.5  # most samples drive through an obstacle
    for name in ("goal", "control_effort", "predictability"):
        assert np.all(terms[name] > 0), name
    got = kernel_costs(problem, controls, cost, 20, rotation_by_series)
    np.testing.assert_allclose(got, total_cost(terms), rtol=1e-11)


@pytest.mark.parametrize("kl_method", ["weighted", "variational"])
@pytest.mark.parametrize("name", term_names(UNICYCLE_TERMS))
def test_each_declared_term_alone_equals_its_numpy_term_in_the_kernel(name, kl_method):
    """Driven by ``UNICYCLE_TERMS``: with every other declared weight zero, the kernel's cost is the
    evaluator's ``name`` term, which is active, and the evaluator's other terms vanish."""
    problem = obstacle_problem()
    cost = with_only(replace(EVERY_TERM, kl_method=kl_method), UNICYCLE_TERMS, name)
    controls = active_controls()
    terms = evaluate_cost_terms(unicycle_rollout(problem.state, controls, 0.2), controls, problem, cost)
    assert tuple(terms) == term_names(UNICYCLE_TERMS)
    assert np.mean(terms[name] > 0) > 0.5, name
    for other in set(terms) - {name}:
        np.testing.assert_array_equal(terms[other], 0.0, err_msg=other)
    got = kernel_costs(problem, controls, cost, 20)
    np.testing.assert_allclose(got, terms[name], rtol=1e-11, atol=1e-12)


def test_the_kernel_computes_no_undeclared_term_and_takes_every_declared_weight():
    # With every declared weight zero the kernel's cost must vanish: a cost it added beyond the
    # declaration would show here.
    problem = obstacle_problem()
    zero = with_only(EVERY_TERM, UNICYCLE_TERMS, "goal")
    zero = replace(zero, goal_weight=0.0)
    np.testing.assert_array_equal(kernel_costs(problem, active_controls(64), zero, 20), 0.0)
    # Every declared weight reaches the kernel under its config name, except lambda, which the
    # predictability tables carry as lambda gamma^k.
    declared = set(weights_of(EVERY_TERM, UNICYCLE_TERMS)) - {"predictability_weight"}
    assert declared <= set(UnicycleCostInputs._fields)


def test_kernel_parity_test_detects_a_wrong_weight():
    # The parity check above must be able to fail: a changed weight shows up.
    problem = obstacle_problem()
    cost = CostConfig(collision_weight=50.0, predictability_weight=4.0, kl_method="weighted")
    controls = np.full((8, 20, 2), [1.0, 0.1])
    terms = evaluate_cost_terms(unicycle_rollout(problem.state, controls, 0.2), controls, problem, cost)
    wrong = kernel_costs(problem, controls, replace(cost, predictability_weight=4.1), 20)
    assert not np.allclose(wrong, total_cost(terms), rtol=1e-6)


def test_importance_update_matches_a_softmax_and_survives_costs_of_1e6():
    rng = np.random.default_rng(1)
    costs = 1e6 + rng.uniform(0, 50, size=300)
    costs[7] = np.nan  # a failed sample gets weight zero instead of poisoning the update
    controls = rng.normal(size=(300, 10, 2))
    weights, nominal = np.empty(300), np.empty((10, 2))
    ess = importance_update(costs, np.ascontiguousarray(controls.transpose(1, 2, 0)), 5.0, weights, nominal)
    finite = np.isfinite(costs)
    expected = np.zeros(300)
    expected[finite] = softmax(-costs[finite] / 5.0)
    np.testing.assert_allclose(weights, expected, rtol=1e-10, atol=1e-300)
    np.testing.assert_allclose(nominal, np.tensordot(expected, controls, axes=1), rtol=1e-10, atol=1e-12)
    assert ess == pytest.approx(1.0 / np.sum(expected**2), rel=1e-10)


def test_importance_update_of_equal_costs_has_full_effective_sample_size():
    weights, nominal = np.empty(50), np.empty((3, 2))
    ess = importance_update(np.full(50, 3.0), np.ones((3, 2, 50)), 1.0, weights, nominal)
    assert ess == pytest.approx(50.0)
    np.testing.assert_allclose(weights, 1 / 50)


def test_samples_include_the_nominal_and_the_zero_action_and_respect_bounds():
    bounds = ControlBounds(low=(0.2, -1.0), high=(1.5, 1.0))
    nominal = np.tile([2.0, 0.5], (12, 1))  # outside the box on purpose
    generators = tuple(np.random.Generator(np.random.SFC64(s)) for s in range(4))
    controls = np.empty((12, 2, 100))
    sample_controls(
        nominal,
        np.linalg.cholesky(np.diag([0.3, 0.3])),
        generators,
        np.asarray(bounds.low),
        np.asarray(bounds.high),
        controls,
    )
    controls = controls.transpose(2, 0, 1)  # (M, H, 2)
    np.testing.assert_array_equal(controls[0], bounds.clip(nominal))
    np.testing.assert_array_equal(controls[1], bounds.clip(np.zeros((12, 2))))
    assert np.all(controls >= np.asarray(bounds.low)) and np.all(controls <= np.asarray(bounds.high))
    spread = controls[2:, :, 1].std()
    assert 0.3 < spread < 0.6  # sqrt(0.3) = 0.55 before clipping at +-1


def test_series_rotation_is_exact_to_rounding_on_its_whole_range():
    angles = np.linspace(-SERIES_ROTATION_MAX_ANGLE, SERIES_ROTATION_MAX_ANGLE, 2001)
    cos_sin = np.array([_cos_sin_small(angle) for angle in angles])
    np.testing.assert_allclose(cos_sin[:, 0], np.cos(angles), rtol=0, atol=1e-15)  # a few ulp of Horner rounding
    np.testing.assert_allclose(cos_sin[:, 1], np.sin(angles), rtol=0, atol=1e-15)  # a few ulp of Horner rounding
    assert uses_series_rotation((0.0, -1.3), (1.6, 1.3), 0.2)
    assert not uses_series_rotation((0.0, -3.0), (1.6, 3.0), 0.2)


def make_planner(**overrides):
    config = MPPIConfig(num_samples=400, temperature=3.0, warmup_iterations=5, **overrides)
    return MPPIPlanner(config, CostConfig(predictability_weight=5.0, kl_method="weighted"))


def test_same_seed_same_plan_and_another_seed_another_plan():
    problem = observer_problem()
    first, second, other = make_planner(seed=3), make_planner(seed=3), make_planner(seed=4)
    for _ in range(3):
        a, b, c = first.plan(problem), second.plan(problem), other.plan(problem)
    np.testing.assert_array_equal(a.controls, b.controls)
    np.testing.assert_array_equal(a.rollouts, b.rollouts)
    assert not np.allclose(a.controls, c.controls)
    first.reset()
    np.testing.assert_array_equal(first.plan(problem).controls, make_planner(seed=3).plan(problem).controls)


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs at least two cores to compare thread counts")
def test_the_thread_count_does_not_change_the_plan():
    problem = observer_problem()
    plans = [make_planner(seed=2, num_threads=threads).plan(problem) for threads in (1, 2, None)]
    for plan in plans[1:]:
        np.testing.assert_array_equal(plan.controls, plans[0].controls)


def test_numba_and_numpy_backends_agree_on_the_same_samples():
    problem = obstacle_problem()
    plans = [make_planner(seed=1, backend=backend).plan(problem) for backend in ("numba", "numpy")]
    np.testing.assert_allclose(plans[0].controls, plans[1].controls, rtol=1e-9, atol=1e-12)


def test_monte_carlo_kl_plans_through_the_numpy_backend():
    config = MPPIConfig(num_samples=64, warmup_iterations=2, temperature=3.0)
    cost = CostConfig(predictability_weight=5.0, kl_method="monte_carlo", monte_carlo_samples=8)
    plan = MPPIPlanner(config, cost).plan(observer_problem())
    assert plan.status == "ok" and np.all(np.isfinite(plan.controls))
    with pytest.raises(ValueError, match="backend"):
        MPPIPlanner(replace(config, backend="numba"), cost)


def test_plan_respects_bounds_and_moves_toward_the_goal():
    planner = make_planner(seed=0)
    plan = planner.plan(observer_problem())
    low, high = np.asarray(planner.config.bounds.low), np.asarray(planner.config.bounds.high)
    assert np.all(plan.controls >= low) and np.all(plan.controls <= high)
    distances = np.linalg.norm(plan.states[:, :2] - GOAL_B, axis=1)
    assert distances[-1] < distances[0] - 1.0
    assert plan.rollouts.shape == (32, 21, 3)
    assert np.all(np.diff(plan.rollout_weights) <= 0)  # best first
    assert 1.0 <= plan.effective_sample_size <= 400


def test_warm_start_shifts_by_one_step_and_repeats_the_last_control():
    planner = make_planner(seed=0)
    plan = planner.plan(observer_problem())
    expected = np.concatenate((plan.controls[1:], plan.controls[-1:]))
    np.testing.assert_array_equal(planner.nominal_controls, expected)


def test_huge_costs_still_give_a_finite_plan():
    cost = CostConfig(goal_weight=1e5)
    planner = MPPIPlanner(MPPIConfig(num_samples=200, warmup_iterations=3, temperature=0.05), cost)
    plan = planner.plan(PlanningProblem(np.zeros(3), np.array([40.0, 0.0])))
    assert plan.total_cost > 1e6
    assert np.all(np.isfinite(plan.controls)) and plan.status == "ok"
    assert plan.rollout_weights.sum() <= 1.0 + 1e-12


@pytest.mark.parametrize(
    "build, field",
    [
        (lambda: PlanningProblem(np.array([np.nan, 0.0, 0.0]), GOAL_B), "state"),
        (lambda: PlanningProblem(np.zeros(3), np.zeros(3)), "goal"),
        (lambda: CostConfig(discount=0.0), "discount"),
        (lambda: CostConfig(discount=1.5), "discount"),
        (lambda: CostConfig(predictability_weight=-1.0), "predictability_weight"),
        (lambda: CostConfig(kl_method="exact"), "method"),
        (lambda: MPPIConfig(temperature=-1.0), "temperature"),
        (lambda: MPPIConfig(temperature=float("nan")), "temperature"),
        (lambda: MPPIConfig(noise_covariance=((1.0, 2.0), (2.0, 1.0))), "noise_covariance"),
        (lambda: MPPIConfig(horizon_steps=0), "horizon_steps"),
        (lambda: MPPIConfig(backend="gpu"), "backend"),
        (lambda: MPPIConfig(num_samples=float("nan")), "num_samples"),
        (lambda: MPPIConfig(seed=-1), "seed"),
        (lambda: MPPIConfig(num_threads=0), "num_threads"),
        (lambda: CostConfig(monte_carlo_samples=0), "monte_carlo_samples"),
        (lambda: CostConfig(planned_position_covariance=((1.0, 2.0), (2.0, 1.0))), "planned_position_covariance"),
        (lambda: Prediction(np.array([0.5, 0.6]), np.zeros((3, 2, 2)), np.tile(np.eye(2), (3, 2, 1, 1))), "weights"),
        (lambda: Prediction.gaussian(np.zeros((3, 2)), np.tile(-np.eye(2), (3, 1, 1))), "covariances"),
    ],
)
def test_bad_input_raises_naming_the_field(build, field):
    with pytest.raises(ValueError, match=field):
        build()


def test_prediction_shorter_than_the_horizon_is_rejected():
    short = Prediction.gaussian(np.zeros((5, 2)), np.tile(np.eye(2), (5, 1, 1)))
    with pytest.raises(ValueError, match="ego_prediction: covers 5 steps, the plan needs 20"):
        make_planner().plan(PlanningProblem(np.zeros(3), GOAL_B, short))


def test_obstacles_shorter_than_the_horizon_are_rejected_before_the_kernel_runs():
    # The kernel does not bounds-check; reading past 3 predicted steps would read stray memory.
    obstacles = Obstacles(np.zeros((3, 1, 2)), np.array([1.0]))
    with pytest.raises(ValueError, match="obstacles: covers 3 steps, the plan needs 20"):
        make_planner().plan(observer_problem(obstacles=obstacles))


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")  # the point of the test
def test_a_failed_iteration_is_reported_and_skipped():
    planner = make_planner(seed=0)
    plan = planner.plan(observer_problem())
    assert plan.status == "ok"
    infinite = PlanningProblem(np.zeros(3), np.array([1e308, 1e308]))  # every distance overflows
    before = planner.nominal_controls
    failed = planner.plan(infinite)
    assert failed.status.startswith("1 of 1 iterations had no finite sample cost")
    np.testing.assert_array_equal(failed.controls, before)  # no update: the warm start was kept


def test_many_iterations_converge_to_the_known_optimum_of_a_straight_run():
    # Goal dead ahead, beyond reach: full speed straight on is optimal for every step's distance.
    goal = np.array([40.0, 0.0])
    config = MPPIConfig(num_samples=800, temperature=0.5, warmup_iterations=40, seed=0)
    plan = MPPIPlanner(config, CostConfig()).plan(PlanningProblem(np.zeros(3), goal))
    optimal_controls = np.tile([1.6, 0.0], (20, 1))
    optimal = evaluate_cost_terms(
        unicycle_rollout(np.zeros(3), optimal_controls, 0.2),
        optimal_controls,
        PlanningProblem(np.zeros(3), goal),
        CostConfig(),
    )
    assert plan.total_cost <= 1.005 * total_cost(optimal)
    assert np.mean(plan.controls[:10, 0]) > 1.5


def test_logged_rollouts_are_bit_identical_to_unicycle_rollout():
    from planners.mppi.kernel import logged_rollouts

    controls = np.ascontiguousarray(active_controls(64).transpose(1, 2, 0))  # (H, 2, M)
    order = np.array([5, 0, 63, 17])
    state = np.array([0.3, -0.2, 0.7])
    states = np.empty((4, 21, 3))
    logged_rollouts(state, controls, order, 0.2, states)
    np.testing.assert_array_equal(states, unicycle_rollout(state, controls[:, :, order].transpose(2, 0, 1), 0.2))
