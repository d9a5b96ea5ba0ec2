"""Runs of the single-agent experiment over (planner x lambda x seed), with a results table as it goes.

Each run is one closed-loop episode; its metrics row is written to ``results.csv`` the moment it
finishes, so an interrupted sweep (Ctrl-C, a crash in a later run) keeps every finished run. The
first run of every (planner, lambda) variant is kept in memory for the recording and the figure.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence, TextIO

from pa_compare.metrics import SINGLE_AGENT_METRICS, single_agent_metrics
from pa_compare.planning import check_planner_names, make_planner, uses_predictability_weight
from pa_compare.results import KEY_COLUMNS, ResultsWriter
from pa_compare.scenarios.single_agent import SingleAgentScenario
from pa_compare.simulate import simulate_single_agent
from pa_compare.types import EpisodeLog

SCENARIO_NAME = "single-agent"
RESULT_COLUMNS: tuple[str, ...] = KEY_COLUMNS + tuple(SINGLE_AGENT_METRICS)


@dataclass(frozen=True)
class Run:
    """One episode to run: which planner, which lambda, which seed."""

    planner: str
    predictability_weight: float
    seed: int
    run_index: int


def plan_runs(planners: Sequence[str], lambdas: Sequence[float], runs: int, seed: int) -> list[Run]:
    """Every (planner, lambda, run) combination; run ``i`` uses seed ``seed + i``.

    Planners that do not read lambda (``uses_predictability_weight``) get one lambda, 0.
    """
    check_planner_names(planners)
    if runs < 1:
        raise ValueError(f"runs: must be >= 1, got {runs}")
    for value in lambdas:
        if not value >= 0:
            raise ValueError(f"lambdas: every predictability weight must be >= 0, got {value}")
    return [
        Run(planner, float(value), seed + index, index)
        for planner in planners
        # A planner that ignores lambda (e.g. legibility) runs once, at lambda = 0.
        for value in (lambdas if uses_predictability_weight(planner) else (0.0,))
        for index in range(runs)
    ]


def run_episode(scenario: SingleAgentScenario, run: Run) -> tuple[dict[str, object], EpisodeLog]:
    """Simulate one run; returns its results row and its log."""
    options = scenario.planner_options.get(run.planner, {})
    planner = make_planner(run.planner, scenario.planner_spec(run.predictability_weight, run.seed), **options)
    log = simulate_single_agent(scenario, planner)
    row = {
        "scenario": SCENARIO_NAME,
        "planner": run.planner,
        "lambda": run.predictability_weight,
        "seed": run.seed,
        **single_agent_metrics(log),
    }
    return row, log


@dataclass
class SweepResult:
    """What a sweep produced: every finished row, and the first run's log and row of every variant."""

    rows: list[dict[str, object]] = field(default_factory=list)
    first_logs: dict[tuple[str, float], EpisodeLog] = field(default_factory=dict)
    first_rows: dict[tuple[str, float], dict[str, object]] = field(default_factory=dict)
    interrupted: bool = False


ProgressCallback = Callable[[int, int, Run, dict[str, object], float], None]


def run_sweep(
    scenario: SingleAgentScenario,
    runs: Sequence[Run],
    results_path: Path,
    progress: ProgressCallback | None = None,
) -> SweepResult:
    """Run every ``Run`` in order, appending each finished row to ``results_path``.

    A ``KeyboardInterrupt`` stops the sweep after the rows already written; the result says so.
    """
    result = SweepResult()
    with ResultsWriter(results_path, RESULT_COLUMNS) as writer:
        try:
            for index, run in enumerate(runs):
                started = time.perf_counter()
                row, log = run_episode(scenario, run)
                writer.write(row)
                result.rows.append(row)
                variant = (run.planner, run.predictability_weight)
                result.first_logs.setdefault(variant, log)
                result.first_rows.setdefault(variant, row)
                if progress is not None:
                    progress(index + 1, len(runs), run, row, time.perf_counter() - started)
        except KeyboardInterrupt:
            result.interrupted = True
    return result


def print_progress(stream: TextIO | None = None) -> ProgressCallback:
    """A progress display: one line per finished run with its headline numbers (default: stderr).

    The default stream is looked up at each line, not bound at import, so a replaced ``sys.stderr``
    (e.g. pytest's capture) is honoured.
    """

    def report(done: int, total: int, run: Run, row: dict[str, object], seconds: float) -> None:
        outcome = f"reached in {row['time_to_goal_s']:.1f} s" if row["reached_goal"] else "did not reach the goal"
        print(
            f"[{done:>{len(str(total))}}/{total}] {run.planner} lambda={run.predictability_weight:g} "
            f"seed={run.seed}: {outcome}, final belief {row['final_belief_true_goal']:.2f} ({seconds:.1f} s)",
            file=stream if stream is not None else sys.stderr,
            flush=True,
        )

    return report
