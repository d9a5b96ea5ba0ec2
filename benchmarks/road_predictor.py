"""Milliseconds per road prediction step (every vehicle of a step): learned vs rule-based (vs constant velocity).

What is measured
    The wall-clock time of one ``predict(joint_state)`` call of each model on the same replayed states: a
    seeded ``t-junction`` closed-loop episode (2 vehicles, seed 0, lambda 1), a ``t-junction-3`` one (3
    vehicles) and, for more vehicles, the latter's states with the vehicles duplicated on their own lanes
    40 m behind (6 vehicles). The learned model is the shipped one
    (``pa_compare/prediction/weights/road_mlp.npz``), run in numpy with its one-second history, every
    vehicle of the step in one batch; the rule-based model is the scenario's. Rounds alternate the models so
    that a slow spell of the shared machine falls on each alike; the garbage collector is off while timing.
    The table gives median, 90th percentile and maximum wall time, the median CPU time of the process (less
    sensitive to other processes on a loaded machine, though not immune: shared caches and cores), and both
    sides of the ratio (learned / rule-based medians). The issue's target: the learned model within 2 ms
    per step.

How to run
    ``python benchmarks/road_predictor.py [--json PATH] [--rounds N]``
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from machine import describe, load_average

from pa_compare.costs.road import ReferencePath
from pa_compare.families.road.closed_loop import simulate_road
from pa_compare.families.road.episode import make_vehicle_planners
from pa_compare.families.road.scenario import make_road_scenario
from pa_compare.prediction.learned import LearnedRoadPredictor
from pa_compare.prediction.road import ConstantVelocityRoadPredictor, RuleBasedRoadPredictor

TARGET_MS = 2.0


#: (scenario, duplicated 40 m behind): 2, 3 and 6 vehicles.
CASES = (("t-junction", False), ("t-junction-3", False), ("t-junction-3", True))


def replayed_states(duplicate: bool, name: str = "t-junction-3"):
    scenario = make_road_scenario(name)
    states = simulate_road(scenario, make_vehicle_planners(scenario, "mppi", 1.0, 0), scenario.initial_states(0)).states
    references = list(scenario.references)
    priorities = [vehicle.has_priority for vehicle in scenario.vehicles]
    if duplicate:  # the same vehicles 40 m further back on their lanes
        behind = []
        for k, reference in enumerate(references):
            s, d = reference.path.project(states[:, k, :2])
            position, heading = reference.path.pose_at(np.maximum(s - 40.0, 0.0))
            copy = states[:, k].copy()
            copy[:, :2] = position
            copy[:, 2] = heading
            behind.append(copy)
        states = np.concatenate((states, np.stack(behind, axis=1)), axis=1)
        references = references + references
        priorities = priorities + priorities
    return scenario, states, references, priorities


def models(scenario, references: list[ReferencePath], priorities):
    count, horizon, dt = len(references), scenario.horizon_steps, scenario.dt_s
    return {
        "learned": LearnedRoadPredictor([r.path for r in references], horizon, dt),
        "rule_based": RuleBasedRoadPredictor(
            references, priorities, scenario.vehicle.length_m, horizon, dt, scenario.predictor
        ),
        "constant_velocity": ConstantVelocityRoadPredictor(count, horizon, dt, scenario.predictor),
    }


def time_case(states, predictors, rounds: int) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    """Per model the wall and the process CPU milliseconds of every ``predict`` call."""
    times = {name: [] for name in predictors}
    cpu = {name: [] for name in predictors}
    gc.disable()
    try:
        for _ in range(rounds):
            for name, predictor in predictors.items():
                predictor.reset()
                for state in states:
                    started, started_cpu = time.perf_counter(), time.process_time()
                    predictor.predict(state)
                    times[name].append(1e3 * (time.perf_counter() - started))
                    cpu[name].append(1e3 * (time.process_time() - started_cpu))
    finally:
        gc.enable()
    return times, cpu


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    load_before = load_average()
    cases = []
    for name, duplicate in CASES:
        scenario, states, references, priorities = replayed_states(duplicate, name)
        times, cpu = time_case(states, models(scenario, references, priorities), args.rounds)
        summary = {
            model: {
                "median_ms": float(np.median(t)),
                "p90_ms": float(np.percentile(t, 90)),
                "max_ms": float(np.max(t)),
                "cpu_median_ms": float(np.median(cpu[model])),
                "calls": len(t),
            }
            for model, t in times.items()
        }
        cases.append(
            {
                "vehicles": states.shape[1],
                "models": summary,
                "learned_median_ms": summary["learned"]["median_ms"],
                "rule_based_median_ms": summary["rule_based"]["median_ms"],
                "learned_over_rule_based": summary["learned"]["median_ms"] / summary["rule_based"]["median_ms"],
                "learned_within_target": summary["learned"]["median_ms"] <= TARGET_MS,
            }
        )
    print(f"{'vehicles':>8} {'model':<18} {'median ms':>10} {'p90 ms':>8} {'max ms':>8} {'cpu median ms':>14}")
    for case in cases:
        for name, row in case["models"].items():
            print(
                f"{case['vehicles']:>8} {name:<18} {row['median_ms']:10.3f} {row['p90_ms']:8.3f} {row['max_ms']:8.3f}"
                f" {row['cpu_median_ms']:14.3f}"
            )
        print(
            f"{case['vehicles']:>8} learned / rule-based = {case['learned_median_ms']:.3f} / "
            f"{case['rule_based_median_ms']:.3f} ms = {case['learned_over_rule_based']:.2f}x "
            f"(target learned <= {TARGET_MS} ms: {'met' if case['learned_within_target'] else 'MISSED'})"
        )
    result = {
        "benchmark": "road_predictor",
        "target_ms": TARGET_MS,
        "cases": cases,
        "machine": describe(("numpy",)),
        "load_average": {"before": load_before, "after": load_average()},
    }
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
