"""The multi-agent experiment end to end (paper Table 1): sweep -> results.csv -> summary.md -> figure -> .rrd.

The runs go through the sweep runner (``pa_compare.experiment.sweep.run_sweep``: in this process, on a local
process pool, or on a Dask cluster; resumable, each finished row appended at once). ``summary.md``
holds mean +- std per (scenario, lambda) in the paper's Table 1 layout, next to the paper's own
numbers (docs/design.md, "The paper's numbers"), one block per planner. The first run of every (scenario,
planner, lambda) is the chosen run for the figure and for its scenario's ``SCENARIO.rrd`` (every variant
of the scenario in one file); ``record_all`` has every worker record each of its runs as well.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Unpack

from pa_compare.core.types import MultiAgentEpisodeLog
from pa_compare.costs.predictability_modes import FIXED, PredictabilityMode
from pa_compare.experiment.results import markdown_table, summarise, summary_cell
from pa_compare.experiment.runner import (
    ExperimentOutcome,
    ExperimentParts,
    Row,
    run_experiment,
    sweep_title,
    variant_entity,
)
from pa_compare.experiment.scenario_sweep import SweepOptions, plan_scenario_runs, variant_figure
from pa_compare.experiment.settings import settings_of
from pa_compare.experiment.sweep import Run
from pa_compare.families.swapping.episode import (
    METRIC_COLUMNS,
    make_agent_planners,
    record_multi_agent_run,
    recorded_metrics,
    run_multi_agent_episode,
)
from pa_compare.families.swapping.metrics import MULTI_AGENT_METRICS
from pa_compare.families.swapping.scenario import SwapScenario, make_swap_scenario
from pa_compare.planning.interface import ProblemKind

TABLE_1_COLUMNS: dict[str, str] = {
    "planning_effort": "PE (m^2)",
    "planning_effort_aligned": "PE aligned (m^2)",
    "mean_abs_acc": "Acc (m/s^2)",
    "mean_abs_ang_vel": "Ang (rad/s)",
    "collision": "collision",
    "min_separation_m": "min sep (m)",
    "time_to_goal_s": "time to goal (s)",
    "success": "success",
    "ccw_pass_fraction": "CCW passes",
    "game_failures": "game fallbacks",
}

#: The paper's Table 1 (mean, std) per task and lambda: PE (m^2), Acc, Ang (docs/design.md, "The paper's numbers").
PAPER_TABLE_1: dict[str, dict[str, tuple[tuple[float, float], ...]]] = {
    "swap-sym": {
        "PE": ((2.116, 1.000), (0.516, 0.161), (0.501, 0.145)),
        "Acc": ((0.209, 0.101), (0.038, 0.008), (0.043, 0.009)),
        "Ang": ((0.283, 0.041), (0.225, 0.026), (0.219, 0.026)),
    },
    "swap-unsym": {
        "PE": ((0.877, 0.489), (0.291, 0.178), (0.187, 0.162)),
        "Acc": ((0.196, 0.114), (0.138, 0.090), (0.112, 0.080)),
        "Ang": ((0.363, 0.112), (0.221, 0.095), (0.177, 0.071)),
    },
    "double-cross": {
        "PE": ((0.969, 0.416), (0.388, 0.124), (0.311, 0.116)),
        "Acc": ((0.249, 0.124), (0.123, 0.080), (0.125, 0.070)),
        "Ang": ((0.434, 0.128), (0.283, 0.096), (0.252, 0.078)),
    },
}
PAPER_LAMBDAS: tuple[float, ...] = (0.0, 2.5, 5.0)

#: The paper's Table 1 metrics -> (our column, label).
TABLE_1_LAYOUT: dict[str, tuple[str, str]] = {
    "PE": ("planning_effort", "PE (m^2)"),
    "Acc": ("mean_abs_acc", "Acc (m/s^2)"),
    "Ang": ("mean_abs_ang_vel", "Ang (rad/s)"),
}

#: The figure's headline metric: (column, label, scale).
HEADLINE_METRIC: tuple[str, str, float] = ("planning_effort", "PE (m^2)", 1.0)


def plan_multi_agent_runs(
    scenarios: Mapping[str, SwapScenario],
    planners: Sequence[str],
    lambdas: Sequence[float],
    runs: int,
    seed: int,
    modes: Sequence[PredictabilityMode] = (FIXED,),
) -> list[Run]:
    """Every (scenario, planner, lambda, run); run ``i`` uses seed ``seed + i``.

    Everything that can be checked without running is checked here (``plan_scenario_runs``), so bad
    input fails before the first episode: planner names and options, lambdas, and every run's
    perturbed start layout.
    """
    options = "planner_options of a swapping task"  # named in the error for options of a planner without games
    return plan_scenario_runs(
        scenarios, planners, lambdas, runs, seed, ProblemKind.UNICYCLE_GAME, make_agent_planners, options, modes
    )


def run_multi_agent_experiment(
    scenarios: Mapping[str, SwapScenario] | Sequence[str],
    lambdas: Sequence[float],
    runs: int,
    seed: int,
    out_dir: Path,
    planners: Sequence[str] = ("mppi",),
    record: bool = True,
    *,
    modes: Sequence[PredictabilityMode] = (FIXED,),
    **sweep: Unpack[SweepOptions],
) -> ExperimentOutcome:
    """Run the lambda sweep of the swapping tasks and write every output into ``out_dir``.

    Files: ``results.csv`` (a row per run, appended as each finishes; resumed if it exists unless
    ``fresh``), ``settings.json`` (the scenarios' settings; resuming with others is an error),
    ``summary.md`` (Table 1 layout over every ``ok`` row, one block per planner, with the paper's
    numbers), ``paths.png`` (first run of every (scenario, planner, lambda); with several planners also
    PE per planner against lambda), unless ``record`` is false one ``SCENARIO.rrd`` per scenario with
    the first run of each of its (planner, lambda) variants, and with ``record_all`` one
    ``runs/*.rrd`` per run.

    Args:
        scenarios: the scenarios by name, or names of default scenarios (``make_swap_scenario``).
        modes: the predictability modes to run.
        sweep: where and how the runs execute (``SweepOptions``: ``record_all``, ``workers``,
            ``dask_address``, ``fresh``, ``progress``).
    """
    if not isinstance(scenarios, Mapping):
        scenarios = {name: make_swap_scenario(name) for name in scenarios}
    planned = plan_multi_agent_runs(scenarios, planners, lambdas, runs, seed, modes)
    parts = ExperimentParts(
        episode=partial(run_multi_agent_episode, scenarios=dict(scenarios)),
        metric_columns=METRIC_COLUMNS,
        summary=table_1_markdown,
        title=sweep_title("Swapping tasks", seed),
        headline=headline,
        figure=_figure,
        record_scenario=_record,
        record_run=record_multi_agent_run,
    )
    settings = {name: settings_of(scenario) for name, scenario in scenarios.items()}
    return run_experiment(parts, planned, settings, out_dir, record, **sweep)


def _figure(logs: Mapping[Run, MultiAgentEpisodeLog], rows: Sequence[Row], path: Path, title: str) -> Path:
    from pa_compare.families.swapping.figure import paths_figure

    return variant_figure(paths_figure, HEADLINE_METRIC, logs, rows, path, title)


def _record(path: Path, variants: Sequence[tuple[Run, MultiAgentEpisodeLog, Row]]) -> Path:
    """One scenario's ``.rrd``: the kept run of each (planner, lambda) variant under ``scenario/planner/lambda_L``."""
    # Imported here: rerun is only loaded when a recording is asked for.
    from pa_compare.families.swapping.recorder import MultiAgentRecorder

    recorder = MultiAgentRecorder(recording_id=path.stem)
    for run, log, row in variants:
        recorder.log_multi_agent_episode(variant_entity(run), log, recorded_metrics(row))
    return recorder.save(path)


def table_1_markdown(rows: Sequence[Mapping[str, object]], title: str) -> str:
    """``summary.md``: per scenario the paper-layout table (PE, Acc, Ang against lambda, one block per
    planner next to the paper's), every variant's row (one table per planner when several ran), then
    the paper's Table 1 for reference."""
    summary = summarise(rows, list(MULTI_AGENT_METRICS))
    planners = list(dict.fromkeys(str(row["planner"]) for row in rows))  # in run order
    parts = [
        f"# {title}\n",
        "mean +- std over runs; PE is the paper's index-aligned formula, PE aligned the",
        "time-aligned variant (zero for a plan that never changes); see docs/design.md.\n",
    ]
    for scenario in dict.fromkeys(row["scenario"] for row in rows):  # in run order, like the paper's table
        entries = [entry for entry in summary if entry["scenario"] == scenario]
        parts.append(f"## {scenario}\n\n{table_1_layout(str(scenario), entries, planners)}")
        if len(planners) == 1:
            parts.append(markdown_table(entries, TABLE_1_COLUMNS))
            continue
        for planner in planners:
            planner_entries = [entry for entry in entries if entry["planner"] == planner]
            if planner_entries:
                parts.append(f"### {scenario}, {planner}\n\n{markdown_table(planner_entries, TABLE_1_COLUMNS)}")
    parts.append("## Paper, Table 1 (for reference; trends, not digits, are expected to match)\n")
    parts.append("| task | metric | " + " | ".join(f"lambda={value:g}" for value in PAPER_LAMBDAS) + " |")
    parts.append("|---|---|" + "---|" * len(PAPER_LAMBDAS))
    for task, metrics in PAPER_TABLE_1.items():
        for metric, values in metrics.items():
            cells = " | ".join(f"{mean:.3f} +- {std:.3f}" for mean, std in values)
            parts.append(f"| {task} | {metric} | {cells} |")
    return "\n".join(parts) + "\n"


def table_1_layout(scenario: str, entries: Sequence[Mapping[str, object]], planners: Sequence[str]) -> str:
    """The paper's Table 1 for one scenario: one block of rows (PE, Acc, Ang) per planner, the paper's
    block first (where the paper has the task), one column per lambda of either."""
    paper = PAPER_TABLE_1.get(scenario)
    lambdas = sorted({float(entry["lambda"]) for entry in entries} | (set(PAPER_LAMBDAS) if paper else set()))
    header = ["planner", "metric", *(f"lambda={value:g}" for value in lambdas)]
    lines = [
        "Paper layout: mean +- std per planner and lambda" + (", the paper's own numbers first:\n" if paper else ":\n"),
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    if paper:
        for metric, (_, label) in TABLE_1_LAYOUT.items():
            values = dict(zip(PAPER_LAMBDAS, paper[metric]))
            cells = [f"{values[v][0]:.3f} +- {values[v][1]:.3f}" if v in values else "-" for v in lambdas]
            lines.append("| " + " | ".join(["paper", label, *cells]) + " |")
    for planner in planners:
        by_lambda = {float(entry["lambda"]): entry for entry in entries if entry["planner"] == planner}
        if not by_lambda:
            continue
        for column, label in TABLE_1_LAYOUT.values():
            cells = [
                summary_cell(by_lambda[v][column], int(by_lambda[v]["runs"])) if v in by_lambda else "-"
                for v in lambdas
            ]
            lines.append("| " + " | ".join([planner, label, *cells]) + " |")
    return "\n".join(lines) + "\n"


def headline(row: Mapping[str, object]) -> str:
    """The progress line's summary of one finished multi-agent run."""
    arrived = "all arrived" if row["reached_fraction"] == 1.0 else f"{float(row['reached_fraction']):.0%} arrived"
    return (
        f"{row['scenario']}: {arrived}, PE {float(row['planning_effort']):.3f}, collisions "
        f"{int(row['collision_pairs'])}, min sep {float(row['min_separation_m']):.2f} m"
    )
