"""Road MPPI under the predictability modes (issue 13): the two-pass costs, fixed unchanged, the pull.

Oracles: the kernel's full cost at lambda 1 (task + KL must add up to it), the default planner (an
explicit fixed mode must give the same plan, bit for bit), and the plan's KL to the ego prediction
(the non-fixed modes must pull toward it like a fixed lambda does).
"""

from dataclasses import replace

import numpy as np
import pytest

from pa_compare.core.types import Prediction
from pa_compare.costs.predictability_modes import FIXED, PredictabilityMode, constrained_lambda
from pa_compare.costs.road import (
    PredictedVehicles,
    RoadCostConfig,
    RoadCostTables,
    RoadPlanningProblem,
    road_cost_terms,
)
from planners.mppi.planner import importance_step, softmax_temperature
from planners.mppi.road_kernel import road_rollout_costs
from tests.planners.mppi.test_road_mppi import (
    DT,
    EVERY_TERM,
    FOOTPRINT,
    HORIZON,
    plan_kl,
    planner_for,
    sampled_controls,
    straight_road,
    turning_problem,
)


def _costs(inputs, controls):
    costs, states = np.empty(len(controls)), np.empty((len(controls), HORIZON, 5))
    road_rollout_costs(inputs, np.ascontiguousarray(controls.transpose(1, 2, 0)), costs, states)
    return costs


@pytest.mark.parametrize("kind", ["adaptive", "lexicographic"])
def test_task_and_kl_passes_add_up_to_the_full_cost_at_lambda_one(kind):
    rng = np.random.default_rng(0)
    problem, _ = turning_problem(rng)
    cost = replace(EVERY_TERM, predictability_weight=1.0)
    planner = planner_for(cost, predictability=PredictabilityMode(kind))
    tables = RoadCostTables.build(problem, cost, HORIZON)
    controls = sampled_controls(rng, 64)
    task_inputs, kl_inputs = planner._mode_kernel_inputs(problem, tables)
    full = _costs(planner._kernel_inputs(problem, tables), controls)
    task, kl = _costs(task_inputs, controls), _costs(kl_inputs, controls)
    assert np.all(kl > 0) and np.ptp(kl) > 0
    np.testing.assert_allclose(task + kl, full, rtol=1e-10, atol=1e-9)


def test_an_explicit_fixed_mode_is_the_default_planner_bit_for_bit():
    problem, _ = turning_problem(np.random.default_rng(1))
    default, explicit = planner_for(EVERY_TERM, seed=3), planner_for(EVERY_TERM, seed=3, predictability=FIXED)
    for _ in range(3):
        a, b = default.plan(problem), explicit.plan(problem)
        np.testing.assert_array_equal(a.states, b.states)
        np.testing.assert_array_equal(a.rollout_weights, b.rollout_weights)
    assert default.predictability_lambda == EVERY_TERM.predictability_weight


def _slowing_problem():
    start = np.array([5.0, 0.0, 0.0, 6.0, 0.0])
    times = DT * np.arange(1, HORIZON + 1)
    distance = 6.0 * times - 0.5 * 1.5 * np.minimum(times, 2.0) ** 2
    prediction = Prediction.gaussian(
        np.stack((5.0 + distance, np.zeros(HORIZON)), axis=1), np.broadcast_to(0.5**2 * np.eye(2), (HORIZON, 2, 2))
    )
    return RoadPlanningProblem(
        start, straight_road(), prediction, PredictedVehicles.none(HORIZON), FOOTPRINT
    ), prediction


@pytest.mark.parametrize("kind", ["adaptive", "lexicographic"])
def test_the_non_fixed_modes_pull_the_plan_toward_the_ego_prediction(kind):
    problem, prediction = _slowing_problem()
    cost = RoadCostConfig(predictability_weight=1.0)  # what the sweep gives a non-fixed mode
    for seed in (0, 1, 2):
        free = planner_for(RoadCostConfig(), seed=seed).plan(problem)
        planner = planner_for(cost, seed=seed, predictability=PredictabilityMode(kind))
        pulled = planner.plan(problem)
        assert np.all(np.isfinite(pulled.states)) and pulled.status == "ok"
        assert plan_kl(pulled, prediction) < plan_kl(free, prediction)
        # adaptive: lambda_t; lexicographic (constrained rule): lambda*, both > 0 when the KL pulls
        assert np.isfinite(planner.predictability_lambda) and planner.predictability_lambda > 0
        # The reported term carries the lambda the plan was chosen with (the evaluator at lambda 1 times it).
        at_one = road_cost_terms(pulled.states, pulled.controls, problem, cost)["predictability"]
        assert pulled.cost_breakdown["predictability"] == pytest.approx(
            planner.predictability_lambda * at_one, rel=1e-9
        )


def test_the_lexicographic_ess_rule_logs_no_lambda():
    problem, _ = _slowing_problem()
    mode = PredictabilityMode("lexicographic", lexicographic_rule="ess")
    planner = planner_for(RoadCostConfig(predictability_weight=1.0), predictability=mode)
    assert np.all(np.isfinite(planner.plan(problem).states))
    assert np.isnan(planner.predictability_lambda)


def test_the_lexicographic_step_is_the_planners_own_softmax_at_lambda_star():
    """The last iteration's weights against a second computation from the same samples: lambda* by
    ``constrained_lambda`` with this planner's temperature rule, then the planner's own
    ``importance_step`` on ``J + lambda* K`` (bit for bit); and a second planner of the same seed
    gives the same plans and lambda* (determinism)."""
    problem, _ = turning_problem(np.random.default_rng(2))
    cost = replace(EVERY_TERM, predictability_weight=1.0)
    runs = []
    for _ in range(2):
        # The rule alone (no conflict floor: the same problem each call, so the closeness holds and the
        # floor would keep the previous lambda*; test_road_mppi_conflict_floor_holds_lambda covers it).
        mode = PredictabilityMode("lexicographic", conflict_hysteresis=False)
        planner = planner_for(cost, seed=4, predictability=mode)
        plans, lambdas = [], []
        for _step in range(3):
            plans.append(planner.plan(problem))
            lambdas.append(planner.predictability_lambda)
            task, kl = planner._costs.copy(), planner._kl_costs.copy()
            expected = constrained_lambda(0.2, task, kl, lambda costs: softmax_temperature(planner.config, costs))
            assert planner.predictability_lambda == expected
            weights = np.empty_like(task)
            importance_step(planner.config, task + expected * kl if expected > 0 else task, planner._controls, weights)
            np.testing.assert_array_equal(planner._weights, weights)
        runs.append((plans, lambdas))
    assert np.all(np.isfinite(runs[0][1]))
    assert runs[0][1] == runs[1][1]
    for first, second in zip(runs[0][0], runs[1][0]):
        np.testing.assert_array_equal(first.states, second.states)
        np.testing.assert_array_equal(first.rollout_weights, second.rollout_weights)


def test_adaptive_closeness_is_one_inside_another_vehicle_and_zero_without_others():
    problem, _ = _slowing_problem()
    planner = planner_for(RoadCostConfig(predictability_weight=1.0), predictability=PredictabilityMode("adaptive"))
    assert planner._closeness(problem) == 0.0
    # Another vehicle predicted standing on the ego's own position.
    circles = np.broadcast_to(FOOTPRINT.circles(problem.state[None, :2], problem.state[None, 2]), (HORIZON, 1, 3, 2))
    others = PredictedVehicles(
        circles.copy(), np.broadcast_to(np.eye(2), (HORIZON, 1, 2, 2)).copy(), FOOTPRINT.radius_m
    )
    assert planner._closeness(replace(problem, others=others)) == pytest.approx(1.0)


@pytest.mark.parametrize("kind", ["adaptive", "lexicographic"])
def test_road_mppi_conflict_floor_holds_lambda(kind):
    """The conflict floor on the road (default on), call by call on ``turning_problem`` (other
    vehicles near the plan): each call's lambda is the rule's own on that iteration's samples
    (recomputed, no floor), or the larger of that and the previous call's while the closeness the
    call used does not fall; the first call and the call after ``reset`` have no floor."""
    from pa_compare.costs.predictability_modes import adaptive_lambda

    problem, _ = turning_problem(np.random.default_rng(2))
    planner = planner_for(
        replace(EVERY_TERM, predictability_weight=1.0), seed=4, predictability=PredictabilityMode(kind)
    )
    assert planner._mode.uses_conflict_floor

    def own():
        def temperature_of(costs):
            return softmax_temperature(planner.config, costs)

        task, kl = planner._costs, planner._kl_costs
        if kind == "adaptive":
            return adaptive_lambda(planner._mode, task, kl, planner._mode_closeness, temperature_of)
        return constrained_lambda(0.2, task, kl, temperature_of)

    planner.plan(problem)
    assert planner._mode_closeness > 0
    assert planner.predictability_lambda == own()
    previous, closeness, held = planner.predictability_lambda, planner._mode_closeness, 0
    for _step in range(6):
        planner.plan(problem)
        grows = planner._mode_closeness >= closeness
        assert planner.predictability_lambda == (max(own(), previous) if grows else own())
        held += grows and previous > own()
        previous, closeness = planner.predictability_lambda, planner._mode_closeness
    assert held > 0  # the floor bound at least once here (else this would not test it)
    planner.reset()
    planner.plan(problem)
    assert planner.predictability_lambda == own()
