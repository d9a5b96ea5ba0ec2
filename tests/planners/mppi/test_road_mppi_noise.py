"""The road MPPI planner's noise: ``MPPIConfig.noise = "philox"`` and ``noise_correlation`` (issue 16).

Oracles: the raw counter-based normals of the planner's key and iteration counter
(``kernel.philox_normals``, the generator itself is checked against Random123's known answers in
``test_mppi_options.py``) and a numpy reimplementation of the numpy generators' block order, turned
into samples by hand (``clip(nominal + L y)`` with ``y`` the normals or their AR(1) filter, sample 0
the nominal and 1 the zero action); determinism, seed dependence and thread-count independence by
construction; ``reset`` against a fresh planner. The default one-call iteration
(``road_sample_and_cost``) against the separate compiled sampler, kernel and importance update.
"""

import numba
import numpy as np
import pytest

from pa_compare.compiled.sfc64 import sfc64_state
from pa_compare.core.dynamics import BicycleParameters
from pa_compare.core.types import Prediction
from pa_compare.costs.predictability_modes import PredictabilityMode
from pa_compare.costs.road import Footprint, PredictedVehicles, RoadCostConfig, RoadPlanningProblem
from pa_compare.families.road.scenario import make_road_scenario
from pa_compare.planning.interface import RoadPlannerSpec
from pa_compare.planning.registry import make_planner
from planners.mppi.kernel import NOISE_STREAMS, importance_update, philox_normals, sample_controls
from planners.mppi.planner import noise_generators, philox_key
from planners.mppi.road_kernel import road_rollout_costs, road_sample_and_cost
from planners.mppi.road_planner import ROAD_MPPI_DEFAULTS, RoadMPPIPlanner

VEHICLE = BicycleParameters()
FOOTPRINT = Footprint.of(VEHICLE)
HORIZON = 20
DT = 0.1
COST = RoadCostConfig(predictability_weight=5.0)
MODES = {"fixed": PredictabilityMode(), "adaptive": PredictabilityMode("adaptive")}


def planner_for(cost: RoadCostConfig, seed: int = 0, **options) -> RoadMPPIPlanner:
    """Road MPPI as the registry builds it (the road defaults, 400 x 20), with ``options``."""
    spec = RoadPlannerSpec(cost=cost, vehicle=VEHICLE, horizon_steps=HORIZON, dt_s=DT, seed=seed)
    return make_planner("mppi", spec, **options)


def road_problem() -> RoadPlanningProblem:
    """The t-junction's left turn entered at 6 m/s, one car ahead on the same path, and an ego
    prediction along the path: every term of the cost is active."""
    reference = make_road_scenario("t-junction").references[1]
    path = reference.path
    position, heading = path.pose_at(np.array(50.0))
    state = np.array([*position, float(heading) + 0.02, 6.0, 0.0])
    times = DT * np.arange(1, HORIZON + 1)
    centre, yaw = path.pose_at(58.0 + 4.0 * times)
    circles = FOOTPRINT.circles(centre, yaw)[:, None]  # (H, 1, 3, 2)
    covariances = (0.1 + 0.2 * times)[:, None, None, None] * np.eye(2)  # (H, 1, 2, 2)
    means, _ = path.pose_at(50.0 + 5.0 * times)
    prediction = Prediction.gaussian(means, (0.3 + 0.5 * times)[:, None, None] ** 2 * np.eye(2))
    others = PredictedVehicles(circles, covariances, FOOTPRINT.radius_m)
    return RoadPlanningProblem(state, reference, prediction, others, FOOTPRINT)


def ar1_filter(white: np.ndarray, correlation: float) -> np.ndarray:
    """``y_0 = z_0``, ``y_k = rho y_{k-1} + sqrt(1 - rho^2) z_k`` along axis 0 of ``(H, ...)``."""
    filtered = np.empty_like(white)
    filtered[0] = white[0]
    for k in range(1, len(white)):
        filtered[k] = correlation * filtered[k - 1] + np.sqrt(1.0 - correlation**2) * white[k]
    return filtered


def numpy_normals(seed: int, draws_before: int, samples: int, horizon: int) -> np.ndarray:
    """``(H, 2, M)`` the numpy noise's ``z`` of one iteration, after ``draws_before`` earlier
    iterations: block ``c`` of the samples draws from generator ``c``, step by step, two numbers per
    sample but the nominal (0) and the zero action (1); entries 0 and 1 stay 0."""
    z = np.zeros((horizon, 2, samples))
    for block, generator in enumerate(noise_generators(seed)):
        lo, hi = block * samples // NOISE_STREAMS, (block + 1) * samples // NOISE_STREAMS
        drawn = (hi - max(lo, 2)) * horizon * 2
        generator.standard_normal(draws_before * drawn)  # the earlier iterations' numbers
        for k in range(horizon):
            for m in range(max(lo, 2), hi):
                z[k, :, m] = generator.standard_normal(2)
    return z


def expected_samples(planner, nominal: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``(H, 2, M)`` ``clip(nominal + L y)`` with ``y`` the AR(1) filter of ``z`` (white at rho = 0),
    sample 0 the clipped nominal and sample 1 the clipped zero action."""
    config = planner.config
    chol = np.linalg.cholesky(np.asarray(config.noise_covariance, dtype=float))
    y = ar1_filter(z, config.noise_correlation) if config.noise_correlation > 0 else z
    raw = nominal[:, :, None] + np.einsum("ij,kjm->kim", chol, y)
    raw[:, :, 0] = nominal
    raw[:, :, 1] = 0.0
    low, high = np.asarray(config.bounds.low)[None, :, None], np.asarray(config.bounds.high)[None, :, None]
    return np.clip(raw, low, high)


@pytest.mark.parametrize("mode", sorted(MODES))
@pytest.mark.parametrize("correlation", [0.0, 0.7])
@pytest.mark.parametrize("noise", ["numpy", "philox"])
def test_road_samples_are_the_clipped_nominal_plus_cholesky_times_the_configured_normals(noise, correlation, mode):
    """The samples of the third iteration (a warm step after two warm-up iterations) around the warm
    start: the philox normals of the planner's key at counter 2, or the numpy generators' third
    iteration of draws; with rho > 0 their AR(1) filter. The default road bounds clip some samples."""
    problem = road_problem()
    planner = planner_for(
        COST, seed=11, noise=noise, noise_correlation=correlation, warmup_iterations=2, predictability=MODES[mode]
    )
    assert planner.config.num_samples == ROAD_MPPI_DEFAULTS["num_samples"]
    planner.plan(problem)
    nominal = planner.nominal_controls
    planner.plan(problem)
    horizon, samples = planner.config.horizon_steps, planner.config.num_samples
    if noise == "philox":
        z = np.empty((horizon, 2, samples))
        philox_normals(philox_key(11), 2, samples, horizon, z)
    else:
        z = numpy_normals(11, 2, samples, horizon)
    expected = expected_samples(planner, nominal, z)
    assert np.mean(expected != expected_samples(planner, nominal, 0.0 * z)) > 0.5  # the noise moves samples
    bounds = planner.config.bounds
    clipped = (expected == np.asarray(bounds.low)[None, :, None]) | (expected == np.asarray(bounds.high)[None, :, None])
    assert np.any(clipped[:, :, 2:])  # and some are clipped (the steering rate's std 0.32 against 0.4 rad/s)
    np.testing.assert_allclose(planner._controls, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("correlation", [0.0, 0.8])
def test_philox_road_plans_are_deterministic_for_a_seed_and_independent_of_the_thread_count(correlation):
    assert numba.config.NUMBA_NUM_THREADS >= 2  # tests/conftest.py provides two threads
    problem = road_problem()

    def planner(seed=5, threads=1):
        return planner_for(COST, seed=seed, noise="philox", noise_correlation=correlation, num_threads=threads)

    planners = {threads: planner(threads=threads) for threads in (1, 2)}
    steps = []
    for _ in range(3):
        one, two = (planners[threads].plan(problem) for threads in (1, 2))
        np.testing.assert_array_equal(one.controls, two.controls)
        np.testing.assert_array_equal(one.rollouts, two.rollouts)
        np.testing.assert_array_equal(planners[1]._controls, planners[2]._controls)
        steps.append(one)
    again = planner()
    for step in steps:
        plan = again.plan(problem)
        np.testing.assert_array_equal(plan.controls, step.controls)
        np.testing.assert_array_equal(plan.rollout_weights, step.rollout_weights)
    other_seed = planner(seed=6).plan(problem)
    assert np.max(np.abs(other_seed.controls - steps[0].controls)) > 1e-3
    numpy_noise = planner_for(COST, seed=5, noise_correlation=correlation).plan(problem)
    assert np.max(np.abs(numpy_noise.controls - steps[0].controls)) > 1e-3  # the option is honoured


def test_reset_restarts_the_philox_counter_of_the_road_planner():
    problem = road_problem()
    planner = planner_for(COST, seed=2, noise="philox", warmup_iterations=3)
    first = [planner.plan(problem) for _ in range(3)]
    # 3 warm-up iterations and 2 warm steps of one: the counter is at 5.
    assert planner._noise_iteration == 5
    planner.reset()
    assert planner._noise_iteration == 0
    for plan in first:
        replanned = planner.plan(problem)
        np.testing.assert_array_equal(replanned.controls, plan.controls)
        np.testing.assert_array_equal(replanned.rollouts, plan.rollouts)


@pytest.mark.parametrize("correlation", [0.0, 0.7])
@pytest.mark.parametrize("samples", [2, 3, 5, 9, 401])
def test_the_one_call_sampling_and_costing_equals_the_separate_sampler_and_kernel_to_the_bit(samples, correlation):
    """``road_sample_and_cost`` (draws from the generators' SFC64 words, samples and costs in one call)
    against the compiled sampler with the generators themselves (``kernel.sample_controls``) and
    ``road_rollout_costs``: samples and costs equal, and the generators left in the same state, over
    three passes, for block sizes with and without samples 0 and 1, a full noise covariance (every
    Cholesky entry counts) and AR(1) noise."""
    problem = road_problem()
    planner = planner_for(COST, seed=4, num_samples=samples, noise_covariance=((3.0, 0.4), (0.4, 0.2)))
    planner.plan(problem)  # a warm nominal, clipped somewhere
    inputs = planner._kernel_inputs(problem)
    config = planner.config
    reference = noise_generators(9)
    compiled = noise_generators(9)
    states = tuple(sfc64_state(generator) for generator in compiled)
    nominal = planner._nominal
    for _ in range(3):
        around = nominal
        controls, costs = np.empty((HORIZON, 2, samples)), np.empty(samples)
        sample_controls(nominal, planner._noise_chol, reference, planner._low, planner._high, controls, correlation)
        road_rollout_costs(inputs, controls, costs, np.empty((0, HORIZON, 5)))
        got_controls, got_costs = np.empty_like(controls), np.empty_like(costs)
        road_sample_and_cost(
            inputs,
            nominal,
            planner._noise_chol,
            states,
            np.empty(2 * HORIZON * (samples - 2)),
            planner._low,
            planner._high,
            correlation,
            got_controls,
            got_costs,
        )
        np.testing.assert_array_equal(got_controls, controls)
        np.testing.assert_array_equal(got_costs, costs)
        for mine, theirs in zip(compiled, reference):
            np.testing.assert_array_equal(
                mine.bit_generator.state["state"]["state"], theirs.bit_generator.state["state"]["state"]
            )
        weights, mean = np.empty(samples), np.empty((HORIZON, 2))
        assert importance_update(costs, controls, config.temperature, weights, mean) > 0
        nominal = config.bounds.clip(mean)  # the next pass around the new mean
    if samples > 2:  # the noise moved the drawn samples off the nominal they were drawn around
        assert np.any(controls[:, :, 2:] != config.bounds.clip(around)[:, :, None])


def test_a_copied_or_pickled_road_planner_draws_from_its_own_generators():
    """The planner keeps views of its generators' SFC64 words; a deep copy and a pickle round trip plan
    what the original plans, and their generators (not the original's) move on."""
    import copy
    import pickle

    problem = road_problem()
    original = planner_for(COST, seed=3)
    original.plan(problem)
    copies = [copy.deepcopy(original), pickle.loads(pickle.dumps(original))]
    words = [g.bit_generator.state["state"]["state"].copy() for g in original._generators]
    expected = original.plan(problem)
    read_only = {
        name for name, value in vars(original).items() if isinstance(value, np.ndarray) and not value.flags.writeable
    }
    for twin in copies:
        # Read-only arrays stay read-only: a writable one in the kernel's inputs is another compiled
        # specialisation of the road kernel (about 45 s on a fresh cache).
        assert read_only and read_only == {
            name for name, value in vars(twin).items() if isinstance(value, np.ndarray) and not value.flags.writeable
        }
        before = [g.bit_generator.state["state"]["state"].copy() for g in twin._generators]
        np.testing.assert_array_equal(before, words)
        plan = twin.plan(problem)
        np.testing.assert_array_equal(plan.controls, expected.controls)
        np.testing.assert_array_equal(plan.rollouts, expected.rollouts)
        after = [g.bit_generator.state["state"]["state"] for g in twin._generators]
        assert not np.array_equal(after, before)  # the twin's own generators drew
