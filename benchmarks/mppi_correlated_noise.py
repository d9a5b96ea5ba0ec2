"""Road speed traces with time-correlated (AR(1)) MPPI noise: |acc| and |jerk| per rho and lambda.

What is measured
    Closed-loop ``t-junction`` episodes with the road MPPI planner (both vehicles planned, the
    scenario's own settings) for every ``(lambda, rho, seed)``, ``rho`` the planner option
    ``MPPIConfig.noise_correlation`` set as a ``--config`` TOML's ``[planner_options.mppi]`` would
    (``apply_overrides``). Per run, means over both vehicles and all steps of the executed motion:

    - ``mean_abs_acc``: mean |dv/dt| of the executed speed (m/s^2; ``road.metrics.accelerations``,
      the ``mean_abs_acc`` column of ``results.csv``);
    - ``mean_abs_jerk``: mean |d acc / dt| of the same (m/s^3), ``diff(acc) / dt``;
    - ``mean_abs_yaw_rate`` (rad/s), ``time_to_goal_s`` (NaN for a run that did not arrive),
      ``min_gap_m``, ``deadlock``, ``collision``: the road metrics of the run.

    Per ``(lambda, rho)``: the mean and standard deviation (``ddof = 1``; NaN-ignoring, so the time to
    the goal is over the runs that arrived) over runs, the same |acc| and |jerk| over the runs that
    did not deadlock ("moving"), the deadlock and collision counts; and, per seed against ``rho = 0``
    (same seeds, same start states), the paired change of |acc|, |jerk| and time to goal (mean and
    standard error, ``n`` the seeds both have; the time to goal over the seeds where both arrived).

    The defaults reproduce the road table of docs/benchmarks.md, "Time-correlated MPPI noise":
    lambda 0 and 5, rho 0 and 0.8 on seeds 0-19 and rho 0.5 on seeds 0-9 (``DEFAULT_SEEDS``),
    100 episodes, about 6-10 minutes on the shared 2-core machine. Every figure is a function of
    the seeds (nothing here is a timing); the load average is recorded anyway.

How to run
    ``python benchmarks/mppi_correlated_noise.py [--json PATH] [--quick] [--lambdas 0,5]
    [--rhos 0,0.5,0.8] [--seeds N]``

    ``--seeds N`` runs seeds 0..N-1 for every rho. ``--quick`` (CI smoke test): lambda 5, rho 0
    and 0.8, seeds 0-1, 3 s episodes, in some 10-20 s.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import describe, load_average, write_report  # noqa: E402

from pa_compare.experiment.config import apply_overrides  # noqa: E402
from pa_compare.experiment.sweep import Run  # noqa: E402
from pa_compare.families.road.episode import run_road_episode  # noqa: E402
from pa_compare.families.road.metrics import accelerations  # noqa: E402
from pa_compare.families.road.scenario import RoadScenario, make_road_scenario  # noqa: E402

SCENARIO = "t-junction"
PLANNER = "mppi"
LAMBDAS = (0.0, 5.0)
RHOS = (0.0, 0.5, 0.8)
#: seeds per rho of the documented study (rho 0.5 was run on half of them)
DEFAULT_SEEDS = {0.0: 20, 0.5: 10, 0.8: 20}
QUICK = {"lambdas": (5.0,), "rhos": (0.0, 0.8), "seeds": 2, "max_time_s": 3.0}
RUN_METRICS = ("mean_abs_acc", "mean_abs_jerk", "mean_abs_yaw_rate", "time_to_goal_s", "min_gap_m")
PAIRED_METRICS = ("mean_abs_acc", "mean_abs_jerk", "time_to_goal_s")


def scenario_with(correlation: float, max_time_s: float | None) -> RoadScenario:
    """``t-junction`` with ``noise_correlation = correlation`` in the MPPI planner options (the
    ``--config`` route) and, if given, a shorter episode."""
    extra = {} if max_time_s is None else {"max_time_s": max_time_s}
    scenario = make_road_scenario(SCENARIO, **extra)
    return apply_overrides(scenario, {"planner_options": {PLANNER: {"noise_correlation": correlation}}})


def run_row(scenario: RoadScenario, predictability_weight: float, correlation: float, seed: int) -> dict[str, Any]:
    """One episode's row: the executed |acc| and |jerk| and the road metrics (module docstring)."""
    started = time.perf_counter()
    run = Run(SCENARIO, PLANNER, predictability_weight, seed, seed)
    metrics, log = run_road_episode(run, {SCENARIO: scenario})
    acc = accelerations(log)  # (T, N) m/s^2 of the executed speed
    jerk = np.diff(acc, axis=0) / log.dt_s  # (T - 1, N) m/s^3
    return {
        "lambda": predictability_weight,
        "rho": correlation,
        "seed": seed,
        "steps": int(log.num_steps),
        "mean_abs_acc": float(np.mean(np.abs(acc))),
        "mean_abs_jerk": float(np.mean(np.abs(jerk))),
        "mean_abs_yaw_rate": float(metrics["mean_abs_yaw_rate"]),
        "time_to_goal_s": float(metrics["time_to_goal_s"]),
        "min_gap_m": float(metrics["min_gap_m"]),
        "deadlock": bool(metrics["deadlock"]),
        "collision": bool(metrics["collision"]),
        "wall_s": time.perf_counter() - started,
    }


def mean_std(values) -> list[float]:
    """``[mean, std (ddof 1)]`` of the finite values; NaN where there are too few."""
    finite = np.asarray(values, dtype=float)
    finite = finite[np.isfinite(finite)]
    mean = float(np.mean(finite)) if finite.size else math.nan
    std = float(np.std(finite, ddof=1)) if finite.size > 1 else math.nan
    return [mean, std]


def summarise(rows: list[dict[str, Any]], lambdas, rhos) -> list[dict[str, Any]]:
    """One entry per ``(lambda, rho)``: counts, ``[mean, std]`` of every run metric, and |acc|,
    |jerk| over the moving (not deadlocked) runs."""
    summary = []
    for value in lambdas:
        for correlation in rhos:
            chosen = [row for row in rows if row["lambda"] == value and row["rho"] == correlation]
            moving = [row for row in chosen if not row["deadlock"]]
            entry: dict[str, Any] = {
                "lambda": value,
                "rho": correlation,
                "runs": len(chosen),
                "seeds": [row["seed"] for row in chosen],
                "deadlocks": sum(row["deadlock"] for row in chosen),
                "collisions": sum(row["collision"] for row in chosen),
                "arrived": sum(math.isfinite(row["time_to_goal_s"]) for row in chosen),
            }
            for name in RUN_METRICS:
                entry[name] = mean_std([row[name] for row in chosen])
            entry["moving_runs"] = len(moving)
            for name in ("mean_abs_acc", "mean_abs_jerk"):
                entry[f"moving_{name}"] = mean_std([row[name] for row in moving])
            summary.append(entry)
    return summary


def paired_changes(rows: list[dict[str, Any]], lambdas, rhos) -> list[dict[str, Any]]:
    """Per ``(lambda, rho > 0)``, the change against ``rho = 0`` on the same seeds: ``[mean,
    standard error]`` of the per-seed differences and their count, per ``PAIRED_METRICS``."""
    changes = []
    for value in lambdas:
        base = {row["seed"]: row for row in rows if row["lambda"] == value and row["rho"] == 0.0}
        for correlation in rhos:
            if correlation == 0.0 or not base:
                continue
            entry: dict[str, Any] = {"lambda": value, "rho": correlation}
            for name in PAIRED_METRICS:
                differences = np.array(
                    [
                        row[name] - base[row["seed"]][name]
                        for row in rows
                        if row["lambda"] == value and row["rho"] == correlation and row["seed"] in base
                    ],
                    dtype=float,
                )
                differences = differences[np.isfinite(differences)]
                count = int(differences.size)
                mean = float(np.mean(differences)) if count else math.nan
                error = float(np.std(differences, ddof=1) / math.sqrt(count)) if count > 1 else math.nan
                entry[name] = {"change": mean, "standard_error": error, "seeds": count}
            changes.append(entry)
    return changes


def cell(pair: list[float], digits: int) -> str:
    mean, std = pair
    return f"{mean:.{digits}f} +- {std:.{digits}f}"


def print_tables(report: dict[str, Any]) -> None:
    print(
        "\n| lambda | rho | runs | deadlocks | mean abs acc (m/s^2) | moving runs | mean abs jerk (m/s^3) | moving runs |"
        " mean abs yaw rate (rad/s) | T goal (s) | min gap (m) | collisions |"
    )
    print("|---:|---:|---:|---:|---|---|---|---|---|---|---|---:|")
    for entry in report["summary"]:
        print(
            f"| {entry['lambda']:g} | {entry['rho']:g} | {entry['runs']} | {entry['deadlocks']} / {entry['runs']} | "
            f"{cell(entry['mean_abs_acc'], 3)} | {cell(entry['moving_mean_abs_acc'], 3)} | "
            f"{cell(entry['mean_abs_jerk'], 2)} | {cell(entry['moving_mean_abs_jerk'], 2)} | "
            f"{cell(entry['mean_abs_yaw_rate'], 3)} | {cell(entry['time_to_goal_s'], 2)} ({entry['arrived']} runs) | "
            f"{cell(entry['min_gap_m'], 2)} | {entry['collisions']} |"
        )
    if report["paired"]:
        print("\n| lambda | rho | change of abs acc (m/s^2) | change of abs jerk (m/s^3) | change of T goal (s) |")
        print("|---:|---:|---|---|---|")
        for entry in report["paired"]:
            cells = [
                f"{entry[name]['change']:+.3f} +- {entry[name]['standard_error']:.3f} (n={entry[name]['seeds']})"
                for name in PAIRED_METRICS
            ]
            print(f"| {entry['lambda']:g} | {entry['rho']:g} | " + " | ".join(cells) + " |")


def floats(text: str, name: str) -> tuple[float, ...]:
    try:
        return tuple(float(part) for part in text.split(","))
    except ValueError:
        raise SystemExit(f"{name}: expected comma-separated numbers, got {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--json", type=Path, default=None, help="also write the rows and the summary as JSON here")
    parser.add_argument("--quick", action="store_true", help="lambda 5, rho 0 and 0.8, 2 seeds, 3 s (CI smoke test)")
    parser.add_argument("--lambdas", default=None, help="comma-separated predictability weights (default 0,5)")
    parser.add_argument("--rhos", default=None, help="comma-separated noise_correlation values (default 0,0.5,0.8)")
    parser.add_argument("--seeds", type=int, default=None, help="seeds 0..N-1 for every rho (default: 20, rho 0.5: 10)")
    args = parser.parse_args(argv)
    lambdas = QUICK["lambdas"] if args.quick else LAMBDAS
    rhos = QUICK["rhos"] if args.quick else RHOS
    lambdas = floats(args.lambdas, "--lambdas") if args.lambdas is not None else lambdas
    rhos = floats(args.rhos, "--rhos") if args.rhos is not None else rhos
    if args.seeds is not None and args.seeds < 1:
        parser.error("--seeds: must be >= 1")
    if args.quick and args.seeds is None:
        args.seeds = QUICK["seeds"]
    seeds = {rho: args.seeds if args.seeds is not None else DEFAULT_SEEDS.get(rho, 20) for rho in rhos}
    max_time_s = QUICK["max_time_s"] if args.quick else None
    # Bad values (rho outside [0, 1), a negative lambda) are refused here, naming the field, before any run.
    scenarios = {rho: scenario_with(rho, max_time_s) for rho in rhos}
    machine = {**describe(("numpy", "numba")), "load_average_start": load_average()}
    print(
        f"{machine['cpu']}, {machine['cores']} cores; load average {machine['load_average_start']}; "
        f"{SCENARIO}, {PLANNER}, lambdas {lambdas}, rhos {rhos}, seeds per rho {seeds}"
    )
    rows = []
    for value in lambdas:
        for rho in rhos:
            rows.extend(run_row(scenarios[rho], value, rho, seed) for seed in range(seeds[rho]))
            print(f"lambda {value:g} rho {rho:g}: {seeds[rho]} runs", flush=True)
    machine["load_average_end"] = load_average()
    report: dict[str, Any] = {
        "machine": machine,
        "settings": {
            "scenario": SCENARIO,
            "planner": PLANNER,
            "lambdas": list(lambdas),
            "rhos": list(rhos),
            "seeds": {f"{rho:g}": count for rho, count in seeds.items()},
            "max_time_s": scenarios[rhos[0]].max_time_s,
            "quick": args.quick,
        },
        "rows": rows,
        "summary": summarise(rows, lambdas, rhos),
        "paired": paired_changes(rows, lambdas, rhos),
    }
    print(f"load average at the end {machine['load_average_end']}")
    print_tables(report)
    if args.json is not None:
        write_report(args.json, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
