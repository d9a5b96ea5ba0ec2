"""MPPI options added for the multi-agent tasks: temperature relative to the cost spread, smoothing.

Oracles: scale invariance (costs times c, same plan), a second implementation of one relative-
temperature iteration from the same samples, and scipy's Savitzky-Golay filter applied by hand.
"""

import numpy as np
import pytest
from scipy import stats
from scipy.signal import savgol_filter

from pa_compare.compiled.rollouts import unicycle_rollout
from pa_compare.core.dynamics import ControlBounds
from pa_compare.core.types import PlanningProblem
from pa_compare.costs.unicycle import CostConfig, PredictabilityTables, evaluate_cost_terms, total_cost
from pa_compare.prediction.observer import GoalObserver, GoalObserverConfig
from planners.mppi.kernel import philox4x32, philox_normals, sample_and_cost_philox, sample_controls
from planners.mppi.planner import MPPIConfig, MPPIPlanner, philox_key, read_only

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


# --- the counter-based noise option (MPPIConfig.noise = "philox") -------------------------------
#
# Oracles: the Random123 known-answer vectors of Philox4x32-10; determinism and thread independence
# by construction (every number a function of seed, iteration, step, sample); the distribution by
# moment and Kolmogorov-Smirnov tests whose tolerances follow from the sample size (Z_LIMIT standard
# errors: with a fixed seed the tests are deterministic, and a correct N(0, 1) fails one of them with
# probability about 1e-6); unbiasedness of the MPPI update against the default numpy noise over
# many seeds.

Z_LIMIT = 5.0  # standard errors
PHILOX_KAT = [  # Random123 kat_vectors: philox4x32 10 rounds, (counter, key) -> output
    ((0, 0, 0, 0), (0, 0), (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)),
    ((0xFFFFFFFF,) * 4, (0xFFFFFFFF,) * 2, (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)),
    (
        (0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344),
        (0xA4093822, 0x299F31D0),
        (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1),
    ),
]
PREDICTION_PROBLEM = PlanningProblem(
    np.array([0.0, 0.0, 0.0]),
    np.array([20.0, -10.0]),
    GoalObserver(GoalObserverConfig()).predict(np.zeros(2)),
)


@pytest.mark.parametrize("counter, key, expected", PHILOX_KAT)
def test_philox_matches_the_random123_known_answers(counter, key, expected):
    words = philox4x32.py_func(*(np.uint64(value) for value in (*counter, *key)))
    assert tuple(int(word) for word in words) == expected


def philox_z(seed=0, iteration=0, samples=4000, horizon=30):
    out = np.empty((horizon, 2, samples))
    philox_normals(philox_key(seed), iteration, samples, horizon, out)
    return out


def test_philox_normals_have_the_moments_and_distribution_of_a_standard_normal():
    z = philox_z()
    flat = z.ravel()
    n = flat.size  # 240 000
    assert abs(flat.mean()) < Z_LIMIT / np.sqrt(n)
    assert abs(flat.var() - 1.0) < Z_LIMIT * np.sqrt(2.0 / n)  # Var(z^2) = 2
    assert abs(np.mean(flat**4) - 3.0) < Z_LIMIT * np.sqrt(96.0 / n)  # Var(z^4) = 105 - 9
    # The two channels of a pair, neighbouring samples, neighbouring steps, consecutive iterations
    # and neighbouring seeds are uncorrelated: each product of independent N(0, 1) has variance 1.
    pairs = [
        (z[:, 0], z[:, 1]),
        (z[:, :, 1:], z[:, :, :-1]),
        (z[1:], z[:-1]),
        (z, philox_z(iteration=1)),
        (z, philox_z(seed=1)),
    ]
    for first, second in pairs:
        assert abs(np.mean(first * second)) < Z_LIMIT / np.sqrt(first.size)
    # Kolmogorov-Smirnov against N(0, 1): the 1 - 1e-6 quantile of sqrt(n) D is about 2.7.
    assert stats.kstest(flat, "norm").statistic < 2.7 / np.sqrt(n)


def philox_planner(**options):
    config = MPPIConfig(num_samples=400, warmup_iterations=3, noise="philox", **options)
    return MPPIPlanner(config, CostConfig(predictability_weight=5.0))


def test_philox_noise_is_deterministic_for_a_seed_and_independent_of_the_thread_count():
    first = [philox_planner(seed=7, num_threads=1).plan(PREDICTION_PROBLEM) for _ in range(2)]
    plans = {threads: philox_planner(seed=7, num_threads=threads) for threads in (1, 2)}
    for step in range(3):
        one, two = (plans[threads].plan(PREDICTION_PROBLEM) for threads in (1, 2))
        np.testing.assert_array_equal(one.controls, two.controls)
        np.testing.assert_array_equal(one.rollouts, two.rollouts)
        if step == 0:
            np.testing.assert_array_equal(one.controls, first[0].controls)
    np.testing.assert_array_equal(first[0].controls, first[1].controls)
    other_seed = philox_planner(seed=8).plan(PREDICTION_PROBLEM)
    assert np.max(np.abs(other_seed.controls - first[0].controls)) > 1e-3
    # reset restarts the counter: the same plan again.
    planner = plans[1]
    planner.reset()
    np.testing.assert_array_equal(planner.plan(PREDICTION_PROBLEM).controls, first[0].controls)


def test_philox_samples_are_the_nominal_plus_cholesky_times_the_normals():
    config = MPPIConfig(
        num_samples=4000,
        horizon_steps=30,
        noise="philox",
        noise_covariance=((0.3, 0.1), (0.1, 0.2)),
        bounds=ControlBounds(low=(-50.0, -50.0), high=(50.0, 50.0)),  # no clipping
    )
    planner = MPPIPlanner(config, CostConfig())
    nominal = np.linspace([0.2, -0.1], [0.9, 0.4], 30)
    planner._nominal = nominal
    tables = PredictabilityTables.disabled(30)
    inputs = planner._kernel_cost_inputs(PROBLEM, tables)
    costs = np.empty(4000)
    # The planner's own argument types (a read-only state, the correlation given): one compilation.
    sample_and_cost_philox(
        read_only(PROBLEM.state),
        nominal,
        planner._noise_chol,
        planner._noise_key,
        5,
        planner._low,
        planner._high,
        inputs,
        planner._controls,
        costs,
        config.noise_correlation,
    )
    z = philox_z(seed=config.seed, iteration=5)
    eps = planner._controls - nominal[:, :, None]
    expected = np.einsum("ij,kjm->kim", planner._noise_chol, z)
    np.testing.assert_allclose(eps[:, :, 2:], expected[:, :, 2:], atol=1e-12)
    np.testing.assert_array_equal(planner._controls[:, :, 0], nominal)  # sample 0: the nominal
    np.testing.assert_array_equal(planner._controls[:, :, 1], 0.0)  # sample 1: the zero action
    # The perturbations' mean is 0 and their covariance the configured one, within sampling error.
    flat = eps[:, :, 2:].transpose(1, 0, 2).reshape(2, -1)
    n = flat.shape[1]
    sigma = np.array(config.noise_covariance)
    assert np.all(np.abs(flat.mean(axis=1)) < Z_LIMIT * np.sqrt(np.diag(sigma) / n))
    covariance = flat @ flat.T / n
    standard_errors = np.sqrt((np.outer(np.diag(sigma), np.diag(sigma)) + sigma**2) / n)
    assert np.all(np.abs(covariance - sigma) < Z_LIMIT * standard_errors)


def test_numba_and_numpy_backends_draw_the_same_philox_samples():
    plans = [philox_planner(backend=backend).plan(PREDICTION_PROBLEM) for backend in ("numba", "numpy")]
    np.testing.assert_allclose(plans[0].controls, plans[1].controls, atol=1e-9)


def test_the_philox_update_has_the_same_expectation_as_the_numpy_update():
    """One MPPI update is a function of the noise; with the same distribution, its mean over seeds
    is the same for both generators, within the standard error of the difference."""
    seeds = 300
    updates = {}
    for noise in ("numpy", "philox"):
        runs = []
        for seed in range(seeds):
            config = MPPIConfig(num_samples=64, warmup_iterations=1, temperature=1.0, seed=seed, noise=noise)
            runs.append(MPPIPlanner(config, CostConfig(predictability_weight=5.0)).plan(PREDICTION_PROBLEM).controls)
        updates[noise] = np.array(runs)
    difference = updates["philox"].mean(axis=0) - updates["numpy"].mean(axis=0)
    standard_error = np.sqrt((updates["philox"].var(axis=0, ddof=1) + updates["numpy"].var(axis=0, ddof=1)) / seeds)
    # 40 components: Z_LIMIT still leaves a family-wise false-failure probability below 1e-4.
    assert np.all(np.abs(difference) < Z_LIMIT * standard_error)
    assert np.max(standard_error) < 0.05  # the test has power: the updates are not all the same


def test_noise_defaults_to_numpy_and_rejects_unknown_names():
    assert MPPIConfig().noise == "numpy"
    with pytest.raises(ValueError, match="noise: unknown noise 'sobol'"):
        MPPIConfig(noise="sobol")
