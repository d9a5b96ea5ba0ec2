"""Issue 13: the conflict floor in the unicycle and road MPPI planners, call by call.

Oracle: after every plan call (one iteration each), the lambda the planner logged is recomputed from
that iteration's samples: the rule alone (``adaptive_lambda`` / ``constrained_lambda`` with the
planner's temperature rule, no floor) and, while the closeness to the other agent does not fall,
the larger of that and the previous call's lambda (``conflict_floor``'s definition).
"""

from __future__ import annotations

import numpy as np
import pytest

from pa_compare.core.types import Obstacles, PlanningProblem
from pa_compare.costs.predictability_modes import PredictabilityMode, adaptive_lambda, constrained_lambda
from pa_compare.families.single_agent.scenario import SingleAgentScenario
from pa_compare.planning.registry import make_planner
from pa_compare.prediction.observer import GoalObserver
from planners.mppi.planner import softmax_temperature


def _rule_alone(planner, closeness):
    def temperature_of(costs):
        return softmax_temperature(planner.config, costs)

    task, kl, mode = planner._costs, planner._kl_costs, planner._mode
    if mode.kind == "adaptive":
        return adaptive_lambda(mode, task, kl, closeness, temperature_of)
    return constrained_lambda(mode.slack, task, kl, temperature_of, mode.saturation)


@pytest.mark.parametrize("kind", ["adaptive", "lexicographic"])
def test_unicycle_mppi_lambda_is_held_while_the_other_agent_approaches(kind):
    scenario = SingleAgentScenario()
    state = np.asarray(scenario.start_state, dtype=float)
    options = {"num_samples": 200, "temperature": 3.0, "warmup_iterations": 1, "iterations_per_step": 1}
    mode = PredictabilityMode(kind, conflict_hysteresis=True)
    planner = make_planner("mppi", scenario.planner_spec(1.0, 0), **options, predictability=mode)
    horizon = planner.config.horizon_steps
    prediction = GoalObserver(scenario.observer_config()).predict(state[:2])
    # Another agent standing 6 m ahead of the start, then 4, 3, 2.5 (the conflict grows), then 5, 8
    # (it recedes): the closeness r / d rises, then falls.
    heading = np.array([np.cos(state[2]), np.sin(state[2])])
    previous_lambda, previous_closeness, held = None, None, 0
    for distance in (6.0, 4.0, 3.0, 2.5, 5.0, 8.0):
        centre = state[:2] + distance * heading
        obstacles = Obstacles(np.broadcast_to(centre, (horizon, 1, 2)).copy(), np.array([1.0]))
        problem = PlanningProblem(
            state=state, goal=np.array(scenario.goals[1]), ego_prediction=prediction, obstacles=obstacles
        )
        planner.plan(problem)
        closeness = planner._mode_closeness
        assert 0 < closeness <= 1
        own = _rule_alone(planner, closeness if kind == "adaptive" else 0.0)
        grows = previous_closeness is not None and closeness >= previous_closeness
        expected = max(own, previous_lambda) if grows else own
        assert planner.predictability_lambda == expected
        held += grows and previous_lambda > own
        previous_lambda, previous_closeness = planner.predictability_lambda, closeness
    assert held > 0  # the floor bound in at least one call (else the test would not test it)
    # reset: the next episode's first call has no floor
    planner.reset()
    planner.plan(problem)
    assert planner.predictability_lambda == _rule_alone(planner, planner._mode_closeness if kind == "adaptive" else 0.0)


def test_unicycle_mppi_without_others_or_hysteresis_is_the_rule_alone():
    """No other agent (the single agent): closeness 0, no floor; hysteresis off: no floor either."""
    scenario = SingleAgentScenario()
    state = np.asarray(scenario.start_state, dtype=float)
    options = {"num_samples": 200, "temperature": 3.0, "warmup_iterations": 1, "iterations_per_step": 1}
    problem = PlanningProblem(
        state=state,
        goal=np.array(scenario.goals[1]),
        ego_prediction=GoalObserver(scenario.observer_config()).predict(state[:2]),
    )
    on = make_planner("mppi", scenario.planner_spec(1.0, 0), **options, predictability=PredictabilityMode("adaptive"))
    off = make_planner(
        "mppi",
        scenario.planner_spec(1.0, 0),
        **options,
        predictability=PredictabilityMode("adaptive", conflict_hysteresis=False),
    )
    for _ in range(3):
        a, b = on.plan(problem), off.plan(problem)
        np.testing.assert_array_equal(a.states, b.states)
        assert on.predictability_lambda == off.predictability_lambda == _rule_alone(on, 0.0)
