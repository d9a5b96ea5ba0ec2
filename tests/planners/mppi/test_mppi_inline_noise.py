"""The unicycle planner's default noise drawn inline (``sample_and_cost_inline``): the same numbers.

Oracles: the generator-object kernel ``sample_and_cost`` (a second implementation, whose draws are
numba's ``Generator.standard_normal``, i.e. numpy's), numpy's own ``standard_normal`` for the
generators' state afterwards, and a fresh planner for ``reset``, copies and pickles.
"""

import copy
import pickle

import numpy as np
import pytest

from pa_compare.compiled.sfc64 import sfc64_state
from pa_compare.core.types import Obstacles, PlanningProblem
from pa_compare.costs.unicycle import CostConfig, PredictabilityTables
from pa_compare.prediction.observer import GoalObserver, GoalObserverConfig
from planners.mppi.kernel import NOISE_STREAMS, sample_and_cost, sample_and_cost_inline
from planners.mppi.planner import MPPIConfig, MPPIPlanner, noise_generators

GOAL = np.array([20.0, -10.0])
EVERY_TERM = CostConfig(control_effort_weights=(0.3, 0.7), collision_weight=50.0, predictability_weight=4.0)


def rich_problem(horizon, position=(0.0, 0.0)):
    """KL, control effort and obstacles on the sampled paths: every kernel term is active."""
    prediction = GoalObserver(GoalObserverConfig(horizon_steps=horizon)).predict(np.asarray(position))
    centres = np.tile([[1.0, 0.1], [2.0, -0.4]], (horizon, 1, 1))
    return PlanningProblem(np.array([*position, 0.1]), GOAL, prediction, Obstacles(centres, np.array([0.8, 1.2])))


def generator_words(generators):
    """The SFC64 state words of each generator as numpy reports them (Python ints)."""
    return [[int(word) for word in g.bit_generator.state["state"]["state"]] for g in generators]


def both_kernels(samples, horizon, correlation, seed=7):
    """``(controls, costs, generators)`` of the generator-object kernel and of the inline one, from
    the same seed, the same nominal and the same cost inputs."""
    planner = MPPIPlanner(MPPIConfig(num_samples=samples, horizon_steps=horizon), EVERY_TERM)
    problem = rich_problem(horizon)
    inputs = planner._kernel_cost_inputs(
        problem, PredictabilityTables.build(problem.ego_prediction, EVERY_TERM, horizon)
    )
    nominal = np.linspace([0.2, -0.3], [1.1, 0.4], horizon)
    chol = np.linalg.cholesky(np.array([[0.3, 0.05], [0.05, 0.2]]))
    low, high = planner._low, planner._high
    results = []
    for inline in (False, True):
        generators = noise_generators(seed)
        controls, costs = np.empty((horizon, 2, samples)), np.empty(samples)
        if inline:
            states = tuple(sfc64_state(g) for g in generators)
            normals = np.full(2 * horizon * max(samples - 2, 0), np.nan)
            sample_and_cost_inline(
                problem.state, nominal, chol, states, normals, low, high, inputs, controls, costs, correlation
            )
        else:
            sample_and_cost(problem.state, nominal, chol, generators, low, high, inputs, controls, costs, correlation)
        results.append((controls, costs, generators))
    return results


@pytest.mark.parametrize("correlation", [0.0, 0.7])
@pytest.mark.parametrize(("samples", "horizon"), [(2, 5), (3, 5), (5, 4), (300, 20), (401, 20), (800, 30)])
def test_inline_kernel_is_bit_identical_to_the_generator_kernel(samples, horizon, correlation):
    """Samples, costs and the generators' state afterwards, to the bit (counts where some blocks hold
    only the nominal / zero action, or nothing, included)."""
    (controls, costs, generators), (inline_controls, inline_costs, inline_generators) = both_kernels(
        samples, horizon, correlation
    )
    np.testing.assert_array_equal(inline_controls, controls)
    np.testing.assert_array_equal(inline_costs, costs)
    assert generator_words(inline_generators) == generator_words(generators)


@pytest.mark.parametrize("correlation", [0.0, 0.7])
def test_the_planners_generators_move_on_exactly_as_numpys_own_draws(correlation):
    """After ``iterations`` kernel calls each generator is where numpy's ``standard_normal`` of the
    block's ``2 H (n_c)`` numbers per call leaves it, and the next numbers it draws are numpy's."""
    samples, horizon, iterations, seed = 301, 9, 3, 11
    config = MPPIConfig(
        num_samples=samples, horizon_steps=horizon, warmup_iterations=iterations, seed=seed,
        noise_correlation=correlation, backend="numba",
    )  # fmt: skip
    planner = MPPIPlanner(config, EVERY_TERM)
    planner.plan(rich_problem(horizon))
    expected = noise_generators(seed)
    for block, generator in enumerate(expected):
        lo, hi = block * samples // NOISE_STREAMS, (block + 1) * samples // NOISE_STREAMS
        for _ in range(iterations):
            generator.standard_normal(2 * horizon * (hi - max(lo, 2)))
    assert generator_words(planner._generators) == generator_words(expected)
    np.testing.assert_array_equal(
        [g.standard_normal(5) for g in planner._generators], [g.standard_normal(5) for g in expected]
    )


def plans(planner, horizon, steps):
    """Controls, sample costs and weights of ``steps`` plans from moving starts."""
    out = []
    for step in range(steps):
        plan = planner.plan(rich_problem(horizon, (0.1 * step, 0.0)))
        out.append((plan.controls, planner._costs.copy(), planner._weights.copy(), plan.effective_sample_size))
    return out


def assert_same_plans(first, second):
    for a, b in zip(first, second, strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)


def make_planner(**overrides):
    config = MPPIConfig(num_samples=300, horizon_steps=12, warmup_iterations=3, temperature=3.0, **overrides)
    return MPPIPlanner(config, EVERY_TERM)


def test_reset_restarts_the_inline_noise_like_a_fresh_planner():
    planner = make_planner(seed=4)
    plans(planner, 12, 2)
    planner.reset()
    assert_same_plans(plans(planner, 12, 3), plans(make_planner(seed=4), 12, 3))


def read_only_attributes(planner) -> set[str]:
    """The names of the planner's read-only array attributes."""
    return {
        name for name, value in vars(planner).items() if isinstance(value, np.ndarray) and not value.flags.writeable
    }


@pytest.mark.parametrize("duplicate", [copy.deepcopy, lambda p: pickle.loads(pickle.dumps(p))])
def test_a_copied_planner_draws_from_its_own_generators(duplicate):
    """A copy continues the original's noise (the same plans) without moving the original's
    generators: its state views are rebuilt on its own generators, not copied."""
    original = make_planner(seed=9)
    plans(original, 12, 1)
    clone = duplicate(original)
    # Read-only arrays stay read-only (a writable one in the kernels' inputs is another compiled specialisation).
    assert read_only_attributes(clone) == read_only_attributes(original) != set()
    words_before = generator_words(original._generators)
    clone_plans = plans(clone, 12, 2)
    assert generator_words(original._generators) == words_before
    assert_same_plans(clone_plans, plans(original, 12, 2))
    assert generator_words(clone._generators) == generator_words(original._generators)  # both moved on
