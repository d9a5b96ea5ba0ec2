"""Short seeded multi-agent closed loops: properties that must hold for any working coordination."""

import pickle
from dataclasses import replace
from functools import partial

import numpy as np
import pytest

from pa_compare.experiment.sweep import Run
from pa_compare.families.swapping.closed_loop import simulate_multi_agent
from pa_compare.families.swapping.episode import make_agent_planners, run_multi_agent_episode
from pa_compare.families.swapping.metrics import MULTI_AGENT_WALL_CLOCK_METRICS, min_separation_m, multi_agent_metrics
from pa_compare.families.swapping.scenario import make_swap_scenario


class RecordingPlanner:
    """Wraps a planner and keeps every problem it was given."""

    def __init__(self, inner):
        self.inner, self.problems = inner, []

    def plan(self, problem):
        self.problems.append(problem)
        return self.inner.plan(problem)

    def reset(self):
        self.inner.reset()
        self.problems = []


def test_swap_sym_start_every_agent_sees_the_shared_game_and_progresses():
    scenario = make_swap_scenario("swap-sym", max_time_s=5.0)
    planners = [RecordingPlanner(p) for p in make_agent_planners(scenario, "mppi", 2.5, run_seed=0)]
    solutions = []
    log = simulate_multi_agent(
        scenario,
        planners,
        scenario.initial_states(0),
        on_step=lambda step, state, solution, plans: solutions.append(solution),
    )
    assert log.num_steps == 25 and len(solutions) == 25
    for step, solution in enumerate(solutions):
        for agent, planner in enumerate(planners):
            problem = planner.problems[step]
            # Its own prediction is the game's prediction of it...
            np.testing.assert_array_equal(problem.ego_prediction.means[:, 0], solution.means[agent])
            # ...and it avoids exactly the game's predictions of the others.
            others = [j for j in range(4) if j != agent]
            np.testing.assert_array_equal(problem.obstacles.centres, solution.means[others].transpose(1, 0, 2))
    np.testing.assert_array_equal(log.game_states, np.stack([s.states for s in solutions]))
    start_gap = np.linalg.norm(log.states[0, :, :2] - log.goals, axis=-1)
    end_gap = np.linalg.norm(log.states[-1, :, :2] - log.goals, axis=-1)
    assert np.all(start_gap - end_gap > 4.0)  # at least 4 m of progress in 5 s, every agent
    assert min_separation_m(log) > 2 * scenario.agent_radius_m


def test_circle_2_swaps_without_collision_and_is_deterministic():
    run = Run("circle-2", "mppi", 2.5, seed=1, run_index=0)
    row, log = run_multi_agent_episode(run)
    assert row["success"] and not row["collision"] and row["reached_fraction"] == 1.0
    assert row["min_separation_m"] > 2 * log.agent_radius_m
    # The two agents passed each other (their relative vector turned by about pi) on one side.
    assert row["ccw_pass_fraction"] in (0.0, 1.0)
    # Parked agents stay put after arrival.
    for agent in range(2):
        arrived = log.arrival_steps[agent]
        np.testing.assert_array_equal(
            log.states[arrived:, agent], np.broadcast_to(log.states[arrived, agent], log.states[arrived:, agent].shape)
        )
    again, _ = run_multi_agent_episode(run)
    for name in row:
        if name not in MULTI_AGENT_WALL_CLOCK_METRICS:
            assert again[name] == row[name] or (np.isnan(again[name]) and np.isnan(row[name])), name


def test_the_episode_function_pickles_with_a_bound_scenario():
    scenario = make_swap_scenario("circle-3", max_time_s=0.4)
    episode = pickle.loads(pickle.dumps(partial(run_multi_agent_episode, scenarios={"circle-3": scenario})))
    row, log = episode(Run("circle-3", "mppi", 0.0, seed=0, run_index=0))
    assert log.num_steps == 2 and set(row) == set(multi_agent_metrics(log))
    with pytest.raises(ValueError, match="scenarios: 'swap-sym' maps to a scenario named 'circle-3'"):
        run_multi_agent_episode(Run("swap-sym", "mppi", 0.0, 0, 0), scenarios={"swap-sym": scenario})


def test_planner_count_and_start_shape_are_checked():
    scenario = make_swap_scenario("circle-2")
    planners = make_agent_planners(scenario, "mppi", 0.0, 0)
    with pytest.raises(ValueError, match="planners: expected one per agent"):
        simulate_multi_agent(scenario, planners[:1], scenario.initial_states(0))
    with pytest.raises(ValueError, match="initial_states: expected shape"):
        simulate_multi_agent(scenario, planners, np.zeros((2, 2)))
    assert replace(scenario, max_time_s=1.0).max_steps == 5
