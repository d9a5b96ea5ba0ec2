"""Multi-agent timings: the game prediction, the MPPI control cycle of circle-N, a full Table 1.

What is measured
    0. ``game``: the game solvers side by side (``GameConfig.solver``: "ipopt" the reference,
       "fatrop", "newton"), on the same replayed closed-loop joint states: for 4 agents the states of the two
       ``swap-sym`` closed loops of item 1 (lambda = 0 and 2.5), for 8 agents those of a ``circle-8``
       closed loop at lambda = 2.5. Every solver runs its own warm-start chain over each episode's
       states (``--quick``: its first 6), interleaved state by state with the other solvers so machine
       load hits them alike; "warm" is every solve after the first of an episode. One entry per
       (agents, solver): ``warm_median_ms``, ``warm_p90_ms``, ``fallbacks`` (solves that did not converge), plus the
       solve count and the median iterations, and ``continued``: the warm solves that converged only
       past ``max_iterations`` (newton's continuation, ``game.continued_solver``; 0 for the others),
       with ``continued_median_ms``, their median time (NaN if none); the printed table adds the
       ratio to the reference.
    1. ``game_closed_loop``: wall-clock time of one warm-started game solve (4 agents of ``swap-sym``, 20 steps,
       the joint NLP of ``pa_compare.prediction.game``) from the states a closed loop produces: a
       seeded ``swap-sym`` episode at lambda = 0 and one at lambda = 2.5 are run and every step's solve
       time is taken from the log, except the first (cold) solve, reported on its own. Median and p90.
       "Warm" means every later step, including the rare steps whose solve failed (and fell back)
       and the cold re-solve that follows such a step: what a closed loop actually pays.
    2. ``control_cycle``: for ``circle-N``, N = 2, 4, 8, the wall-clock time per step that all N
       agents' MPPI planners take together (the sum of the N ``plan`` calls of one step, excluding the
       game solve, which is reported next to it), median and p90 over a short closed loop after
       the first step (whose warm-up iterations would dominate).
    3. ``table_1``: the wall time of the whole Table 1 reproduction, 3 tasks x 3 lambdas x R runs
       (R = 50 by default), through ``pa_compare.families.swapping.experiment.run_multi_agent_experiment``
       without recordings, and the resulting trend table.

``--quick`` (CI smoke test): 3 s ``swap-sym`` and 1 s ``circle-N`` episodes (15 and 5 steps), the first
6 states of each episode replayed through every game solver, R = 1: every solver at 4 and 8 agents,
every JSON field, in well under a minute (most of it the game solvers' construction and the 8-agent
solves, about 0.2-0.3 s each for IPOPT and fatrop).

How to run
    ``python benchmarks/multi_agent.py [--quick] [--runs R] [--skip-table] [--json PATH]``
    (``uptime`` before and after: on a shared machine the load changes every figure, not the ratios
    of the interleaved solver comparison)
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import describe, write_report  # noqa: E402

from pa_compare.experiment.sweep import Run  # noqa: E402
from pa_compare.families.swapping.closed_loop import simulate_multi_agent  # noqa: E402
from pa_compare.families.swapping.episode import make_agent_planners, run_multi_agent_episode  # noqa: E402
from pa_compare.families.swapping.experiment import run_multi_agent_experiment  # noqa: E402
from pa_compare.families.swapping.scenario import DEFAULT_LAMBDAS, TABLE_1_SCENARIOS, make_swap_scenario  # noqa: E402
from pa_compare.prediction.game import GAME_SOLVERS, GamePredictionModel  # noqa: E402

# --quick replays the first 6 states of every episode through each game solver (the 8-agent solves
# of IPOPT and fatrop, 0.2-0.3 s each, were most of the smoke test's time); the full run replays all.
QUICK_REPLAYED_STATES = 6


def _stats_ms(seconds) -> dict[str, float]:
    values = 1e3 * np.asarray(seconds, dtype=float)
    return {
        "median_ms": float(np.median(values)),
        "p90_ms": float(np.percentile(values, 90)),
        "max_ms": float(np.max(values)),
        "count": int(values.size),
    }


def bench_game(max_time_s: float, predictability_weight: float, episodes: list | None = None) -> dict:
    scenario = make_swap_scenario("swap-sym", max_time_s=max_time_s)
    _, log = run_multi_agent_episode(
        Run("swap-sym", "mppi", predictability_weight, seed=0, run_index=0), {"swap-sym": scenario}
    )
    if episodes is not None:
        episodes.append((scenario, log.game_states[:, :, 0]))
    return {
        "lambda": predictability_weight,
        "cold_ms": float(1e3 * log.game_solve_times_s[0]),
        "warm": _stats_ms(log.game_solve_times_s[1:]),
        "iterations_median": float(np.median(log.game_iterations[1:])),
        "fallbacks": int(sum(status != "ok" for status in log.game_statuses)),
    }


def bench_game_solvers(agents: int, episodes: list, max_states: int | None = None) -> list[dict]:
    """Replay each episode's joint states ``(T, N, 3)`` through every game solver, interleaved.

    ``max_states``: replay only the first ones of each episode (consecutive, so that every warm start
    is the one a closed loop gives); ``None``: all of them.
    """
    if max_states is not None and max_states < 2:
        raise ValueError(f"max_states: expected at least 2 (a cold and a warm solve), got {max_states}")
    times = {solver: [] for solver in GAME_SOLVERS}
    iterations = {solver: [] for solver in GAME_SOLVERS}
    fallbacks = dict.fromkeys(GAME_SOLVERS, 0)
    continued = {solver: [] for solver in GAME_SOLVERS}  # solve times of the solves converged past the cap
    for scenario, states in episodes:
        states = states[:max_states]
        models = {
            solver: GamePredictionModel(
                dataclasses.replace(scenario.game, solver=solver),
                scenario.goal_positions,
                scenario.horizon_steps,
                scenario.dt_s,
                scenario.bounds,
            )
            for solver in GAME_SOLVERS
        }
        for step, joint_state in enumerate(states):
            for solver, model in models.items():
                solution = model.solve(joint_state)
                fallbacks[solver] += solution.status != "ok"
                if step > 0:
                    times[solver].append(solution.solve_time_s)
                    iterations[solver].append(solution.iterations)
                    if solution.status == "ok" and solution.iterations > model.config.max_iterations:
                        continued[solver].append(solution.solve_time_s)
    rows = []
    for solver in GAME_SOLVERS:
        stats = _stats_ms(times[solver])
        rows.append(
            {
                "agents": agents,
                "solver": solver,
                "warm_median_ms": stats["median_ms"],
                "warm_p90_ms": stats["p90_ms"],
                "fallbacks": fallbacks[solver],
                "warm_solves": stats["count"],
                "iterations_median": float(np.median(iterations[solver])),
                "continued": len(continued[solver]),
                "continued_median_ms": float(1e3 * np.median(continued[solver])) if continued[solver] else float("nan"),
            }
        )
    return rows


def bench_control_cycle(agents: int, max_time_s: float, episodes: list | None = None) -> dict:
    scenario = make_swap_scenario(f"circle-{agents}", max_time_s=max_time_s)
    planners = make_agent_planners(scenario, "mppi", 2.5, run_seed=0)
    log = simulate_multi_agent(scenario, planners, scenario.initial_states(0))
    if episodes is not None:
        episodes.append((scenario, log.game_states[:, :, 0]))
    cycle = log.solve_times_s[1:].sum(axis=1)  # parked agents contribute 0
    return {
        "agents": agents,
        "steps": int(log.num_steps),
        "mppi_cycle": _stats_ms(cycle),
        "game": _stats_ms(log.game_solve_times_s[1:]),
    }


def bench_table_1(runs: int) -> dict:
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as folder:
        outcome = run_multi_agent_experiment(
            list(TABLE_1_SCENARIOS),
            DEFAULT_LAMBDAS,
            runs,
            seed=0,
            out_dir=Path(folder),
            record=False,
        )
    wall = time.perf_counter() - started
    table = {}
    for row in outcome.rows:
        key = f"{row['scenario']} lambda={row['lambda']:g}"
        table.setdefault(key, []).append(row)
    means = {
        key: {
            name: float(np.nanmean([float(r[name]) for r in rows]))
            for name in (
                "planning_effort",
                "planning_effort_aligned",
                "mean_abs_acc",
                "mean_abs_ang_vel",
                "collision",
                "success",
                "ccw_pass_fraction",
            )
        }
        for key, rows in table.items()
    }
    return {
        "runs_per_variant": runs,
        "episodes": len(outcome.rows),
        "wall_s": wall,
        "seconds_per_episode": wall / max(len(outcome.rows), 1),
        "means": means,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="few steps and one run per variant (CI)")
    parser.add_argument("--runs", type=int, default=None, help="Table 1 runs per (task, lambda); default 50, 1 quick")
    parser.add_argument("--skip-table", action="store_true", help="leave out the full Table 1 timing")
    parser.add_argument("--json", type=Path, default=None, help="write the report here")
    args = parser.parse_args(argv)
    runs = args.runs if args.runs is not None else (1 if args.quick else 50)
    replayed = QUICK_REPLAYED_STATES if args.quick else None
    report = {"machine": describe(("numpy", "numba", "casadi")), "quick": args.quick}
    # The game sees harder states when the agents ignore its prediction (lambda = 0): both are timed.
    four_agents: list = []
    report["game_closed_loop"] = [bench_game(3.0 if args.quick else 30.0, value, four_agents) for value in (0.0, 2.5)]
    for game in report["game_closed_loop"]:
        print(
            f"game solve, 4 agents x 20 steps, swap-sym lambda={game['lambda']:g}: cold {game['cold_ms']:.1f} ms, "
            f"warm median {game['warm']['median_ms']:.1f} ms, p90 {game['warm']['p90_ms']:.1f} ms, max "
            f"{game['warm']['max_ms']:.1f} ms ({game['warm']['count']} solves, median "
            f"{game['iterations_median']:.0f} iterations, {game['fallbacks']} fallbacks)"
        )
    eight_agents: list = []
    report["control_cycle"] = [
        bench_control_cycle(n, 1.0 if args.quick else 10.0, eight_agents if n == 8 else None) for n in (2, 4, 8)
    ]
    print("\n| agents | steps | MPPI cycle median (ms) | p90 (ms) | game median (ms) | game p90 (ms) |")
    print("|---:|---:|---:|---:|---:|---:|")
    for case in report["control_cycle"]:
        cycle, solve = case["mppi_cycle"], case["game"]
        print(
            f"| {case['agents']} | {case['steps']} | {cycle['median_ms']:.2f} | {cycle['p90_ms']:.2f} | "
            f"{solve['median_ms']:.1f} | {solve['p90_ms']:.1f} |"
        )
    report["game"] = bench_game_solvers(4, four_agents, replayed) + bench_game_solvers(8, eight_agents, replayed)
    print("\nGame solvers on the same replayed closed-loop states (4 agents: swap-sym lambda = 0 and 2.5; 8: circle-8)")
    print(
        "| agents | solver | warm median (ms) | warm p90 (ms) | median iterations | fallbacks "
        "| continued past the cap (median ms) | median vs ipopt |"
    )
    print("|---:|---|---:|---:|---:|---:|---:|---:|")
    reference = {row["agents"]: row for row in report["game"] if row["solver"] == "ipopt"}
    for row in report["game"]:
        speedup = reference[row["agents"]]["warm_median_ms"] / row["warm_median_ms"]
        print(
            f"| {row['agents']} | {row['solver']} | {row['warm_median_ms']:.1f} | {row['warm_p90_ms']:.1f} | "
            f"{row['iterations_median']:.0f} | {row['fallbacks']} of {row['warm_solves'] + len(four_agents if row['agents'] == 4 else eight_agents)} | "
            f"{row['continued']} ({row['continued_median_ms']:.1f}) | {speedup:.2f}x |"
        )
    if not args.skip_table:
        report["table_1"] = bench_table_1(runs)
        table = report["table_1"]
        print(
            f"\nTable 1, {table['episodes']} episodes ({runs} per task and lambda): {table['wall_s']:.1f} s "
            f"({table['seconds_per_episode']:.2f} s per episode)"
        )
        print("| variant | PE | PE aligned | Acc | Ang | collision | success | CCW |")
        print("|---|---:|---:|---:|---:|---:|---:|---:|")
        for key, means in table["means"].items():
            print(f"| {key} | " + " | ".join(f"{value:.3f}" for value in means.values()) + " |")
    if args.json is not None:
        write_report(args.json, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
