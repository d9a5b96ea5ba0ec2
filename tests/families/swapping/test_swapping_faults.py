"""Numerical faults in the swapping closed loop (``pa_compare.families.plan_faults``).

A planner's NaN plan is never executed (the agent coasts on its shifted previous plan, the
agent-step counts in ``planner_failures``); a game that does not converge falls back and counts in
``game_failures``; a non-finite game solution fails the episode naming the step.
"""

from dataclasses import replace

import numpy as np
import pytest

from pa_compare.core.dynamics import unicycle_step
from pa_compare.core.types import Plan
from pa_compare.families.plan_faults import NON_FINITE_PLAN, PredictionFault
from pa_compare.families.swapping.closed_loop import make_game_model, simulate_multi_agent
from pa_compare.families.swapping.metrics import multi_agent_metrics
from pa_compare.families.swapping.scenario import make_swap_scenario
from pa_compare.prediction.game import GameSolution

DT = 0.2


def rollout(state, controls):
    states = [np.asarray(state, float)]
    for control in controls:
        states.append(unicycle_step(states[-1], control, DT))
    return np.stack(states)


class FakePlanner:
    """Heads for its goal at 1 m/s with a step-dependent turn; NaN controls at ``bad_steps``."""

    def __init__(self, horizon, bad_steps=()):
        self.horizon, self.bad_steps = horizon, set(bad_steps)
        self.calls, self.resets = 0, 0

    def reset(self):
        self.resets += 1

    def plan(self, problem):
        step = self.calls
        self.calls += 1
        controls = np.stack([[1.0, 0.01 * (step + 1) * (i + 1)] for i in range(self.horizon)])
        states = rollout(problem.state, controls)
        if step in self.bad_steps:
            controls = np.full_like(controls, np.nan)
        return Plan(states, controls, {"goal": 1.0}, 1e-3)


class FakeGame:
    """Predicts every agent standing still (``nan_at``: from that step on, NaN states)."""

    def __init__(self, scenario, nan_at=None):
        self.scenario, self.nan_at, self.calls = scenario, nan_at, 0

    def reset(self):
        self.calls = 0

    def solve(self, joint):
        step = self.calls
        self.calls += 1
        count, horizon = self.scenario.num_agents, self.scenario.horizon_steps
        states = np.repeat(joint[:, None, :], horizon + 1, axis=1)
        if self.nan_at is not None and step >= self.nan_at:
            states[:, 1:] = np.nan
        pairs = tuple((i, j) for i in range(count) for j in range(i + 1, count))
        return GameSolution(
            states=states,
            controls=np.zeros((count, horizon, 2)),
            slacks=np.zeros((len(pairs), horizon)),
            pairs=pairs,
            prediction_std_m=0.5,
            status="ok",
            iterations=0,
            solve_time_s=0.0,
        )


def short_scenario(**kwargs):
    return make_swap_scenario("swap-sym", max_time_s=1.0, **kwargs)


def test_a_nan_plan_of_one_agent_is_replaced_and_counted_and_the_others_are_untouched():
    scenario = short_scenario()
    horizon = scenario.horizon_steps
    planners = [FakePlanner(horizon, bad_steps=(2, 3) if agent == 1 else ()) for agent in range(scenario.num_agents)]
    log = simulate_multi_agent(scenario, planners, scenario.initial_states(0), game_model=FakeGame(scenario))
    assert np.all(np.isfinite(log.states)) and np.all(np.isfinite(log.plan_states))
    assert multi_agent_metrics(log)["planner_failures"] == 2
    for step in (2, 3):
        assert log.plan_statuses[step][1].startswith(NON_FINITE_PLAN)
        assert "shifted previous plan" in log.plan_statuses[step][1]
        assert np.isnan(log.plan_costs[step, 1])
    # Agent 1 executes its step-1 plan's second and then third control; every other agent its own plan.
    np.testing.assert_array_equal(log.controls[2, 1], [1.0, 0.01 * 2 * 2])
    np.testing.assert_array_equal(log.controls[3, 1], [1.0, 0.01 * 2 * 3])
    for step in range(log.num_steps):
        for agent in (0, 2, 3):
            np.testing.assert_array_equal(log.controls[step, agent], [1.0, 0.01 * (step + 1)])
            assert log.plan_statuses[step][agent] == "ok"
    assert planners[1].resets == 3 and planners[0].resets == 1


def test_a_nan_first_plan_executes_a_zero_control():
    scenario = short_scenario()
    planners = [FakePlanner(scenario.horizon_steps, bad_steps=(0,)) for _ in range(scenario.num_agents)]
    log = simulate_multi_agent(scenario, planners, scenario.initial_states(0), game_model=FakeGame(scenario))
    np.testing.assert_array_equal(log.controls[0], 0.0)
    np.testing.assert_array_equal(log.states[1], log.states[0])
    assert all("zero control" in status for status in log.plan_statuses[0])
    assert multi_agent_metrics(log)["planner_failures"] == scenario.num_agents


def test_a_non_finite_game_solution_fails_the_episode_naming_the_step():
    scenario = short_scenario()
    planners = [FakePlanner(scenario.horizon_steps) for _ in range(scenario.num_agents)]
    with pytest.raises(PredictionFault, match=r"step 2: the game's solution is invalid \(states: contains NaN"):
        simulate_multi_agent(scenario, planners, scenario.initial_states(0), game_model=FakeGame(scenario, nan_at=2))


def test_a_game_that_never_converges_falls_back_every_step_and_is_counted():
    scenario = short_scenario()
    scenario = replace(scenario, game=replace(scenario.game, max_iterations=1, cold_start_restarts=0))
    planners = [FakePlanner(scenario.horizon_steps) for _ in range(scenario.num_agents)]
    log = simulate_multi_agent(scenario, planners, scenario.initial_states(0), game_model=make_game_model(scenario))
    assert log.num_steps == 5
    assert all(status.startswith("solver failed") for status in log.game_statuses), log.game_statuses
    assert "straight-line guess" in log.game_statuses[0] and "shifted previous solution" in log.game_statuses[1]
    metrics = multi_agent_metrics(log)
    assert metrics["game_failures"] == 5 and metrics["planner_failures"] == 0
    assert np.all(np.isfinite(log.game_states)) and np.all(np.isfinite(log.states))
