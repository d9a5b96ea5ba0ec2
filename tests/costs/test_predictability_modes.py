"""Issue 13: the predictability modes' weightings, their usage errors, and the fixed mode's bit-identity."""

from __future__ import annotations

import numpy as np
import pytest

from pa_compare.cli import main
from pa_compare.costs.predictability_modes import (
    PredictabilityMode,
    adaptive_lambda,
    lexicographic_feasible,
    lexicographic_weights,
    mixture_prediction_kl,
)
from pa_compare.experiment.request import RunRequest
from pa_compare.experiment.sweep import Run, plan_runs
from pa_compare.planning.interface import ProblemKind


def _samples(seed=0, count=400):
    rng = np.random.default_rng(seed)
    return rng.gamma(2.0, 3.0, count), rng.gamma(2.0, 5.0, count)


def test_lexicographic_weights_only_the_feasible_samples_and_peak_at_their_lowest_kl():
    task, kl = _samples()
    mode = PredictabilityMode("lexicographic", slack=0.2)
    weights = lexicographic_weights(mode, task, kl, task_temperature=1.0)
    feasible = lexicographic_feasible(task, 0.2)
    assert np.all(weights[~feasible] == 0)
    assert np.isclose(weights.sum(), 1.0)
    assert np.argmax(weights) == np.flatnonzero(feasible)[np.argmin(kl[feasible])]
    # the best task sample is always feasible; slack 1 keeps exactly the samples at or below the median
    assert feasible[np.argmin(task)]
    assert np.array_equal(lexicographic_feasible(task, 1.0), task <= np.median(task))


def test_lexicographic_without_kl_spread_falls_back_to_the_task():
    task, _ = _samples()
    weights = lexicographic_weights(PredictabilityMode("lexicographic"), task, np.zeros_like(task), 1.0)
    assert np.argmax(weights) == np.argmin(task)


@pytest.mark.parametrize("scale", [0.01, 3.0, 1000.0])
def test_adaptive_lambda_is_scale_free(scale):
    task, kl = _samples(1)
    mode = PredictabilityMode("adaptive", rho=0.5)
    base = adaptive_lambda(mode, task, kl, closeness=0.3)
    assert np.isclose(adaptive_lambda(mode, scale * task, kl, 0.3), scale * base)
    assert np.isclose(adaptive_lambda(mode, task, scale * kl, 0.3), base / scale)
    assert adaptive_lambda(mode, task, kl, 1.0) > base  # raised in conflict


def test_mode_usage_errors_name_the_setting():
    with pytest.raises(ValueError, match="predictability: unknown mode"):
        PredictabilityMode("sometimes")
    for slack in (0.0, 1.5, float("nan")):
        with pytest.raises(ValueError, match="predictability_slack"):
            PredictabilityMode("lexicographic", slack=slack)
    with pytest.raises(ValueError, match="predictability_slack"):
        RunRequest("single-agent", predictability=("fixed",), predictability_slack=0.5)
    with pytest.raises(ValueError, match="predictability_rho"):
        RunRequest("single-agent", predictability=("fixed", "lexicographic"), predictability_rho=0.5)


@pytest.mark.parametrize(
    "argv, setting",
    [
        (["--predictability", "often"], "--predictability"),
        (["--predictability", "lexicographic", "--predictability-slack", "0"], "--predictability-slack"),
        (["--predictability", "lexicographic", "--predictability-slack", "1.2"], "--predictability-slack"),
        (["--predictability-slack", "0.5"], "--predictability-slack"),
        (["--predictability-rho", "0.5"], "--predictability-rho"),
    ],
)
def test_cli_usage_errors(argv, setting, capsys):
    assert main(["run", "single-agent", "--no-record", *argv]) == 2
    assert setting in capsys.readouterr().err


def test_plan_runs_fixed_sweeps_lambda_and_the_modes_run_once():
    modes = RunRequest("single-agent", predictability=("fixed", "adaptive", "lexicographic")).predictability_modes()
    runs = plan_runs("single-agent", ["mppi"], [0.0, 5.0], 1, 0, ProblemKind.UNICYCLE_SINGLE, modes)
    assert [(run.predictability, run.predictability_weight) for run in runs] == [
        ("fixed", 0.0),
        ("fixed", 5.0),
        ("adaptive", 0.5),
        ("lexicographic", 0.2),
    ]
    assert Run("s", "mppi", 1.0, 0, 0).key() == ("s", "mppi", 1.0, 0, "fixed")
    assert len({run.key() for run in runs}) == 4


def test_mixture_prediction_kl_is_zero_at_a_matching_gaussian():
    positions = np.array([[1.0, 2.0]])
    cov = np.full((1, 1, 2, 2), 0.0)
    cov[..., :, :] = 0.01 * np.eye(2)
    assert np.isclose(mixture_prediction_kl(positions, np.ones((1, 1)), positions[:, None], cov), 0.0)
