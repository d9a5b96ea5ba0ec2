"""MPPI options added for the multi-agent tasks: temperature relative to the cost spread, smoothing.

Oracles: scale invariance (costs times c, same plan), a second implementation of one relative-
temperature iteration from the same samples, and scipy's Savitzky-Golay filter applied by hand.
"""

import numpy as np
import pytest
from scipy.signal import savgol_filter

from pa_compare.compiled.rollouts import unicycle_rollout
from pa_compare.core.types import PlanningProblem
from pa_compare.costs.unicycle import CostConfig, evaluate_cost_terms, total_cost
from planners.mppi.kernel import sample_controls
from planners.mppi.planner import MPPIConfig, MPPIPlanner

PROBLEM = PlanningProblem(np.array([0.0, 0.0, 0.4]), np.array([6.0, -3.0]))


def one_iteration_plan(cost=CostConfig(), **options):
    config = MPPIConfig(num_samples=200, warmup_iterations=1, seed=3, **options)
    return MPPIPlanner(config, cost).plan(PROBLEM)


def test_relative_temperature_makes_the_plan_invariant_to_the_cost_scale():
    small = one_iteration_plan(CostConfig(goal_weight=1.0), temperature=0.1, temperature_relative_to_cost_spread=True)
    large = one_iteration_plan(CostConfig(goal_weight=7.0), temperature=0.1, temperature_relative_to_cost_spread=True)
    np.testing.assert_allclose(small.controls, large.controls, atol=1e-9)
    # With an absolute temperature the same scaling changes the plan (the test can fail).
    small = one_iteration_plan(CostConfig(goal_weight=1.0), temperature=1.0)
    large = one_iteration_plan(CostConfig(goal_weight=7.0), temperature=1.0)
    assert np.max(np.abs(small.controls - large.controls)) > 1e-3


def test_relative_temperature_is_the_fraction_times_median_minus_min_cost():
    config = MPPIConfig(
        num_samples=200, warmup_iterations=1, seed=3, temperature=0.3, temperature_relative_to_cost_spread=True
    )
    planner = MPPIPlanner(config, CostConfig())
    # The same samples, costed by the numpy evaluator, weighted by hand.
    reference = MPPIPlanner(config, CostConfig())
    samples = np.empty((config.horizon_steps, 2, config.num_samples))
    sample_controls(
        reference.nominal_controls,
        reference._noise_chol,
        reference._generators,
        reference._low,
        reference._high,
        samples,
    )
    controls = samples.transpose(2, 0, 1)
    costs = total_cost(
        evaluate_cost_terms(unicycle_rollout(PROBLEM.state, controls, 0.2), controls, PROBLEM, CostConfig())
    )
    temperature = 0.3 * (np.median(costs) - np.min(costs))
    weights = np.exp(-(costs - costs.min()) / temperature)
    expected = np.einsum("m,mkc->kc", weights / weights.sum(), controls)
    np.testing.assert_allclose(planner.plan(PROBLEM).controls, expected, atol=1e-9)


def test_smoothing_applies_savitzky_golay_to_each_update_then_clips():
    raw = one_iteration_plan()
    smoothed = one_iteration_plan(control_smoothing_window=9, control_smoothing_order=2)
    expected = np.clip(savgol_filter(raw.controls, 9, 2, axis=0, mode="interp"), [0.0, -1.3], [1.6, 1.3])
    np.testing.assert_allclose(smoothed.controls, expected, atol=1e-12)
    assert np.max(np.abs(smoothed.controls - raw.controls)) > 1e-3


def test_defaults_leave_both_options_off():
    config = MPPIConfig()
    assert config.temperature_relative_to_cost_spread is False and config.control_smoothing_window == 0


@pytest.mark.parametrize(
    "options, message",
    [
        ({"control_smoothing_window": 8}, "control_smoothing_window: must be odd"),
        ({"control_smoothing_window": 21}, "control_smoothing_window: 21 exceeds horizon_steps 20"),
        ({"control_smoothing_window": 5, "control_smoothing_order": 5}, "control_smoothing_order: must be <"),
        ({"control_smoothing_window": -1}, "control_smoothing_window: must be an integer >= 0"),
    ],
)
def test_bad_smoothing_settings_name_the_field(options, message):
    with pytest.raises(ValueError, match=message):
        MPPIConfig(**options)
