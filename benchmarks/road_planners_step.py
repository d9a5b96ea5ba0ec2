"""Milliseconds per road planning step of every road planner (mppi, casadi_mpc, convex_qp), on t-junction states.

What is measured
    The wall-clock time of one ``plan`` call of each registered road planner at the scenario's own
    settings (``RoadScenario.planner_options``; for mppi the authors' 400 samples x 20 steps of 0.1 s,
    one iteration per warm step; for casadi_mpc and convex_qp their defaults, docs/design.md,
    "Gradient and convex planners on roads"), with every term of the road cost on, against 1 or 2
    other vehicles, at lambda 0 and 5. A step is everything the closed loop pays for (tables,
    optimisation, the plan's rollout and numpy cost breakdown, the warm-start shift).

    Every planner's warm median is reported next to MPPI's *of the same run* (``mppi_warm_median_ms``,
    ``ratio_to_mppi``): on the shared 2-core machines only such ratios are comparable between runs.
    Issue 12's target: each gradient / convex planner within ``TARGET_RATIO`` (3x) of MPPI's road step.

The replayed problems
    As ``benchmarks/road_mppi_step.py``: real closed-loop states of one seeded ``t-junction`` (the ego
    has 1 other vehicle) and one ``t-junction-3`` (2 others) episode driven by mppi (seed 0, lambda 5);
    the ego is ``minor``, turning left through the junction. At every recorded step the shared
    predictor predicts all vehicles from the logged joint state and the ego's ``RoadPlanningProblem`` is
    built as the closed loop builds it (``others_for``). Per (case, round) a fresh planner of each kind
    plans the whole sequence in order, warm-starting from its own previous plan; the three are
    interleaved step by step (at each problem every planner plans once, in an order that alternates
    from step to step), so that a slow spell of the shared machine falls on all of them alike. The
    first call (cold: the NLP is built then, the QP set up) is reported apart (``cold_ms``); the warm
    median, 90th percentile and maximum are over the remaining calls of all rounds. Rounds alternate
    the order of the cases; the garbage collector is off while timing. ``failures`` counts plans whose status is not ``ok``.

    ``--casadi-ad`` adds ``casadi_mpc[ad]``, casadi_mpc with CasADi's AD of the collision term
    (``analytic_collision_derivatives=False``, the only derivatives before) in the same interleaved
    loop; its rows also hold ``casadi_mpc_warm_median_ms`` and ``ratio_to_casadi_mpc`` (AD over closed form).

How to run
    ``python benchmarks/road_planners_step.py [--json PATH] [--rounds N] [--quick] [--casadi-ad]``

    ``--quick`` (CI smoke test): 1 s episodes (10 replayed problems per sequence, 9 warm steps) and one round.
"""

from __future__ import annotations

import argparse
import gc
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import describe, load_average, write_report  # noqa: E402

from pa_compare.costs.road import RoadPlanningProblem  # noqa: E402
from pa_compare.families.road.closed_loop import make_road_predictor, others_for, simulate_road  # noqa: E402
from pa_compare.families.road.episode import make_vehicle_planners  # noqa: E402
from pa_compare.families.road.scenario import RoadScenario, make_road_scenario  # noqa: E402
from pa_compare.planning.interface import RoadPlannerSpec  # noqa: E402
from pa_compare.planning.registry import make_planner  # noqa: E402

PLANNERS = ("mppi", "casadi_mpc", "convex_qp")
# ``--casadi-ad``: casadi_mpc with CasADi's AD of the collision term instead of its closed-form
# derivatives (the default before), timed in the same interleaved loop.
AD_VARIANT = "casadi_mpc[ad]"
VARIANTS = {AD_VARIANT: ("casadi_mpc", {"analytic_collision_derivatives": False})}
EPISODE_LAMBDA = 5.0
EPISODE_SEED = 0
LAMBDAS = (0.0, 5.0)
OTHERS = (1, 2)
EGO = "minor"
TARGET_RATIO = 3.0  # issue 12: each road planner's warm step within 3x of MPPI's
# ``--quick``: the smoke test exercises every planner, case and field, not the timing, so a 1 s episode
# (10 problems) suffices; it was 2 s until issue 14 (the suite's CPU time).
QUICK_MAX_TIME_S = 1.0


def scenario_with(others: int, max_time_s: float) -> RoadScenario:
    return make_road_scenario("t-junction" if others == 1 else "t-junction-3", max_time_s=max_time_s)


def replayed_problems(scenario: RoadScenario) -> list[RoadPlanningProblem]:
    """The ego's planning problems along one seeded mppi closed loop of ``scenario``."""
    planners = make_vehicle_planners(scenario, "mppi", EPISODE_LAMBDA, EPISODE_SEED)
    log = simulate_road(scenario, planners, scenario.initial_states(EPISODE_SEED))
    ego = scenario.vehicle_names.index(EGO)
    predictor = make_road_predictor(scenario)
    problems = []
    for joint in log.states[:-1]:
        predictions = predictor.predict(joint)
        problems.append(
            RoadPlanningProblem(
                joint[ego],
                scenario.references[ego],
                predictions.predictions[ego],
                others_for(ego, predictions, scenario),
                scenario.footprint,
            )
        )
    return problems


def make_ego_planner(name: str, scenario: RoadScenario, predictability_weight: float):
    name, extra = VARIANTS.get(name, (name, {}))
    spec = RoadPlannerSpec(
        cost=replace(scenario.cost, predictability_weight=predictability_weight),
        vehicle=scenario.vehicle,
        horizon_steps=scenario.horizon_steps,
        dt_s=scenario.dt_s,
        seed=scenario.planner_seed(EPISODE_SEED, scenario.vehicle_names.index(EGO)),
    )
    return make_planner(name, spec, **{**scenario.planner_options.get(name, {}), **extra})


def plan_sequences(scenario: RoadScenario, predictability_weight: float, problems, round_index: int, names):
    """Seconds per ``plan`` call of a fresh planner of every kind in ``names`` over the problems in order
    (the first is cold), interleaved step by step (the planners' order alternating), and each one's failures."""
    planners = {name: make_ego_planner(name, scenario, predictability_weight) for name in names}
    durations: dict[str, list[float]] = {name: [] for name in names}
    failures = dict.fromkeys(names, 0)
    for step, problem in enumerate(problems):
        for name in names if (round_index + step) % 2 == 0 else names[::-1]:
            started = time.perf_counter()
            plan = planners[name].plan(problem)
            durations[name].append(time.perf_counter() - started)
            failures[name] += plan.status != "ok"
    return durations, failures


def run(rounds: int, max_time_s: float, names: tuple[str, ...] = PLANNERS) -> dict[str, Any]:
    replays = {others: (scenario_with(others, max_time_s),) for others in OTHERS}
    replays = {others: (scenario, replayed_problems(scenario)) for others, (scenario,) in replays.items()}
    cases = [(others, value) for others in OTHERS for value in LAMBDAS]
    durations: dict[tuple, list[list[float]]] = {(p, *c): [] for p in names for c in cases}
    failures: dict[tuple, int] = dict.fromkeys(durations, 0)
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        for round_index in range(rounds):
            for case in cases if round_index % 2 == 0 else cases[::-1]:
                scenario, problems = replays[case[0]]
                sequences, failed = plan_sequences(scenario, case[1], problems, round_index, names)
                for name in names:
                    durations[(name, *case)].append(sequences[name])
                    failures[(name, *case)] += failed[name]
    finally:
        if gc_was_enabled:
            gc.enable()
    results = []
    for others, value in cases:
        warm = {
            name: 1e3 * np.concatenate([sequence[1:] for sequence in durations[(name, others, value)]])
            for name in names
        }
        mppi_median = float(np.median(warm["mppi"]))
        for name in names:
            median = float(np.median(warm[name]))
            ratio = median / mppi_median
            variant = {}
            if name == AD_VARIANT:  # both sides of the closed form's gain, same run
                casadi_median = float(np.median(warm["casadi_mpc"]))
                variant = {"casadi_mpc_warm_median_ms": casadi_median, "ratio_to_casadi_mpc": median / casadi_median}
            results.append(
                {
                    "planner": name,
                    "others": others,
                    "lambda": value,
                    "cold_ms": float(1e3 * np.median([sequence[0] for sequence in durations[(name, others, value)]])),
                    "warm_median_ms": median,
                    "warm_p90_ms": float(np.percentile(warm[name], 90)),
                    "warm_max_ms": float(np.max(warm[name])),
                    "warm_steps": int(warm[name].size),
                    "failures": int(failures[(name, others, value)]),
                    "mppi_warm_median_ms": mppi_median,
                    "ratio_to_mppi": ratio,
                    "target_ratio": TARGET_RATIO,
                    "meets_target": ratio <= TARGET_RATIO,
                    **variant,
                }
            )
    return {"cases": results, "replayed_steps": {others + 1: len(replays[others][1]) for others in OTHERS}}


def print_table(report: dict[str, Any]) -> None:
    print(
        "\n| planner | other vehicles | lambda | cold (ms) | warm median (ms) | warm p90 (ms) | warm max (ms) |"
        " mppi warm median (ms) | ratio to mppi | target | failures |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|")
    for case in report["cases"]:
        verdict = "met" if case["meets_target"] else "missed"
        print(
            f"| {case['planner']} | {case['others']} | {case['lambda']:g} | {case['cold_ms']:.1f} | "
            f"{case['warm_median_ms']:.2f} | {case['warm_p90_ms']:.2f} | {case['warm_max_ms']:.2f} | "
            f"{case['mppi_warm_median_ms']:.2f} | {case['ratio_to_mppi']:.2f}x | <= {case['target_ratio']:g}x: {verdict} | "
            f"{case['failures']} |"
        )
    variants = [case for case in report["cases"] if "ratio_to_casadi_mpc" in case]
    if variants:
        print(f"\n| other vehicles | lambda | {AD_VARIANT} warm median (ms) | casadi_mpc warm median (ms) | ratio |")
        print("|---:|---:|---:|---:|---:|")
        for case in variants:
            print(
                f"| {case['others']} | {case['lambda']:g} | {case['warm_median_ms']:.2f} | "
                f"{case['casadi_mpc_warm_median_ms']:.2f} | {case['ratio_to_casadi_mpc']:.2f}x |"
            )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--json", type=Path, default=None, help="also write the results as JSON here")
    parser.add_argument("--rounds", type=int, default=3, help="times each planner plans each sequence (default 3)")
    parser.add_argument(
        "--quick", action="store_true", help=f"{QUICK_MAX_TIME_S:g} s episodes and one round (CI smoke test)"
    )
    parser.add_argument(
        "--casadi-ad",
        action="store_true",
        help=f"also time {AD_VARIANT}: casadi_mpc with AD collision derivatives (analytic_collision_derivatives=False)",
    )
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error("--rounds: must be >= 1")
    rounds = 1 if args.quick else args.rounds
    names = PLANNERS + ((AD_VARIANT,) if args.casadi_ad else ())
    max_time_s = QUICK_MAX_TIME_S if args.quick else scenario_with(1, 15.0).max_time_s
    machine = {**describe(("numpy", "numba", "casadi", "osqp")), "load_average_start": load_average()}
    print(
        f"{machine['cpu']}, {machine['cores']} cores; python {machine['python']}, casadi {machine['casadi']}, "
        f"osqp {machine['osqp']}; load average {machine['load_average_start']}"
    )
    report: dict[str, Any] = {
        "machine": machine,
        "settings": {
            "planners": list(names),
            "horizon": 20,
            "dt_s": 0.1,
            "episodes": {
                "scenarios": ["t-junction", "t-junction-3"],
                "seed": EPISODE_SEED,
                "lambda": EPISODE_LAMBDA,
                "max_time_s": max_time_s,
                "ego": EGO,
                "driven_by": "mppi",
            },
            "rounds": rounds,
            "quick": args.quick,
            "target_ratio": TARGET_RATIO,
        },
    }
    report.update(run(rounds, max_time_s, names))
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
