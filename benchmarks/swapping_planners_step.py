"""Milliseconds per swapping planning step of every planner that solves ``unicycle_game``, in one run.

What is measured
    The wall-clock time of one ``plan`` call of each registered planner of the multi-agent swapping
    problem kind (``ProblemKind.UNICYCLE_GAME``: mppi, casadi_mpc, convex_qp) at the scenario's own
    settings (``SwapScenario.planner_options``; for mppi 800 samples x 20 steps of 0.1 s, one iteration
    per warm step; casadi_mpc and convex_qp their defaults), at lambda 0 and 5. A step is everything the
    closed loop pays for: for MPPI sampling, rollouts, costs and the update; for the CasADi MPC setting
    the NLP's parameters and IPOPT; for the convex QP the sequential convex programme's OSQP solves
    and nonlinear rollouts; and every planner's cost breakdown and warm-start shift. The game (the
    prediction) is not timed: every planner receives the same problems.

    Every planner's warm median is reported next to MPPI's *of the same run* (``mppi_warm_median_ms``,
    ``ratio_to_mppi``, both sides of the ratio): on the shared 2-core machines only such ratios are
    comparable between runs.

The replayed problems
    One seeded ``swap-sym`` closed loop driven by mppi (seed 0, lambda 5). A thin recorder wraps agent
    0's planner and keeps every ``PlanningProblem`` the closed loop hands it: its state, its goal, the
    game's prediction of it (``ego_prediction``, the KL's target) and the other agent's predicted
    positions as obstacles, exactly as ``simulate_multi_agent`` builds them. Per (lambda, round) a
    fresh planner of each kind plans the whole sequence in order, warm-starting from its own previous
    plan; the planners are interleaved step by step (at each problem every planner plans once, in an
    order that alternates from step to step) so that a slow spell of the shared machine falls on all
    of them alike. The first call (cold: the NLP is built, the QP set up) is reported apart
    (``cold_ms``); the warm median, 90th percentile and maximum are over the remaining calls of all
    rounds. Rounds alternate the order of the lambdas; the garbage collector is off while timing.
    ``failures`` counts plans whose status is not ``ok``.

How to run
    ``python benchmarks/swapping_planners_step.py [--json PATH] [--rounds N] [--quick]``

    ``--quick`` (CI smoke test): the first 10 replayed problems (of a closed loop stopped after 10 steps) and one round.
"""

from __future__ import annotations

import argparse
import gc
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import describe, load_average, write_report  # noqa: E402

from pa_compare.core.types import PlanningProblem  # noqa: E402
from pa_compare.families.swapping.closed_loop import simulate_multi_agent  # noqa: E402
from pa_compare.families.swapping.episode import make_agent_planners, planner_spec  # noqa: E402
from pa_compare.families.swapping.scenario import SwapScenario, make_swap_scenario  # noqa: E402
from pa_compare.planning.interface import ProblemKind  # noqa: E402
from pa_compare.planning.registry import make_planner, planners_for  # noqa: E402

SCENARIO = "swap-sym"
EPISODE_LAMBDA = 5.0
EPISODE_SEED = 0
LAMBDAS = (0.0, 5.0)
EGO = 0
QUICK_STEPS = 10


def swapping_planners() -> tuple[str, ...]:
    """mppi first (the reference of every ratio), then every other planner of the swapping kind."""
    names = planners_for(ProblemKind.UNICYCLE_GAME)
    return ("mppi", *(name for name in names if name != "mppi"))


class _Recorder:
    """Wraps a planner and keeps every problem it is asked to plan (the closed loop's own problems)."""

    def __init__(self, planner) -> None:
        self._planner = planner
        self.problems: list[PlanningProblem] = []

    def __getattr__(self, name: str):
        return getattr(self._planner, name)

    def reset(self) -> None:
        self._planner.reset()

    def plan(self, problem: PlanningProblem):
        self.problems.append(problem)
        return self._planner.plan(problem)


def replayed_problems(scenario: SwapScenario) -> list[PlanningProblem]:
    """Agent ``EGO``'s planning problems along one seeded mppi closed loop of ``scenario``."""
    planners = make_agent_planners(scenario, "mppi", EPISODE_LAMBDA, EPISODE_SEED)
    recorder = _Recorder(planners[EGO])
    planners[EGO] = recorder
    simulate_multi_agent(scenario, planners, scenario.initial_states(EPISODE_SEED))
    return recorder.problems


def make_ego_planner(name: str, scenario: SwapScenario, predictability_weight: float):
    spec = planner_spec(scenario, predictability_weight, scenario.planner_seed(EPISODE_SEED, EGO))
    return make_planner(name, spec, **scenario.planner_options.get(name, {}))


def plan_sequences(planners_: tuple[str, ...], scenario, predictability_weight: float, problems, round_index: int):
    """Seconds per ``plan`` call of a fresh planner of every kind over the problems in order (the first
    is cold), interleaved step by step (the planners' order alternating), and each planner's failures."""
    planners = {name: make_ego_planner(name, scenario, predictability_weight) for name in planners_}
    durations: dict[str, list[float]] = {name: [] for name in planners_}
    failures = dict.fromkeys(planners_, 0)
    for step, problem in enumerate(problems):
        for name in planners_ if (round_index + step) % 2 == 0 else planners_[::-1]:
            started = time.perf_counter()
            plan = planners[name].plan(problem)
            durations[name].append(time.perf_counter() - started)
            failures[name] += plan.status != "ok"
    return durations, failures


def run(rounds: int, quick: bool) -> dict[str, Any]:
    planners_ = swapping_planners()
    scenario = make_swap_scenario(SCENARIO)
    if quick:
        # The closed loop stopped after QUICK_STEPS steps: its first problems are those of the whole
        # episode (nothing before a step depends on ``max_time_s``), without simulating (and solving
        # the game for) the rest of the episode, which --quick never replays.
        scenario = make_swap_scenario(SCENARIO, max_time_s=QUICK_STEPS * scenario.dt_s)
    problems = replayed_problems(scenario)
    if quick:
        problems = problems[:QUICK_STEPS]
    durations: dict[tuple, list[list[float]]] = {(p, v): [] for p in planners_ for v in LAMBDAS}
    failures: dict[tuple, int] = dict.fromkeys(durations, 0)
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        for round_index in range(rounds):
            for value in LAMBDAS if round_index % 2 == 0 else LAMBDAS[::-1]:
                sequences, failed = plan_sequences(planners_, scenario, value, problems, round_index)
                for name in planners_:
                    durations[(name, value)].append(sequences[name])
                    failures[(name, value)] += failed[name]
    finally:
        if gc_was_enabled:
            gc.enable()
    results = []
    for value in LAMBDAS:
        warm = {
            name: 1e3 * np.concatenate([sequence[1:] for sequence in durations[(name, value)]]) for name in planners_
        }
        mppi_median = float(np.median(warm["mppi"]))
        for name in planners_:
            median = float(np.median(warm[name]))
            results.append(
                {
                    "planner": name,
                    "lambda": value,
                    "cold_ms": float(1e3 * np.median([sequence[0] for sequence in durations[(name, value)]])),
                    "warm_median_ms": median,
                    "warm_p90_ms": float(np.percentile(warm[name], 90)),
                    "warm_max_ms": float(np.max(warm[name])),
                    "warm_steps": int(warm[name].size),
                    "failures": int(failures[(name, value)]),
                    "mppi_warm_median_ms": mppi_median,
                    "ratio_to_mppi": median / mppi_median,
                }
            )
    return {"planners": list(planners_), "cases": results, "replayed_steps": len(problems)}


def print_table(report: dict[str, Any]) -> None:
    print(
        "\n| planner | lambda | cold (ms) | warm median (ms) | warm p90 (ms) | warm max (ms) |"
        " mppi warm median (ms) | ratio to mppi | failures |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for case in report["cases"]:
        print(
            f"| {case['planner']} | {case['lambda']:g} | {case['cold_ms']:.1f} | {case['warm_median_ms']:.2f} | "
            f"{case['warm_p90_ms']:.2f} | {case['warm_max_ms']:.2f} | {case['mppi_warm_median_ms']:.2f} | "
            f"{case['ratio_to_mppi']:.2f}x | {case['failures']} |"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--json", type=Path, default=None, help="also write the results as JSON here")
    parser.add_argument("--rounds", type=int, default=3, help="times each planner plans the sequence (default 3)")
    parser.add_argument("--quick", action="store_true", help=f"first {QUICK_STEPS} problems, one round (CI smoke test)")
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error("--rounds: must be >= 1")
    rounds = 1 if args.quick else args.rounds
    machine = {**describe(("numpy", "numba", "casadi", "osqp")), "load_average_start": load_average()}
    print(
        f"{machine['cpu']}, {machine['cores']} cores; python {machine['python']}, casadi {machine['casadi']}, "
        f"osqp {machine['osqp']}; load average {machine['load_average_start']}"
    )
    scenario = make_swap_scenario(SCENARIO)
    report: dict[str, Any] = {
        "machine": machine,
        "settings": {
            "horizon": scenario.horizon_steps,
            "dt_s": scenario.dt_s,
            "lambdas": list(LAMBDAS),
            "episode": {
                "scenario": SCENARIO,
                "seed": EPISODE_SEED,
                "lambda": EPISODE_LAMBDA,
                "ego_agent": EGO,
                "driven_by": "mppi",
            },
            "rounds": rounds,
            "quick": args.quick,
        },
    }
    report.update(run(rounds, args.quick))
    report["settings"]["planners"] = report.pop("planners")
    machine["load_average_end"] = load_average()
    print(
        f"replayed steps per sequence: {report['replayed_steps']}; {rounds} round(s); load average at the end "
        f"{machine['load_average_end']}"
    )
    print_table(report)
    if args.json is not None:
        write_report(args.json, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
