"""Milliseconds per road MPPI planning step (one vehicle) and per road prediction, on t-junction states.

What is measured
    1. ``cases``: the wall-clock time of one ``RoadMPPIPlanner.plan`` call at the authors' settings
       (400 samples, 20 steps of 0.1 s, temperature 1.7, noise diag(4, 0.1), one iteration per warm
       step) with every term of the road cost on: the Frenet projection onto the reference path
       (windowed, compiled), the lane-boundary hinge, the footprint collision term against 1 or 2
       other vehicles (3 circles each, Gaussian overlap), and the predictability KL at lambda 0 (off)
       or 5. A step is everything the closed loop pays for: the collision and KL tables, sampling,
       rollout and cost of every sample, the importance update, the plan's numpy cost breakdown,
       the 16 logged rollouts and the warm-start shift. The kernel's share is timed on its own
       (``kernel_median_ms``: one ``road_rollout_costs`` call on the same problems).
    2. ``unicycle_800x20_ms``: the unicycle MPPI step of ``benchmarks/mppi_step.py`` at 800 samples x
       20 steps (its problem and planner, ``make_problem`` / ``make_ours``, on as many threads as the
       road planner), timed in the same process and the same rounds, so that every case's
       ``unicycle_ratio`` (``warm_median_ms / unicycle_800x20_ms``) compares two medians of one run: on
       the shared machines only such ratios are comparable between runs. ``unicycle_ratio_cpu`` is the
       same ratio of the calls' thread CPU times (``warm_median_cpu_ms``, ``unicycle_800x20_cpu_ms``),
       which leave out the time other jobs hold the core (wall-clock medians at a load of 10 on 2
       cores are mostly waiting). Issue 16's target: the road
       step with 2 others at lambda 5 within ``UNICYCLE_RATIO_TARGET`` (1.5x) of it.
    3. ``predictor``: the wall-clock time of one ``RuleBasedRoadPredictor.predict`` call (every
       vehicle's two modes, the car following and the merge into one Gaussian each).
    4. ``--noise numpy,philox``: items 1 and 2 for each ``MPPIConfig.noise`` given, the same noise on
       the road and the unicycle side of each ratio. The noises' planners plan the same problem one
       after the other, step by step (and the unicycle steps alternate the same way), so a slow spell
       of the machine falls on both. ``by_noise`` holds every noise's cases and ratio, and
       ``noise_comparison`` the target case's both sides per noise; the top-level ``cases``,
       ``unicycle_800x20_ms`` and ``unicycle`` are the first noise's (the default: ``numpy`` alone,
       the layout of before the option).

The replayed problems
    Real closed-loop states: one seeded ``t-junction`` episode (seed 0, lambda 5, the scenario's own
    settings) with its two vehicles (the ego has 1 other vehicle), and one of ``t-junction-3``, which
    adds an oncoming westbound car on the main road (the ego has 2 others). The ego is the
    ``minor`` vehicle, whose path turns left through the junction, so the projection works along a
    bend. At every recorded step the shared predictor predicts all vehicles from the logged joint
    state and the ego's ``RoadPlanningProblem`` is built exactly as the closed loop builds it
    (``pa_compare.families.road.closed_loop.others_for``). A fresh planner per (case, round) plans the whole
    sequence in order and so warm-starts from its own previous plan. The first call runs the
    warm-up iterations and is reported apart (``cold_ms``); median, 90th percentile and maximum
    are over the remaining (warm, one-iteration) calls of all rounds. Rounds alternate the cases so
    that a slow spell of the shared machine falls on every case alike; the garbage collector is off
    while timing. The planner runs its kernel on one thread (its default), as in the sweeps.

    The load average is recorded before and after (``benchmarks/machine.py``): on the shared 2-core
    machines another job's load shows in the tails first.

How to run
    ``python benchmarks/road_mppi_step.py [--json PATH] [--rounds N] [--quick] [--noise numpy,philox]``

    ``--quick`` (CI smoke test): 3 s episodes and one round, in a few seconds.
"""

from __future__ import annotations

import argparse
import gc
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import describe, load_average, write_report  # noqa: E402

from pa_compare.costs.road import RoadPlanningProblem  # noqa: E402
from pa_compare.families.road.closed_loop import make_road_predictor, others_for, simulate_road  # noqa: E402
from pa_compare.families.road.episode import make_vehicle_planners  # noqa: E402
from pa_compare.families.road.scenario import RoadScenario, make_road_scenario, t_junction  # noqa: E402
from pa_compare.planning.interface import RoadPlannerSpec  # noqa: E402
from pa_compare.planning.registry import make_planner  # noqa: E402
from planners.mppi.planner import kernel_threads  # noqa: E402
from planners.mppi.road_kernel import road_rollout_costs  # noqa: E402

EPISODE_LAMBDA = 5.0
EPISODE_SEED = 0
LAMBDAS = (0.0, 5.0)
EGO = "minor"
TARGET_MS = 3.0  # issue 6: one vehicle's MPPI step on the 2-core machine
UNICYCLE_SHAPE = (800, 20)  # samples, steps of the unicycle step timed alongside
UNICYCLE_RATIO_TARGET = 1.5  # issue 16: road step (2 others, lambda 5) <= 1.5 x the unicycle 800 x 20 step
UNICYCLE_RATIO_CASE = (2, 5.0)
UNICYCLE_WARMUP_CALLS = 5
NOISES = ("numpy", "philox")  # MPPIConfig.noise


def scenario_with(others: int, max_time_s: float) -> RoadScenario:
    """``t-junction`` (the ego has 1 other vehicle) or ``t-junction-3`` (2 others: an oncoming car too)."""
    return make_road_scenario("t-junction" if others == 1 else "t-junction-3", max_time_s=max_time_s)


def replayed_problems(scenario: RoadScenario) -> tuple[list[RoadPlanningProblem], list[np.ndarray]]:
    """The ego's planning problems and the joint states of one seeded closed loop of ``scenario``."""
    planners = make_vehicle_planners(scenario, "mppi", EPISODE_LAMBDA, EPISODE_SEED)
    log = simulate_road(scenario, planners, scenario.initial_states(EPISODE_SEED))
    ego = scenario.vehicle_names.index(EGO)
    predictor = make_road_predictor(scenario)
    problems, joints = [], []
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
        joints.append(joint)
    return problems, joints


def make_ego_planner(scenario: RoadScenario, predictability_weight: float, noise: str = "numpy"):
    """The ego's road MPPI planner with the scenario's options and ``MPPIConfig.noise = noise``."""
    cost = replace(scenario.cost, predictability_weight=predictability_weight)
    spec = RoadPlannerSpec(
        cost=cost,
        vehicle=scenario.vehicle,
        horizon_steps=scenario.horizon_steps,
        dt_s=scenario.dt_s,
        seed=scenario.planner_seed(EPISODE_SEED, 1),
    )
    return make_planner("mppi", spec, **{**scenario.planner_options.get("mppi", {}), "noise": noise})


def timed(call: Callable[[], Any]) -> float:
    started = time.perf_counter()
    call()
    return time.perf_counter() - started


def timed_both(call: Callable[[], Any]) -> tuple[float, float]:
    """``(wall, thread CPU)`` seconds of one call. The thread's CPU time leaves out the time the shared
    machine's other jobs hold the core (the kernels run on this thread: one numba thread)."""
    wall, cpu = time.perf_counter(), time.thread_time()
    call()
    return time.perf_counter() - wall, time.thread_time() - cpu


def plan_sequences(
    scenario: RoadScenario, predictability_weight: float, problems, noises: tuple[str, ...]
) -> dict[str, list[tuple[float, float]]]:
    """Per noise, ``(wall, thread CPU)`` seconds per ``plan`` call of a fresh planner over the problems
    in order (the first is cold); the noises' planners plan each problem one after the other, the
    order alternating from problem to problem."""
    planners = {noise: make_ego_planner(scenario, predictability_weight, noise) for noise in noises}
    durations: dict[str, list[tuple[float, float]]] = {noise: [] for noise in noises}
    for index, problem in enumerate(problems):
        for noise in noises if index % 2 == 0 else noises[::-1]:
            planner = planners[noise]
            durations[noise].append(timed_both(lambda: planner.plan(problem)))
    return durations


def kernel_sequence(
    scenario: RoadScenario, predictability_weight: float, problems, noise: str = "numpy"
) -> list[float]:
    """Seconds per kernel call (rollouts and costs of the 400 samples alone) on the same problems."""
    planner = make_ego_planner(scenario, predictability_weight, noise)
    planner.plan(problems[0])  # samples from a warm nominal, as in the closed loop
    durations = []
    with kernel_threads(planner.config.num_threads):  # as many threads as inside plan
        for problem in problems[1:]:
            inputs = planner._kernel_inputs(problem)
            durations.append(
                timed(lambda: road_rollout_costs(inputs, planner._controls, planner._costs, planner._states))
            )
    return durations


def unicycle_step(threads: int | None, noise: str = "numpy") -> Callable[[], Any]:
    """One warm 800 x 20 unicycle MPPI step of ``benchmarks/mppi_step.py`` (its problem and planner).

    ``mppi_step`` imports torch for its comparison, which this benchmark does not need: the import is
    blocked while it loads (its ``ImportError`` path), so a missing or broken torch does not matter.
    """
    blocked = "torch" not in sys.modules
    if blocked:
        sys.modules["torch"] = None  # type: ignore[assignment]  # makes ``import torch`` raise ImportError
    try:
        import mppi_step
    finally:
        if blocked:
            del sys.modules["torch"]
    samples, horizon = UNICYCLE_SHAPE
    problem = mppi_step.make_problem(horizon)
    planner = mppi_step.make_ours(samples, horizon, threads, noise)
    for _ in range(UNICYCLE_WARMUP_CALLS):
        planner.plan(problem)
    return lambda: planner.plan(problem)


def stats_ms(seconds) -> dict[str, float]:
    values = 1e3 * np.asarray(seconds, dtype=float)
    return {
        "median_ms": float(np.median(values)),
        "p90_ms": float(np.percentile(values, 90)),
        "max_ms": float(np.max(values)),
        "count": int(values.size),
    }


def run(rounds: int, max_time_s: float, noises: tuple[str, ...] = ("numpy",)) -> dict[str, Any]:
    replays = {}
    for others in (1, 2):
        scenario = scenario_with(others, max_time_s)
        problems, joints = replayed_problems(scenario)
        replays[others] = (scenario, problems, joints)
    cases = [(others, value) for others in (1, 2) for value in LAMBDAS]
    plans: dict[tuple[str, int, float], list[list[tuple[float, float]]]] = {
        (noise, *case): [] for noise in noises for case in cases
    }
    kernels: dict[tuple[str, int, float], list[float]] = {key: [] for key in plans}
    predictions: dict[int, list[float]] = {others: [] for others in (1, 2)}
    threads = make_ego_planner(replays[2][0], 0.0).config.num_threads
    unicycles = {noise: unicycle_step(threads, noise) for noise in noises}
    unicycle_calls = max(len(problems) - 1 for _, problems, _ in replays.values())
    unicycle_durations: dict[str, list[tuple[float, float]]] = {noise: [] for noise in noises}
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        for round_index in range(rounds):
            order = cases if round_index % 2 == 0 else cases[::-1]
            for position, (others, value) in enumerate(order):
                if position == len(order) // 2:  # the unicycle step amid the road cases of the round
                    for call in range(unicycle_calls):
                        for noise in noises if call % 2 == 0 else noises[::-1]:
                            unicycle_durations[noise].append(timed_both(unicycles[noise]))
                scenario, problems, _ = replays[others]
                for noise, durations in plan_sequences(scenario, value, problems, noises).items():
                    plans[(noise, others, value)].append(durations)
                for noise in noises:
                    kernels[(noise, others, value)].extend(kernel_sequence(scenario, value, problems, noise))
            for others in (1, 2):
                scenario, _, joints = replays[others]
                predictor = make_road_predictor(scenario)
                predictions[others].extend(timed(lambda: predictor.predict(joint)) for joint in joints)
    finally:
        if gc_was_enabled:
            gc.enable()
    by_noise = {noise: noise_results(noise, cases, plans, kernels, unicycle_durations[noise]) for noise in noises}
    predictor_results = [{"vehicles": others + 1, **stats_ms(predictions[others])} for others in (1, 2)]
    steps = {others + 1: len(replays[others][1]) for others in (1, 2)}
    comparison = {
        "target_case": {"others": UNICYCLE_RATIO_CASE[0], "lambda": UNICYCLE_RATIO_CASE[1]},
        **{
            noise: {
                key: by_noise[noise]["unicycle"][key]
                for key in (
                    "road_warm_median_ms",
                    "unicycle_800x20_ms",
                    "ratio",
                    "road_warm_median_cpu_ms",
                    "unicycle_800x20_cpu_ms",
                    "ratio_cpu",
                )
            }
            for noise in noises
        },
    }
    first = by_noise[noises[0]]
    return {
        "cases": first["cases"],
        "unicycle_800x20_ms": first["unicycle_800x20_ms"],
        "unicycle": first["unicycle"],
        "by_noise": by_noise,
        "noise_comparison": comparison,
        "predictor": predictor_results,
        "replayed_steps": steps,
    }


def noise_results(
    noise: str,
    cases: list[tuple[int, float]],
    plans: dict[tuple[str, int, float], list[list[tuple[float, float]]]],
    kernels: dict[tuple[str, int, float], list[float]],
    unicycle_durations: list[tuple[float, float]],
) -> dict[str, Any]:
    """One noise's case rows and its ratio to the unicycle step of the same noise (both sides)."""
    unicycle_ms = stats_ms([wall for wall, _ in unicycle_durations])["median_ms"]
    unicycle_cpu_ms = stats_ms([cpu for _, cpu in unicycle_durations])["median_ms"]
    results = []
    for others, value in cases:
        sequences = plans[(noise, others, value)]
        cold = [sequence[0][0] for sequence in sequences]
        warm_calls = np.concatenate([sequence[1:] for sequence in sequences])  # (calls, 2)
        warm = stats_ms(warm_calls[:, 0])
        warm_cpu_ms = stats_ms(warm_calls[:, 1])["median_ms"]
        results.append(
            {
                "noise": noise,
                "others": others,
                "lambda": value,
                "cold_ms": float(1e3 * np.median(cold)),
                "warm_median_ms": warm["median_ms"],
                "warm_p90_ms": warm["p90_ms"],
                "warm_max_ms": warm["max_ms"],
                "warm_steps": warm["count"],
                "kernel_median_ms": stats_ms(kernels[(noise, others, value)])["median_ms"],
                "target_ms": TARGET_MS,
                "meets_target": warm["median_ms"] <= TARGET_MS,
                "unicycle_800x20_ms": unicycle_ms,
                "unicycle_ratio": warm["median_ms"] / unicycle_ms,
                "warm_median_cpu_ms": warm_cpu_ms,
                "unicycle_800x20_cpu_ms": unicycle_cpu_ms,
                "unicycle_ratio_cpu": warm_cpu_ms / unicycle_cpu_ms,
            }
        )
    ratio_case = next(case for case in results if (case["others"], case["lambda"]) == UNICYCLE_RATIO_CASE)
    unicycle_report = {
        "noise": noise,
        "samples": UNICYCLE_SHAPE[0],
        "horizon": UNICYCLE_SHAPE[1],
        "unicycle_800x20_ms": unicycle_ms,
        "calls": len(unicycle_durations),
        "target_case": {"others": UNICYCLE_RATIO_CASE[0], "lambda": UNICYCLE_RATIO_CASE[1]},
        "road_warm_median_ms": ratio_case["warm_median_ms"],
        "ratio": ratio_case["unicycle_ratio"],
        "road_warm_median_cpu_ms": ratio_case["warm_median_cpu_ms"],
        "unicycle_800x20_cpu_ms": unicycle_cpu_ms,
        "ratio_cpu": ratio_case["unicycle_ratio_cpu"],
        "ratio_target": UNICYCLE_RATIO_TARGET,
        "meets_ratio_target": ratio_case["unicycle_ratio"] <= UNICYCLE_RATIO_TARGET,
    }
    return {"cases": results, "unicycle_800x20_ms": unicycle_ms, "unicycle": unicycle_report}


def print_tables(report: dict[str, Any]) -> None:
    print(
        "\n| noise | other vehicles | lambda | cold (ms) | warm median (ms) | warm p90 (ms) | warm max (ms) |"
        " kernel median (ms) | warm steps | target | unicycle 800x20 (ms) | road / unicycle | road / unicycle (CPU) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|")
    for noise_report in report["by_noise"].values():
        for case in noise_report["cases"]:
            verdict = "met" if case["meets_target"] else "missed"
            print(
                f"| {case['noise']} | {case['others']} | {case['lambda']:g} | {case['cold_ms']:.1f} | "
                f"{case['warm_median_ms']:.2f} | {case['warm_p90_ms']:.2f} | {case['warm_max_ms']:.2f} | "
                f"{case['kernel_median_ms']:.2f} | {case['warm_steps']} | <= {case['target_ms']:g} ms: {verdict} | "
                f"{case['unicycle_800x20_ms']:.2f} | {case['unicycle_ratio']:.2f}x | {case['unicycle_ratio_cpu']:.2f}x |"
            )
    for noise, noise_report in report["by_noise"].items():
        unicycle = noise_report["unicycle"]
        verdict = "met" if unicycle["meets_ratio_target"] else "missed"
        print(
            f"\nnoise {noise}: road step ({unicycle['target_case']['others']} others, lambda "
            f"{unicycle['target_case']['lambda']:g}) {unicycle['road_warm_median_ms']:.2f} ms / unicycle 800 x 20 "
            f"step {unicycle['unicycle_800x20_ms']:.2f} ms = {unicycle['ratio']:.2f}x (target <= "
            f"{unicycle['ratio_target']:g}x: {verdict}); thread CPU time {unicycle['road_warm_median_cpu_ms']:.2f} / "
            f"{unicycle['unicycle_800x20_cpu_ms']:.2f} ms = {unicycle['ratio_cpu']:.2f}x"
        )
    print("\n| vehicles | predict median (ms) | p90 (ms) | max (ms) | calls |")
    print("|---:|---:|---:|---:|---:|")
    for entry in report["predictor"]:
        print(
            f"| {entry['vehicles']} | {entry['median_ms']:.2f} | {entry['p90_ms']:.2f} | {entry['max_ms']:.2f} | "
            f"{entry['count']} |"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--json", type=Path, default=None, help="also write the results as JSON here")
    parser.add_argument("--rounds", type=int, default=5, help="times each case plans the whole sequence (default 5)")
    parser.add_argument("--quick", action="store_true", help="3 s episodes and one round (CI smoke test)")
    parser.add_argument(
        "--noise",
        default="numpy",
        help="comma-separated MPPIConfig.noise values timed in the same rounds (numpy, philox; default numpy)",
    )
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error("--rounds: must be >= 1")
    noises = tuple(name.strip() for name in args.noise.split(","))
    unknown = [name for name in noises if name not in NOISES]
    if unknown or len(set(noises)) != len(noises):
        parser.error(f"--noise: expected distinct values of {', '.join(NOISES)}, got {args.noise!r}")
    rounds = 1 if args.quick else args.rounds
    max_time_s = 3.0 if args.quick else t_junction().max_time_s
    threads = make_ego_planner(t_junction(), 0.0).config.num_threads
    machine = {**describe(("numpy", "numba")), "planner_numba_threads": threads, "load_average_start": load_average()}
    print(
        f"{machine['cpu']}, {machine['cores']} cores; python {machine['python']}, numpy {machine['numpy']}, "
        f"numba {machine['numba']}; load average {machine['load_average_start']}"
    )
    report: dict[str, Any] = {
        "machine": machine,
        "settings": {
            "samples": 400,
            "horizon": 20,
            "dt_s": 0.1,
            "iterations_per_warm_step": 1,
            "episodes": {
                "scenarios": ["t-junction", "t-junction-3"],
                "seed": EPISODE_SEED,
                "lambda": EPISODE_LAMBDA,
                "max_time_s": max_time_s,
                "ego": EGO,
            },
            "rounds": rounds,
            "quick": args.quick,
            "noises": list(noises),
        },
    }
    report.update(run(rounds, max_time_s, noises))
    machine["load_average_end"] = load_average()
    machine["numba_threading_layer"] = numba.threading_layer()
    print(
        f"replayed steps per sequence: {report['replayed_steps']}; {rounds} round(s); "
        f"load average at the end {machine['load_average_end']}"
    )
    print_tables(report)
    if args.json is not None:
        write_report(args.json, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
