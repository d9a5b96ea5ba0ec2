"""Milliseconds per planning step of every registered planner on the single-agent problem, in one run.

What is measured
    The wall-clock time of ``planner.plan(problem)`` (``Plan.solve_time_s``), everything a step costs
    included: for MPPI sampling, rollouts, costs and the update; for the CasADi MPC setting the NLP's
    parameters, IPOPT and the cost breakdown; for the convex QP setting the cvxpy parameters, the
    OSQP solves and the nonlinear rollouts of the sequential convex programme.

The identical problems
    Every planner plans the same sequence of problems: the states and observer predictions of one
    reference closed loop of the single-agent experiment (``SingleAgentScenario`` defaults, the
    ``weighted`` KL, lambda = 10, MPPI seed 0; it reaches B in about 130 steps). Each planner is
    created fresh, plans the sequence in order and so warm-starts from its own previous plan, as in
    a closed loop. The first call is reported on its own ("cold": it includes building the NLP or
    compiling the QP); median and 90th percentile are over the remaining ("warm") calls. Rounds
    alternate the planners so that a slow spell of a shared machine falls on every planner alike.

How to run
    ``python benchmarks/planner_step.py [--json PATH] [--rounds N] [--lambda VALUE]``
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from machine import describe  # benchmarks/machine.py (the script's own folder is on sys.path)

from pa_compare.core.types import PlanningProblem, Prediction
from pa_compare.families.single_agent.closed_loop import simulate_single_agent
from pa_compare.families.single_agent.scenario import SingleAgentScenario
from pa_compare.planning.registry import available_planners, make_planner

TARGETS_MS = {"casadi_mpc": 8.0, "convex_qp": 5.0}  # issue 3's targets for a warm step


def reference_problems(scenario: SingleAgentScenario, predictability_weight: float) -> list[PlanningProblem]:
    """The planning problems of one MPPI closed loop (states and the observer's predictions)."""
    planner = make_planner("mppi", scenario.planner_spec(predictability_weight, 0), **scenario.planner_options["mppi"])
    log = simulate_single_agent(scenario, planner)
    goal = np.asarray(scenario.goals[scenario.true_goal_index], float)
    return [
        PlanningProblem(
            state=log.states[t],
            goal=goal,
            ego_prediction=Prediction(
                log.prediction_weights[t], log.prediction_means[t], log.prediction_covariances[t]
            ),
        )
        for t in range(log.num_steps)
    ]


def time_planner(name: str, scenario: SingleAgentScenario, predictability_weight: float, problems) -> dict[str, Any]:
    planner = make_planner(
        name, scenario.planner_spec(predictability_weight, 0), **scenario.planner_options.get(name, {})
    )
    plans = [planner.plan(problem) for problem in problems]
    return {
        "times_ms": [1e3 * plan.solve_time_s for plan in plans],
        "failures": sum(plan.status != "ok" for plan in plans),
    }


def summarise(name: str, rounds: list[dict[str, Any]]) -> dict[str, Any]:
    cold = [r["times_ms"][0] for r in rounds]
    warm = np.concatenate([r["times_ms"][1:] for r in rounds])
    median, p90 = float(np.median(warm)), float(np.percentile(warm, 90))
    target = TARGETS_MS.get(name)
    return {
        "planner": name,
        "cold_ms": float(np.median(cold)),
        "warm_median_ms": median,
        "warm_p90_ms": p90,
        "warm_max_ms": float(warm.max()),
        "warm_steps": int(warm.size),
        "failed_steps": int(sum(r["failures"] for r in rounds)),
        "target_ms": target,
        "meets_target": None if target is None else median <= target,
    }


def print_table(results: list[dict[str, Any]]) -> None:
    print("| planner | cold (ms) | warm median (ms) | warm p90 (ms) | warm max (ms) | failed steps | target (ms) |")
    print("|---|---|---|---|---|---|---|")
    for r in results:
        target = (
            "-" if r["target_ms"] is None else f"<= {r['target_ms']:g} ({'met' if r['meets_target'] else 'missed'})"
        )
        print(
            f"| {r['planner']} | {r['cold_ms']:.1f} | {r['warm_median_ms']:.2f} | {r['warm_p90_ms']:.2f} | "
            f"{r['warm_max_ms']:.1f} | {r['failed_steps']} | {target} |"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=Path, help="write the results as JSON to this path")
    parser.add_argument("--rounds", type=int, default=3, help="times each planner plans the whole sequence")
    parser.add_argument("--lambda", dest="predictability_weight", type=float, default=10.0)
    parser.add_argument("--steps", type=int, default=None, help="use only the first N problems (smoke tests)")
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error("--rounds: must be >= 1")
    if args.steps is not None and args.steps < 2:
        parser.error("--steps: must be >= 2 (the first call is cold; the warm figures need at least one more)")
    scenario = SingleAgentScenario()
    problems = reference_problems(scenario, args.predictability_weight)[: args.steps]
    names = sorted(available_planners())
    timings: dict[str, list[dict[str, Any]]] = {name: [] for name in names}
    for round_index in range(args.rounds):
        order = names if round_index % 2 == 0 else names[::-1]
        for name in order:
            timings[name].append(time_planner(name, scenario, args.predictability_weight, problems))
    results = [summarise(name, timings[name]) for name in names]
    machine = describe(("numpy", "numba", "casadi", "cvxpy", "osqp"))
    print(
        f"{machine['cpu']}, {machine['cores']} cores; {len(problems)} problems x {args.rounds} rounds, lambda = {args.predictability_weight:g}"
    )
    print_table(results)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        report = {
            "machine": machine,
            "problems": len(problems),
            "rounds": args.rounds,
            "predictability_weight": args.predictability_weight,
            "planners": results,
        }
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
