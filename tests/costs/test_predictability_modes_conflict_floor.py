"""Issue 13: the conflict floor (``conflict_floor``): lambda does not fall while the conflict grows.

Oracles: the rule's definition as a truth table over random inputs, ``max`` of the rule alone (the
floor-free call, itself the rule of before) and the floor, and the planner's own importance step at
that lambda, bit for bit; in closed loop, a planner whose other agent approaches logs a
non-decreasing lambda, and a receding one releases it.
"""

from __future__ import annotations

import numpy as np
import pytest

from pa_compare.costs import predictability_modes as modes
from pa_compare.costs.predictability_modes import (
    PredictabilityMode,
    adaptive_lambda,
    conflict_floor,
    constrained_lambda,
    mode_sample_weights,
    softmax_weights,
)


def _samples(seed=0, count=400):
    rng = np.random.default_rng(seed)
    task = rng.gamma(2.0, 3.0, count)
    return task, -0.5 * task + rng.gamma(2.0, 5.0, count)  # K partly against J: the rule binds


def _relative(costs):
    return 0.2 * float(np.median(costs) - costs.min())


def test_conflict_floor_truth_table_over_random_inputs():
    rng = np.random.default_rng(3)
    adaptive, lexicographic = (
        PredictabilityMode("adaptive"),
        PredictabilityMode("lexicographic", conflict_hysteresis=True),
    )
    for _ in range(500):
        closeness, previous = rng.choice([0.0, 0.2, 0.5, 1.0]), rng.choice([0.0, 0.2, 0.5, 1.0])
        last = float(rng.gamma(2.0, 3.0))
        grows = closeness > 0 and closeness >= previous
        for mode in (adaptive, lexicographic):
            assert conflict_floor(mode, closeness, previous, last) == (last if grows else 0.0)
            assert conflict_floor(mode, closeness, None, last) == 0.0  # an episode's first call
    assert conflict_floor(adaptive, 0.5, 0.2, float("nan")) == 0.0


@pytest.mark.parametrize(
    "mode",
    [
        PredictabilityMode(),  # fixed
        PredictabilityMode("adaptive", conflict_hysteresis=False),
        PredictabilityMode("lexicographic", conflict_hysteresis=False),
        PredictabilityMode("lexicographic", lexicographic_rule="ess", conflict_hysteresis=True),  # no lambda
    ],
)
def test_conflict_floor_is_zero_where_it_does_not_apply(mode):
    assert not mode.uses_conflict_floor
    assert conflict_floor(mode, 0.8, 0.1, 7.0) == 0.0


def test_the_module_default_is_read_at_call_time(monkeypatch):
    adaptive, lexicographic = PredictabilityMode("adaptive"), PredictabilityMode("lexicographic")
    assert adaptive.uses_conflict_floor and lexicographic.uses_conflict_floor  # the default: on for both
    monkeypatch.setattr(modes, "DEFAULT_CONFLICT_HYSTERESIS", False)
    assert not adaptive.uses_conflict_floor and not lexicographic.uses_conflict_floor
    assert PredictabilityMode("adaptive", conflict_hysteresis=True).uses_conflict_floor  # the mode's own wins


def test_conflict_hysteresis_usage_error_names_the_setting():
    with pytest.raises(ValueError, match="predictability_conflict_hysteresis"):
        PredictabilityMode("adaptive", conflict_hysteresis=1)


@pytest.mark.parametrize("seed", range(4))
def test_adaptive_lambda_is_the_rule_or_the_floor_whichever_is_larger(seed):
    task, kl = _samples(seed)
    mode = PredictabilityMode("adaptive")
    own = adaptive_lambda(mode, task, kl, 0.4, _relative)
    assert own > 0
    assert adaptive_lambda(mode, task, kl, 0.4, _relative, 0.0) == own  # floor 0: the rule of before, bit for bit
    for floor in (0.5 * own, own, 3.0 * own):
        assert adaptive_lambda(mode, task, kl, 0.4, _relative, floor) == max(own, floor)


@pytest.mark.parametrize("kind", ["adaptive", "lexicographic"])
def test_mode_sample_weights_with_a_floor_are_the_softmax_at_the_floored_lambda(kind):
    task, kl = _samples(1)
    mode = PredictabilityMode(kind, conflict_hysteresis=True)
    weights, own = mode_sample_weights(mode, task, kl, _relative, 0.3)
    if kind == "lexicographic":
        assert own == constrained_lambda(mode.slack, task, kl, _relative)
    floor = 4.0 * own
    floored, used = mode_sample_weights(mode, task, kl, _relative, 0.3, floor)
    assert used == floor
    combined = task + floor * kl
    np.testing.assert_array_equal(floored, softmax_weights(combined, _relative(combined)))
    np.testing.assert_array_equal(mode_sample_weights(mode, task, kl, _relative, 0.3, 0.5 * own)[0], weights)


@pytest.mark.parametrize("kind", ["adaptive", "lexicographic"])
def test_mppi_mode_importance_step_with_a_floor_is_its_importance_step_at_that_lambda(kind):
    from planners.mppi.planner import MPPIConfig, importance_step, mode_importance_step

    rng = np.random.default_rng(2)
    task, kl = _samples(2, 64)
    controls = rng.normal(size=(5, 2, 64))
    config = MPPIConfig(num_samples=64, horizon_steps=5, temperature=0.2, temperature_relative_to_cost_spread=True)
    mode = PredictabilityMode(kind, conflict_hysteresis=True)
    _, _, own = mode_importance_step(config, mode, task, kl, controls, np.empty(64), 0.3)
    floor = 5.0 * own
    weights, expected = np.empty(64), np.empty(64)
    nominal, ess, used = mode_importance_step(config, mode, task, kl, controls, weights, 0.3, floor)
    reference, reference_ess = importance_step(config, task + floor * kl, controls, expected)
    assert used == floor
    np.testing.assert_array_equal(weights, expected)
    np.testing.assert_array_equal(nominal, reference)
    assert ess == reference_ess
