"""Time-correlated (AR(1)) MPPI noise: ``MPPIConfig.noise_correlation`` (issue 16).

Oracles: an independent numpy reimplementation of the white sampler (numba's ``Generator`` draws
the same numbers as numpy's), so rho = 0 is checked against the sampler's definition, not against
itself; the AR(1) recursion applied by hand to the white perturbations of the same seed (the
correlated sampler filters the same draws); the stationary process's moments (per-step covariance
``Sigma``, lag-j cross-covariance ``rho^j Sigma``) with tolerances of Z_LIMIT standard errors
computed from the sample; determinism and thread-count independence by construction.
"""

import inspect
import json

import numpy as np
import pytest

from pa_compare.core.dynamics import BicycleParameters, ControlBounds
from pa_compare.core.types import PlanningProblem
from pa_compare.costs.road import Footprint, PredictedVehicles, RoadCostConfig, RoadPlanningProblem
from pa_compare.costs.unicycle import CostConfig
from pa_compare.experiment.config import apply_overrides
from pa_compare.experiment.settings import settings_of
from pa_compare.families.road.episode import make_vehicle_planners
from pa_compare.families.road.scenario import make_road_scenario
from pa_compare.families.swapping.episode import make_agent_planners
from pa_compare.families.swapping.scenario import make_swap_scenario
from pa_compare.prediction.observer import GoalObserver, GoalObserverConfig
from planners.mppi.kernel import NOISE_STREAMS, sample_controls, sample_controls_philox
from planners.mppi.planner import MPPIConfig, MPPIPlanner, noise_generators, philox_key
from planners.mppi.road_planner import ROAD_MPPI_DEFAULTS, RoadMPPIPlanner

Z_LIMIT = 5.0  # standard errors
SIGMA = ((0.3, 0.1), (0.1, 0.2))
WIDE = ControlBounds(low=(-50.0, -50.0), high=(50.0, 50.0))  # no sample is clipped
PROBLEM = PlanningProblem(
    np.array([0.0, 0.0, 0.0]), np.array([20.0, -10.0]), GoalObserver(GoalObserverConfig()).predict(np.zeros(2))
)


def draw(noise, correlation, seed=0, samples=4000, horizon=30, iteration=0, nominal=None):
    """The kernel's clipped samples ``(H, 2, M)`` around ``nominal`` ``(H, 2)`` for the wide bounds."""
    nominal = np.linspace([0.2, -0.1], [0.9, 0.4], horizon) if nominal is None else nominal
    chol = np.linalg.cholesky(np.array(SIGMA))
    low, high = np.array(WIDE.low), np.array(WIDE.high)
    out = np.empty((horizon, 2, samples))
    if noise == "numpy":
        sample_controls(nominal, chol, noise_generators(seed), low, high, out, correlation)
    else:
        sample_controls_philox(nominal, chol, philox_key(seed), iteration, low, high, out, correlation)
    return out, nominal


def ar1_filter(white, correlation):
    """``e_0 = w_0``, ``e_k = rho e_{k-1} + sqrt(1 - rho^2) w_k`` along axis 0 of ``(H, ...)``."""
    filtered = np.empty_like(white)
    filtered[0] = white[0]
    for k in range(1, len(white)):
        filtered[k] = correlation * filtered[k - 1] + np.sqrt(1.0 - correlation**2) * white[k]
    return filtered


def test_white_numpy_noise_is_the_nominal_plus_cholesky_times_each_blocks_draws():
    """rho = 0 against the sampler's definition: block c draws z0, z1 per sample, step by step, from
    generator c (a numpy reimplementation; numba's Generator yields numpy's numbers)."""
    samples, horizon = 403, 7
    controls, nominal = draw("numpy", 0.0, seed=5, samples=samples, horizon=horizon)
    chol = np.linalg.cholesky(np.array(SIGMA))
    z = np.zeros((horizon, 2, samples))
    for block, generator in enumerate(noise_generators(5)):
        lo, hi = block * samples // NOISE_STREAMS, (block + 1) * samples // NOISE_STREAMS
        for k in range(horizon):
            for m in range(lo, hi):
                if m >= 2:
                    z[k, :, m] = generator.standard_normal(2)
    expected = nominal[:, :, None] + np.einsum("ij,kjm->kim", chol, z)
    expected[:, :, 1] = 0.0
    np.testing.assert_allclose(controls, expected, rtol=0, atol=1e-13)


@pytest.mark.parametrize("noise", ["numpy", "philox"])
def test_zero_correlation_is_bit_identical_to_the_white_noise_default(noise):
    planners = [
        MPPIPlanner(MPPIConfig(num_samples=300, warmup_iterations=3, noise=noise, **extra), CostConfig(5.0))
        for extra in ({}, {"noise_correlation": 0.0}, {"noise_correlation": 0})
    ]
    for _ in range(2):
        plans = [planner.plan(PROBLEM) for planner in planners]
        for plan in plans[1:]:
            np.testing.assert_array_equal(plan.controls, plans[0].controls)
            np.testing.assert_array_equal(plan.rollouts, plans[0].rollouts)
    # The kernels' default argument is an explicit 0 (checked on the Python signature: calling a kernel
    # without the argument would compile a second specialisation of it, several seconds of CPU).
    for kernel in (sample_controls, sample_controls_philox):
        assert inspect.signature(kernel.py_func).parameters["correlation"].default == 0.0


@pytest.mark.parametrize("noise", ["numpy", "philox"])
@pytest.mark.parametrize("correlation", [0.5, 0.8])
def test_correlated_noise_is_the_ar1_filter_of_the_same_white_draws(noise, correlation):
    white, nominal = draw(noise, 0.0, seed=2, samples=500, horizon=25)
    correlated, _ = draw(noise, correlation, seed=2, samples=500, horizon=25)
    expected = ar1_filter(white - nominal[:, :, None], correlation)
    np.testing.assert_allclose(correlated[:, :, 2:] - nominal[:, :, None], expected[:, :, 2:], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(correlated[:, :, 0], nominal)  # sample 0: the nominal
    np.testing.assert_array_equal(correlated[:, :, 1], 0.0)  # sample 1: the zero action
    assert np.max(np.abs(correlated - white)) > 0.1  # the option changes the samples


@pytest.mark.parametrize("noise", ["numpy", "philox"])
@pytest.mark.parametrize("correlation", [0.5, 0.8])
def test_correlated_perturbations_keep_the_per_step_covariance_and_correlate_by_rho_per_lag(noise, correlation):
    controls, nominal = draw(noise, correlation, seed=3)
    eps = (controls - nominal[:, :, None])[:, :, 2:]  # (H, 2, n), independent across samples
    n = eps.shape[2]
    sigma = np.array(SIGMA)
    # Every step's covariance over the n independent samples is Sigma (the stationary form; the
    # non-stationary e_k = rho e_{k-1} + L z_k would reach Sigma / (1 - rho^2) at the last steps).
    standard_errors = np.sqrt((np.outer(np.diag(sigma), np.diag(sigma)) + sigma**2) / n)
    for k in range(eps.shape[0]):
        assert np.all(np.abs(eps[k].mean(axis=1)) < Z_LIMIT * np.sqrt(np.diag(sigma) / n))
        assert np.all(np.abs(eps[k] @ eps[k].T / n - sigma) < Z_LIMIT * standard_errors), k
    # Lag j: E[e_k e_{k-j}^T] = rho^j Sigma for every k. Each sample's average over k is one
    # independent draw of an unbiased estimate, so the standard error comes from their spread.
    for lag in (1, 2, 3):
        products = np.einsum("kim,kjm->mij", eps[lag:], eps[:-lag]) / (eps.shape[0] - lag)  # (n, 2, 2)
        error = np.abs(products.mean(axis=0) - correlation**lag * sigma)
        assert np.all(error < Z_LIMIT * products.std(axis=0, ddof=1) / np.sqrt(n)), lag
        # ... so each channel's lag-j autocorrelation is rho^j (Sigma's diagonal is exact here).
        autocorrelation = np.diag(products.mean(axis=0)) / np.diag(sigma)
        autocorrelation_errors = np.diag(products.std(axis=0, ddof=1)) / np.sqrt(n) / np.diag(sigma)
        assert np.all(np.abs(autocorrelation - correlation**lag) < Z_LIMIT * autocorrelation_errors), lag


@pytest.mark.parametrize("noise", ["numpy", "philox"])
def test_correlated_noise_is_deterministic_for_a_seed_and_independent_of_the_thread_count(noise):
    def planner(seed=7, threads=1, correlation=0.8):
        config = MPPIConfig(
            num_samples=400,
            warmup_iterations=3,
            noise=noise,
            noise_correlation=correlation,
            seed=seed,
            num_threads=threads,
        )
        return MPPIPlanner(config, CostConfig(predictability_weight=5.0))

    plans = {threads: planner(threads=threads) for threads in (1, 2)}
    first = [plans[threads].plan(PROBLEM) for threads in (1, 2)]
    for _ in range(2):
        one, two = (plans[threads].plan(PROBLEM) for threads in (1, 2))
        np.testing.assert_array_equal(one.controls, two.controls)
        np.testing.assert_array_equal(one.rollouts, two.rollouts)
    np.testing.assert_array_equal(first[0].controls, first[1].controls)
    np.testing.assert_array_equal(planner().plan(PROBLEM).controls, first[0].controls)
    assert np.max(np.abs(planner(seed=8).plan(PROBLEM).controls - first[0].controls)) > 1e-3
    assert np.max(np.abs(planner(correlation=0.0).plan(PROBLEM).controls - first[0].controls)) > 1e-3
    plans[1].reset()
    np.testing.assert_array_equal(plans[1].plan(PROBLEM).controls, first[0].controls)


@pytest.mark.parametrize("noise", ["numpy", "philox"])
def test_numba_and_numpy_backends_draw_the_same_correlated_samples(noise):
    plans = [
        MPPIPlanner(
            MPPIConfig(num_samples=300, warmup_iterations=3, noise=noise, noise_correlation=0.6, backend=backend),
            CostConfig(predictability_weight=5.0),
        ).plan(PROBLEM)
        for backend in ("numba", "numpy")
    ]
    np.testing.assert_allclose(plans[0].controls, plans[1].controls, atol=1e-9)


def test_the_road_planner_samples_correlated_noise():
    """The road planner's first iteration around the zero nominal: the AR(1) filter of the white
    samples of the same seed (wide bounds, so nothing is clipped)."""
    reference = make_road_scenario("t-junction").references[1]
    position, heading = reference.path.pose_at(np.array(20.0))
    vehicle = BicycleParameters()
    footprint = Footprint.of(vehicle)
    problem = RoadPlanningProblem(
        np.array([*position, float(heading), 5.0, 0.0]), reference, None, PredictedVehicles.none(20), footprint
    )
    samples = {}
    for correlation in (0.0, 0.7):
        config = MPPIConfig(
            horizon_steps=20,
            dt_s=0.1,
            bounds=WIDE,
            seed=4,
            warmup_iterations=1,
            noise_correlation=correlation,
            **ROAD_MPPI_DEFAULTS,
        )
        planner = RoadMPPIPlanner(config, RoadCostConfig(), vehicle)
        planner.plan(problem)
        samples[correlation] = planner._controls.copy()
    np.testing.assert_array_equal(samples[0.0][:, :, :2], 0.0)  # the zero nominal and the zero action
    expected = ar1_filter(samples[0.0][:, :, 2:], 0.7)
    np.testing.assert_allclose(samples[0.7][:, :, 2:], expected, rtol=0, atol=1e-12)


def test_a_config_file_sets_the_correlation_and_the_settings_record_it():
    overrides = {"planner_options": {"mppi": {"noise_correlation": 0.5}}}
    swapping = apply_overrides(make_swap_scenario("swap-sym"), overrides)
    assert all(planner.config.noise_correlation == 0.5 for planner in make_agent_planners(swapping, "mppi", 5.0, 0))
    road = apply_overrides(make_road_scenario("t-junction"), overrides)
    assert all(planner.config.noise_correlation == 0.5 for planner in make_vehicle_planners(road, "mppi", 0.0, 0))
    for scenario in (swapping, road):
        recorded = json.loads(json.dumps(settings_of(scenario)))
        assert recorded["planner_options"]["mppi"]["noise_correlation"] == 0.5
    # The default leaves it off (and out of the recorded settings, as every option not set).
    assert all(
        p.config.noise_correlation == 0.0 for p in make_agent_planners(make_swap_scenario("swap-sym"), "mppi", 5, 0)
    )
    assert "noise_correlation" not in settings_of(make_swap_scenario("swap-sym"))["planner_options"]["mppi"]


@pytest.mark.parametrize("value", [-0.1, 1.0, 1.5, float("nan"), float("inf")])
def test_a_correlation_outside_zero_to_one_names_the_field(value):
    with pytest.raises(ValueError, match=r"noise_correlation: must lie in \[0, 1\)"):
        MPPIConfig(noise_correlation=value)


@pytest.mark.parametrize("value", [True, "0.5", None, (0.5,)])
def test_a_correlation_that_is_not_a_number_names_the_field(value):
    with pytest.raises(ValueError, match=r"noise_correlation: must be a number in \[0, 1\)"):
        MPPIConfig(noise_correlation=value)


def test_the_correlation_defaults_to_white_noise_and_is_stored_as_a_float():
    assert MPPIConfig().noise_correlation == 0.0
    assert type(MPPIConfig(noise_correlation=0).noise_correlation) is float
    assert type(MPPIConfig(noise_correlation=np.float32(0.5)).noise_correlation) is float
