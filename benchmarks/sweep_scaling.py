"""Wall time of one small single-agent sweep in this process, on a spawn pool and on a local Dask cluster.

    python benchmarks/sweep_scaling.py [--repeats 3] [--runs 2] [--max-time-s S] [--workers 2] [--json PATH]

The sweep: the single-agent experiment (default scenario, 60 s limit; ``--max-time-s`` shortens the
episodes, for the smoke test) at lambda 0, 5, 10 and 40 with
``--runs`` seeds each, 1 thread per MPPI planner (its default). Every repeat starts from an empty
results table. What is timed is ``run_sweep`` end to end: for the pool that includes starting the
spawn workers (each imports numpy, numba and loads the cached kernel); for Dask it includes
connecting to an already started ``LocalCluster`` of 2 single-thread worker processes, whose own
start-up time is reported separately. ``--workers W`` sets both counts (default 2; the executors are
then named ``pool-W`` and ``dask-W``): the smoke test uses 1, since every worker process imports the
project (about 2 s of CPU) and one per executor shows the same rows. The compiled kernel is cached by
one warm-up run first.
Medians over the repeats (the repeats alternate between executors, so a slow spell of a shared
machine falls on all of them alike).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from functools import partial
from pathlib import Path
from typing import Any

from machine import cpu_model  # benchmarks/machine.py: this folder is on sys.path when run as a script

from pa_compare.experiment.sweep import plan_runs, run_sweep
from pa_compare.families.single_agent.episode import METRIC_COLUMNS, SCENARIO_NAME, single_agent_episode
from pa_compare.families.single_agent.scenario import SingleAgentScenario
from pa_compare.planning.interface import ProblemKind

LAMBDAS = (0.0, 5.0, 10.0, 40.0)
WORKERS = 2  # the pool's worker processes and the Dask cluster's single-thread workers (--workers)


def executor_names(workers: int = WORKERS) -> tuple[str, str, str]:
    """The executors timed, in the order of every repeat: in this process, a spawn pool, Dask."""
    return ("in-process", f"pool-{workers}", f"dask-{workers}")


def time_sweep(
    runs,
    executor: str,
    dask_address: str | None,
    folder: Path,
    scenario: SingleAgentScenario | None = None,
    workers: int = WORKERS,
) -> float:
    in_process, pool, dask = executor_names(workers)
    options: dict[str, Any] = {in_process: {}, pool: {"workers": workers}, dask: {"dask_address": dask_address}}[
        executor
    ]
    episode = partial(single_agent_episode, scenario if scenario is not None else SingleAgentScenario())
    started = time.perf_counter()
    result = run_sweep(episode, runs, folder / f"{executor}.csv", METRIC_COLUMNS, **options)
    seconds = time.perf_counter() - started
    failed = [row["error"] for row in result.rows if row["status"] != "ok"]
    if failed or len(result.rows) != len(runs):
        raise RuntimeError(f"{executor}: the sweep did not finish cleanly: {failed}")
    return seconds


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--runs", type=int, default=2, help="seeds per lambda")
    parser.add_argument(
        "--max-time-s", type=float, default=None, help="episode time limit (default: the scenario's, 60 s)"
    )
    parser.add_argument(
        "--workers", type=int, default=WORKERS, help="pool processes and Dask worker processes (default 2)"
    )
    parser.add_argument("--json", type=Path, default=None, help="write the figures as JSON here")
    args = parser.parse_args(argv)
    if args.workers < 1:
        parser.error(f"--workers: expected at least 1, got {args.workers}")
    executors = executor_names(args.workers)
    scenario = SingleAgentScenario() if args.max_time_s is None else SingleAgentScenario(max_time_s=args.max_time_s)
    import distributed

    runs = plan_runs(SCENARIO_NAME, ["mppi"], list(LAMBDAS), runs=args.runs, seed=0, kind=ProblemKind.UNICYCLE_SINGLE)
    single_agent_episode(SingleAgentScenario(max_time_s=1.0), runs[0])  # compile / load the kernel cache
    started = time.perf_counter()
    cluster = distributed.LocalCluster(
        n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40
    )
    cluster_start_s = time.perf_counter() - started
    times: dict[str, list[float]] = {name: [] for name in executors}
    try:
        for repeat in range(args.repeats):
            for name in executors:
                with tempfile.TemporaryDirectory() as folder:
                    times[name].append(
                        time_sweep(runs, name, cluster.scheduler_address, Path(folder), scenario, args.workers)
                    )
    finally:
        cluster.close()
    medians = {name: statistics.median(values) for name, values in times.items()}
    report = {
        "sweep": {
            "scenario": SCENARIO_NAME,
            "lambdas": list(LAMBDAS),
            "runs_per_lambda": args.runs,
            "total_runs": len(runs),
            "max_time_s": scenario.max_time_s,
            "workers": args.workers,
        },
        "machine": {
            "cpu": cpu_model(),
            "cores": os.cpu_count(),
            "python": platform.python_version(),
            "load_average_at_end": os.getloadavg(),
        },
        "dask_cluster_start_s": cluster_start_s,
        "executors": [
            {
                "executor": name,
                "median_s": medians[name],
                "all_s": times[name],
                "speedup_vs_in_process": medians["in-process"] / medians[name],
            }
            for name in executors
        ],
    }
    print(
        f"{report['machine']['cpu']}, {os.cpu_count()} cores; {len(runs)} single-agent runs, "
        f"{args.repeats} repeats; Dask LocalCluster start {cluster_start_s:.2f} s"
    )
    print(f"| {'executor':<10} | median (s) | speed-up | all (s) |")
    print("|---|---|---|---|")
    for entry in report["executors"]:
        print(
            f"| {entry['executor']:<10} | {entry['median_s']:10.2f} | {entry['speedup_vs_in_process']:8.2f} | "
            f"{', '.join(f'{value:.2f}' for value in entry['all_s'])} |"
        )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
