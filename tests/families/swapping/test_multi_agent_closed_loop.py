"""Seeded multi-agent closed loops: short ones for properties that must hold for any working coordination,
and (marked ``slow``, run by ``.ci/run`` in its own step) what lambda changes, as rates over seeds."""

import pickle
from dataclasses import replace
from functools import cache, partial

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


# --- What lambda changes (paper Table 1), pinned as rates over seeds ---------------------------------
#
# Measured with MPPI at the defaults (docs/design.md, "Table 1: what we get"), lambda 0 against 5, one
# episode per seed (the seed perturbs the starts and seeds the planners); "Nx" is lambda 0 over lambda 5:
#
# - swap-sym, seeds 0-9, episodes cut at 16 s (80 steps; at lambda = 5 every agent arrives at 15.6-15.8 s,
#   at lambda = 0 after 19-23 s): in every seed lambda = 5 has the lower PE (1.10-1.49x, mean 1.26x),
#   time-aligned PE (2.6-5.1x), Acc (1.29-1.83x, mean 1.47x) and Ang (2.1-4.5x); no collision, minimum
#   separations 1.24-1.31 m and every pair passing counter-clockwise at lambda = 5; at lambda = 0 one
#   collision (seed 0), separations 0.69-1.95 m, passing sides mixed in every seed. Cut at 12 s instead,
#   PE falls in only 8 of 9 seeds (at lambda = 5 the agents are then at cruise speed, where the
#   index-aligned PE is largest); over the full 40 s episode seed 3 has PE 1.49 at lambda 0 and 1.50 at
#   lambda 5: hence 16 s.
# - double-cross, seeds 0-7, episodes cut at 12 s (lambda = 5 arrives at 8.0-8.6 s): every seed lower in
#   all four, PE 1.47-1.75x (mean 1.64x), time-aligned PE 3.2-8.4x, Acc 1.28-1.59x (mean 1.37x), Ang
#   2.4-3.8x; separations 1.12-1.19 m at lambda = 5 against 0.86-0.98 m at lambda = 0, no collision.
#
# The pins use seeds 0-7 and 0-5, allow one seed against the trend and ask for well under the measured
# ratios, so that a numerical change that flips a seed or shrinks an effect somewhat does not break them.

TREND_TASKS = {"swap-sym": (16.0, tuple(range(8))), "double-cross": (12.0, tuple(range(6)))}


@cache
def trend_metrics(task: str) -> dict[tuple[float, int], dict[str, float]]:
    """``{(lambda, seed): metrics}`` of ``task`` at lambda 0 and 5 over its seeds (``TREND_TASKS``)."""
    max_time_s, seeds = TREND_TASKS[task]
    scenarios = {task: make_swap_scenario(task, max_time_s=max_time_s)}
    return {
        (lambda_value, seed): run_multi_agent_episode(Run(task, "mppi", lambda_value, seed, 0), scenarios)[0]
        for seed in seeds
        for lambda_value in (0.0, 5.0)
    }


def seeds_where(task: str, holds) -> int:
    """In how many of ``task``'s seeds ``holds(metrics at lambda 0, metrics at lambda 5)`` is true."""
    metrics = trend_metrics(task)
    return sum(bool(holds(metrics[0.0, seed], metrics[5.0, seed])) for seed in TREND_TASKS[task][1])


def mean_of(task: str, lambda_value: float, name: str) -> float:
    return float(np.mean([trend_metrics(task)[lambda_value, seed][name] for seed in TREND_TASKS[task][1]]))


@pytest.mark.slow
@pytest.mark.parametrize("task", TREND_TASKS)
def test_planning_effort_falls_with_lambda_in_all_but_one_seed(task):
    count = len(TREND_TASKS[task][1])
    assert seeds_where(task, lambda zero, five: five["planning_effort"] < zero["planning_effort"]) >= count - 1
    assert mean_of(task, 0.0, "planning_effort") > 1.1 * mean_of(task, 5.0, "planning_effort")
    # The time-aligned PE (how much the plans change) falls at least twofold.
    aligned = "planning_effort_aligned"
    assert seeds_where(task, lambda zero, five: five[aligned] < zero[aligned] / 2) >= count - 1


@pytest.mark.slow
@pytest.mark.parametrize("task", TREND_TASKS)
def test_acceleration_and_angular_velocity_fall_with_lambda_in_all_but_one_seed(task):
    count = len(TREND_TASKS[task][1])
    assert seeds_where(task, lambda zero, five: five["mean_abs_acc"] < zero["mean_abs_acc"]) >= count - 1
    assert mean_of(task, 0.0, "mean_abs_acc") > 1.15 * mean_of(task, 5.0, "mean_abs_acc")
    assert seeds_where(task, lambda zero, five: five["mean_abs_ang_vel"] < zero["mean_abs_ang_vel"] / 1.5) >= count - 1


@pytest.mark.slow
@pytest.mark.parametrize("task", TREND_TASKS)
def test_at_lambda_5_no_seed_collides_and_the_agents_keep_further_apart(task):
    metrics, seeds = trend_metrics(task), TREND_TASKS[task][1]
    for seed in seeds:
        assert metrics[5.0, seed]["collision"] == 0.0, seed
        assert metrics[5.0, seed]["min_separation_m"] > 1.0, seed  # bodies touch at 0.8 m
    assert mean_of(task, 5.0, "min_separation_m") > mean_of(task, 0.0, "min_separation_m")


@pytest.mark.slow
def test_in_swap_sym_lambda_5_settles_on_one_passing_side():
    metrics, seeds = trend_metrics("swap-sym"), TREND_TASKS["swap-sym"][1]
    assert all(metrics[5.0, seed]["ccw_pass_fraction"] == 1.0 for seed in seeds)
    assert seeds_where("swap-sym", lambda zero, five: zero["ccw_pass_fraction"] < 1.0) >= len(seeds) - 1
