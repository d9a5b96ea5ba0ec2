"""Extra stage-cost terms: in the evaluator's breakdown and total, in every MPPI sample's cost, checked names."""

from dataclasses import dataclass, replace

import numpy as np
import pytest

from legibility.objective import goal_legibility_term
from pa_compare.compiled.rollouts import unicycle_rollout
from pa_compare.core.dynamics import ControlBounds
from pa_compare.core.types import PlanningProblem
from pa_compare.costs.unicycle import CostConfig, evaluate_cost_terms, total_cost
from pa_compare.planning.interface import CandidateGoals
from pa_compare.prediction.observer import GoalObserver, GoalObserverConfig
from planners.mppi.kernel import rollout_positions
from planners.mppi.planner import MPPIConfig, MPPIPlanner, read_only

GOALS = CandidateGoals(((20.0, 10.0), (20.0, -10.0)), 1, (0.7, 0.3), (0.0, 0.0), 0.7)


@dataclass(frozen=True)
class DistanceFromLine:
    """A second, independent stage term: ``weight * k * |y|`` (for the several-terms case)."""

    name: str = "off_line"
    weight: float = 0.5

    def numpy(self, positions):
        steps = np.arange(1, positions.shape[-2] + 1)
        return self.weight * steps * np.abs(positions[..., 1])

    def symbolic(self, position, step):
        import casadi

        return self.weight * step * casadi.fabs(position[1])


def problem():
    observer = GoalObserver(GoalObserverConfig())
    return PlanningProblem(np.array([0.0, 0.0, 0.3]), np.array([20.0, -10.0]), observer.predict(np.zeros(2)))


def random_controls(count=64, seed=0):
    rng = np.random.default_rng(seed)
    return ControlBounds().clip(rng.normal([0.8, 0.0], [0.6, 0.8], size=(count, 20, 2)))


def test_the_evaluator_reports_each_stage_term_under_its_name_and_in_the_total():
    term, line = goal_legibility_term(GOALS), DistanceFromLine()
    plain = CostConfig(predictability_weight=3.0, kl_method="weighted")
    with_terms = replace(plain, stage_terms=(term, line))
    controls = random_controls()
    states = unicycle_rollout(problem().state, controls, 0.2)
    base, extended = (
        evaluate_cost_terms(states, controls, problem(), plain),
        evaluate_cost_terms(states, controls, problem(), with_terms),
    )
    positions = states[:, 1:, :2]
    np.testing.assert_allclose(extended["legibility"], term.numpy(positions).sum(-1))
    np.testing.assert_allclose(extended["off_line"], line.numpy(positions).sum(-1))
    for name in base:
        np.testing.assert_array_equal(extended[name], base[name])
    np.testing.assert_allclose(total_cost(extended), total_cost(base) + extended["legibility"] + extended["off_line"])


def test_stage_term_names_must_not_clash():
    with pytest.raises(ValueError, match="stage_terms: name 'goal' is already taken"):
        CostConfig(stage_terms=(DistanceFromLine(name="goal"),))
    with pytest.raises(ValueError, match="stage_terms: name 'off_line' is already taken"):
        CostConfig(stage_terms=(DistanceFromLine(), DistanceFromLine()))
    with pytest.raises(ValueError, match="stage_terms"):
        CostConfig(stage_terms=("legibility",))


def test_kernel_rollout_positions_equal_the_numpy_rollout():
    controls = random_controls(count=50, seed=3)
    out = np.empty((50, 20, 2))
    for series in (True, False):
        # A read-only state, as the planner passes it (one compilation for both callers).
        rollout_positions(
            read_only([1.0, -2.0, 0.4]), np.ascontiguousarray(controls.transpose(1, 2, 0)), 0.2, series, out
        )
        expected = unicycle_rollout(np.array([1.0, -2.0, 0.4]), controls, 0.2)[:, 1:, :2]
        np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_every_mppi_sample_cost_includes_the_stage_terms(backend):
    # Oracle: the numpy evaluator on the planner's own last samples.
    cost = CostConfig(
        predictability_weight=2.0, kl_method="weighted", stage_terms=(goal_legibility_term(GOALS), DistanceFromLine())
    )
    planner = MPPIPlanner(MPPIConfig(num_samples=200, warmup_iterations=2, backend=backend, temperature=3.0), cost)
    planner.plan(problem())
    controls = planner._controls.transpose(2, 0, 1)  # the last iteration's samples (M, H, 2)
    terms = evaluate_cost_terms(unicycle_rollout(problem().state, controls, 0.2), controls, problem(), cost)
    np.testing.assert_allclose(planner._costs, total_cost(terms), rtol=1e-10)
    # Without the stage terms the costs would differ: the check sees them.
    assert np.max(np.abs(terms["legibility"] + terms["off_line"])) > 1.0


def test_the_plan_breakdown_carries_the_stage_term():
    term = goal_legibility_term(GOALS)
    cost = CostConfig(kl_method="weighted", stage_terms=(term,))
    plan = MPPIPlanner(MPPIConfig(num_samples=100, warmup_iterations=1), cost).plan(problem())
    # The term's own per-step values on the planned positions, summed: an independent path to the number.
    assert plan.cost_breakdown["legibility"] == pytest.approx(float(np.sum(term.numpy(plan.states[1:, :2]))))
    without = evaluate_cost_terms(plan.states, plan.controls, problem(), replace(cost, stage_terms=()))
    assert plan.total_cost == pytest.approx(float(total_cost(without)) + plan.cost_breakdown["legibility"])


def test_a_stage_term_with_the_wrong_output_shape_is_rejected():
    class SummedTooEarly:
        name = "summed"

        def numpy(self, positions):
            return np.sum(positions[..., 0], axis=-1)  # (...), not (..., H)

        def symbolic(self, position, step):
            return position[0]

    cost = CostConfig(stage_terms=(SummedTooEarly(),))
    with pytest.raises(ValueError, match="summed.*one cost per step"):
        MPPIPlanner(MPPIConfig(num_samples=10, warmup_iterations=1), cost).plan(problem())
