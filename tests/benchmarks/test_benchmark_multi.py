"""The multi-agent benchmark runs end to end and writes the JSON its docs promise (a smoke test, no timing).

It runs in this process (``main``), so that the closed loops it times and the game models it replays
through can be wrapped: every figure of the report is then checked against the logs and the solves
it came from (the right episodes, the right side of each statistic, every solver on the same states
in the same warm-start chain), not only for its shape.
"""

import json
import re

import numpy as np
import pytest

from pa_compare.prediction.game import GAME_SOLVERS, GamePredictionModel
from planners.mppi.planner import MPPIPlanner

# --quick: 3 s swap-sym episodes (15 game solves each) and 1 s circle-N ones (5 steps) at dt 0.2 s,
# the first 6 states of each episode replayed through every game solver.
SWAP_SOLVES, CIRCLE_STEPS, REPLAYED = 15, 5, 6


def stats_ms(seconds):
    """The script's statistics of solve times, computed here from the raw seconds."""
    values = 1e3 * np.asarray(seconds, dtype=float)
    return {"median_ms": np.median(values), "p90_ms": np.percentile(values, 90), "max_ms": values.max()}


def assert_stats(reported, seconds):
    assert reported["count"] == len(seconds)
    for name, value in stats_ms(seconds).items():
        assert reported[name] == pytest.approx(value, rel=1e-12), name


def test_multi_agent_benchmark_quick_writes_its_json(tmp_path, bench, monkeypatch, capsys):
    multi_agent = bench("multi_agent")
    episodes, loops, models, calls = [], [], [], []

    def run_multi_agent_episode(run, scenarios):
        row, log = real_episode(run, scenarios)
        episodes.append((run, scenarios[run.scenario], log))
        return row, log

    def simulate_multi_agent(scenario, planners, initial_states, *args, **kwargs):
        log = real_simulate(scenario, planners, initial_states, *args, **kwargs)
        loops.append((scenario, list(planners), log))
        return log

    class RecordingModel(GamePredictionModel):
        """A replayed game model that keeps every state it solved from and every solution, in call order."""

        def __init__(self, config, *args, **kwargs):
            super().__init__(config, *args, **kwargs)
            self.solves = []
            models.append(self)

        def solve(self, joint_state):
            solution = super().solve(joint_state)
            self.solves.append((np.array(joint_state), solution))
            calls.append(self)
            return solution

    real_episode, real_simulate = multi_agent.run_multi_agent_episode, multi_agent.simulate_multi_agent
    monkeypatch.setattr(multi_agent, "run_multi_agent_episode", run_multi_agent_episode)
    monkeypatch.setattr(multi_agent, "simulate_multi_agent", simulate_multi_agent)
    monkeypatch.setattr(multi_agent, "GamePredictionModel", RecordingModel)
    out = tmp_path / "bench.json"
    assert multi_agent.main(["--quick", "--skip-table", "--json", str(out)]) == 0
    stdout = capsys.readouterr().out
    report = json.loads(out.read_text())
    assert report["quick"] is True and "table_1" not in report and report["machine"]["cores"] >= 1

    # 1. The game of the two swap-sym closed loops, from their logs: the first solve cold, the rest warm.
    assert [(run.scenario, run.predictability_weight) for run, _, _ in episodes] == [
        ("swap-sym", 0.0),
        ("swap-sym", 2.5),
    ]
    assert [game["lambda"] for game in report["game_closed_loop"]] == [0.0, 2.5]
    for game, (_, scenario, log) in zip(report["game_closed_loop"], episodes):
        assert scenario.max_time_s == 3.0 and log.game_solve_times_s.shape == (SWAP_SOLVES,)
        assert game["cold_ms"] == pytest.approx(1e3 * log.game_solve_times_s[0], rel=1e-12)
        assert_stats(game["warm"], log.game_solve_times_s[1:])
        assert game["iterations_median"] == np.median(log.game_iterations[1:])
        assert game["fallbacks"] == sum(status != "ok" for status in log.game_statuses)

    # 2. The control cycle of circle-2, -4, -8: N MPPI planners at lambda 2.5, the sum of their plan
    # times per step (not the game's, reported next to it), every step after the first.
    assert [(scenario.name, scenario.max_time_s) for scenario, _, _ in loops] == [
        (f"circle-{n}", 1.0) for n in (2, 4, 8)
    ]
    assert [(case["agents"], case["steps"]) for case in report["control_cycle"]] == [
        (n, CIRCLE_STEPS) for n in (2, 4, 8)
    ]
    for case, (_, planners, log) in zip(report["control_cycle"], loops):
        assert len(planners) == case["agents"] and all(isinstance(p, MPPIPlanner) for p in planners)
        assert log.solve_times_s.shape == log.predictability_lambdas.shape == (CIRCLE_STEPS, case["agents"])
        np.testing.assert_array_equal(log.predictability_lambdas, 2.5)  # nobody arrives (parks) in 1 s
        assert_stats(case["mppi_cycle"], log.solve_times_s[1:].sum(axis=1))
        assert_stats(case["game"], log.game_solve_times_s[1:])

    # 0. Every game solver at 4 and 8 agents, each episode's first states replayed through a model of
    # its own (its warm-start chain: one cold solve, then warm), interleaved state by state.
    assert GAME_SOLVERS == ("ipopt", "fatrop", "newton")
    assert [(row["agents"], row["solver"]) for row in report["game"]] == [
        (agents, solver) for agents in (4, 8) for solver in GAME_SOLVERS
    ]
    replayed = [log for _, _, log in episodes] + [loops[-1][2]]  # the swap-sym loops, then circle-8
    assert len(models) == len(GAME_SOLVERS) * len(replayed)
    for index, log in enumerate(replayed):
        group = models[index * len(GAME_SOLVERS) : (index + 1) * len(GAME_SOLVERS)]
        states = log.states[: min(REPLAYED, log.num_steps)]
        assert [model.config.solver for model in group] == list(GAME_SOLVERS)
        for model in group:
            np.testing.assert_array_equal(model.goals, log.goals)
            np.testing.assert_array_equal(np.stack([state for state, _ in model.solves]), states)
        assert [model for model in calls if model in group] == group * len(states)
    for row in report["game"]:
        group = [m for m in models if m.config.solver == row["solver"] and m.num_agents == row["agents"]]
        warm = [solution for model in group for _, solution in model.solves[1:]]
        everything = [solution for model in group for _, solution in model.solves]
        assert row["warm_solves"] == len(warm) == {4: 2 * (REPLAYED - 1), 8: CIRCLE_STEPS - 1}[row["agents"]]
        times = stats_ms([solution.solve_time_s for solution in warm])
        assert row["warm_median_ms"] == pytest.approx(times["median_ms"], rel=1e-12)
        assert row["warm_p90_ms"] == pytest.approx(times["p90_ms"], rel=1e-12)
        assert row["iterations_median"] == np.median([solution.iterations for solution in warm])
        assert row["fallbacks"] == sum(solution.status != "ok" for solution in everything)
        # The printed table: the ratio is the reference's median over this solver's, both from the report.
        reference = next(r for r in report["game"] if (r["agents"], r["solver"]) == (row["agents"], "ipopt"))
        line = re.search(rf"^\| {row['agents']} \| {row['solver']} \|.*\| (\S+)x \|$", stdout, re.MULTILINE)
        assert line is not None, stdout
        assert line.group(1) == f"{reference['warm_median_ms'] / row['warm_median_ms']:.2f}"


def test_the_replay_refuses_fewer_than_two_states_per_episode(bench):
    multi_agent = bench("multi_agent")
    with pytest.raises(ValueError, match="max_states: expected at least 2"):
        multi_agent.bench_game_solvers(4, [], max_states=1)
