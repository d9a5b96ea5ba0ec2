"""The road experiment end to end (paper Table 2): sweep -> results.csv -> summary.md -> figure -> .rrd.

``summary.md`` holds, per scenario, the paper's Table 2 layout (one row per metric, one column per
lambda: deadlock %, distance, PE, signed acceleration, yaw rate, and the columns the paper does not
have: absolute and lateral acceleration, collisions, who went first), one block per planner, next to
the paper's own numbers (docs/design.md, "The paper's numbers"), then the full per-variant table and
the paper's Table 2 for reference. The recording is one ``SCENARIO.rrd`` per scenario with every
(planner, lambda) variant.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Unpack

from pa_compare.core.types import RoadEpisodeLog
from pa_compare.costs.predictability_modes import FIXED, PredictabilityMode
from pa_compare.experiment.results import markdown_table, summarise, summary_cell
from pa_compare.experiment.runner import (
    ExperimentOutcome,
    ExperimentParts,
    Row,
    run_experiment,
    sweep_title,
)
from pa_compare.experiment.scenario_sweep import SweepOptions, plan_scenario_runs, variant_figure
from pa_compare.experiment.settings import settings_of
from pa_compare.experiment.sweep import Run
from pa_compare.families.road.episode import (
    make_vehicle_planners,
    record_road_logs,
    record_road_run,
    run_road_episode,
)
from pa_compare.families.road.metrics import ROAD_METRICS, describe_priority_first
from pa_compare.families.road.scenario import RoadScenario, make_road_scenario
from pa_compare.planning.interface import ProblemKind

METRIC_COLUMNS: tuple[str, ...] = tuple(ROAD_METRICS)

#: The paper-layout rows: metric -> (label, scale). Deadlocks, collisions and who went first are
#: fractions of runs, shown in percent.
TABLE_2_ROWS: dict[str, tuple[str, float]] = {
    "deadlock": ("Dlk (%)", 100.0),
    "distance_m": ("Dist (m)", 1.0),
    "planning_effort": ("PE (m^2)", 1.0),
    "planning_effort_aligned": ("PE aligned (m^2)", 1.0),
    "mean_acc": ("Acc signed (m/s^2)", 1.0),
    "mean_abs_acc": ("Acc abs (m/s^2)", 1.0),
    "mean_abs_yaw_rate": ("Ang (rad/s)", 1.0),
    "mean_abs_lat_acc": ("Lat acc (m/s^2)", 1.0),
    "collision": ("Collisions (%)", 100.0),
    "priority_first": ("Right of way first (%)", 100.0),
    "reached_fraction": ("Reached goal (%)", 100.0),
}
PERCENT_METRICS = frozenset(name for name, (_, scale) in TABLE_2_ROWS.items() if scale == 100.0)

#: The paper's Table 2 per scenario: metric -> (mean, std or None) per lambda 0, 2.5, 5 (docs/design.md, "The paper's numbers").
PAPER_TABLE_2: dict[str, dict[str, tuple[tuple[float, float | None], ...]]] = {
    "t-junction": {
        "Dlk (%)": ((30.0, None), (0.0, None), (0.0, None)),
        "Dist (m)": ((30.172, None), (51.248, None), (47.000, None)),
        "PE (m^2)": ((1.366, 1.126), (2.318, 0.313), (2.507, 0.759)),
        "Acc (m/s^2)": ((-0.142, 0.238), (0.293, 0.045), (0.287, 0.233)),
        "Ang (rad/s)": ((0.0037, 0.0028), (0.0005, 0.0002), (0.0028, 0.0026)),
    },
    "lane-merge": {
        "Dlk (%)": ((73.3, None), (0.0, None), (0.0, None)),
        "Dist (m)": ((46.878, None), (75.800, None), (69.909, None)),
        "PE (m^2)": ((2.079, 0.785), (3.513, 0.564), (3.315, 0.760)),
        "Acc (m/s^2)": ((0.111, 0.092), (0.337, 0.054), (0.317, 0.087)),
        "Ang (rad/s)": ((0.0032, 0.0032), (0.0009, 0.0006), (0.0001, 0.0001)),
    },
}
PAPER_LAMBDAS: tuple[float, ...] = (0.0, 2.5, 5.0)

#: The figure's headline metric: (column, label, scale).
HEADLINE_METRIC: tuple[str, str, float] = ("deadlock", "deadlock rate (%)", 100.0)


def plan_road_runs(
    scenarios: Mapping[str, RoadScenario],
    planners: Sequence[str],
    lambdas: Sequence[float],
    runs: int,
    seed: int,
    modes: Sequence[PredictabilityMode] = (FIXED,),
) -> list[Run]:
    """Every (scenario, planner, lambda, run); run ``i`` uses seed ``seed + i``.

    Bad input fails here, before the first episode (``plan_scenario_runs``): scenario names, planner
    names and options, and every run's perturbed starts (a vehicle spawned off the road).
    """
    options = "planner_options of a road scenario"  # named in the error for options of a planner that cannot drive
    return plan_scenario_runs(
        scenarios, planners, lambdas, runs, seed, ProblemKind.BICYCLE_ROAD, make_vehicle_planners, options, modes
    )


def run_road_experiment(
    scenarios: Mapping[str, RoadScenario] | Sequence[str],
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
    """Run the lambda sweep of the road scenarios and write every output into ``out_dir``
    (``pa_compare.experiment.runner.run_experiment`` lists the files; the figure is ``paths.png``, the
    recordings one ``SCENARIO.rrd`` per scenario); ``sweep``: where and how the runs execute
    (``SweepOptions``)."""
    if not isinstance(scenarios, Mapping):
        scenarios = {name: make_road_scenario(name) for name in scenarios}
    planned = plan_road_runs(scenarios, planners, lambdas, runs, seed, modes)
    parts = ExperimentParts(
        episode=partial(run_road_episode, scenarios=dict(scenarios)),
        metric_columns=METRIC_COLUMNS,
        summary=table_2_markdown,
        title=sweep_title("Road scenarios", seed),
        headline=headline,
        figure=_figure,
        record_scenario=record_road_logs,
        record_run=record_road_run,
    )
    settings = {name: settings_of(scenario) for name, scenario in scenarios.items()}
    return run_experiment(parts, planned, settings, out_dir, record, **sweep)


def _figure(logs: Mapping[Run, RoadEpisodeLog], rows: Sequence[Row], path: Path, title: str) -> Path:
    from pa_compare.families.road.figure import road_figure

    return variant_figure(road_figure, HEADLINE_METRIC, logs, rows, path, title)


def table_2_markdown(rows: Sequence[Mapping[str, object]], title: str) -> str:
    """``summary.md``: per scenario the paper-layout table (one block per planner, then the paper's),
    then every variant's row, then the paper's Table 2."""
    summary = summarise(rows, list(ROAD_METRICS))
    planners = list(dict.fromkeys(str(row["planner"]) for row in rows))  # in run order
    parts = [
        f"# {title}\n",
        "mean +- std over runs (percentages: share of runs). Deadlock: every vehicle short of its goal slower",
        "than the scenario's deadlock speed for its deadlock time on end, without a collision. PE is the",
        "paper's index-aligned formula, PE aligned the time-aligned variant; see docs/design.md.\n",
    ]
    for scenario in dict.fromkeys(row["scenario"] for row in rows):
        entries = [entry for entry in summary if entry["scenario"] == scenario]
        parts.append(f"## {scenario}\n")
        for planner in planners:
            planner_entries = [entry for entry in entries if entry["planner"] == planner]
            if not planner_entries:
                continue
            if len(planners) > 1:
                parts.append(f"### {scenario}, {planner}\n")
            parts.append(_paper_layout(planner_entries))
        if scenario in PAPER_TABLE_2:
            parts.append(f"### {scenario}, the paper's numbers (its MPPI planner)\n\n{_paper_block(str(scenario))}")
        parts.append(markdown_table(entries, {name: label for name, (label, _) in TABLE_2_ROWS.items()}))
    parts.append("## Paper, Table 2 (for reference; trends, not digits, are expected to match)\n")
    parts.append("| scenario | metric | " + " | ".join(f"lambda={value:g}" for value in PAPER_LAMBDAS) + " |")
    parts.append("|---|---|" + "---|" * len(PAPER_LAMBDAS))
    for scenario, metrics in PAPER_TABLE_2.items():
        for metric, values in metrics.items():
            parts.append(f"| {scenario} | {metric} | {_paper_cells(values)} |")
    return "\n".join(parts) + "\n"


def _paper_cells(values: Sequence[tuple[float, float | None]]) -> str:
    return " | ".join(f"{mean:g}" if std is None else f"{mean:g} +- {std:g}" for mean, std in values)


def _paper_block(scenario: str) -> str:
    """The paper's Table 2 for one scenario in the layout of ``_paper_layout``: a row per metric."""
    header = ["paper metric", *(f"paper lambda={value:g}" for value in PAPER_LAMBDAS)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for metric, values in PAPER_TABLE_2[scenario].items():
        lines.append(f"| {metric} | {_paper_cells(values)} |")
    return "\n".join(lines) + "\n"


def _paper_layout(entries: Sequence[Mapping[str, object]]) -> str:
    """One row per metric, one column per (planner, lambda), like the paper's Table 2."""
    header = ["metric", *(f"{entry['planner']} lambda={entry['lambda']:g} ({entry['runs']} runs)" for entry in entries)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for metric, (label, scale) in TABLE_2_ROWS.items():
        cells = [label]
        for entry in entries:
            mean, std, count = entry[metric]
            if count == 0:
                cells.append("-")
            elif metric in PERCENT_METRICS:
                cells.append(f"{scale * mean:.1f}" + (f" ({count}/{entry['runs']})" if count < entry["runs"] else ""))
            else:
                cells.append(summary_cell(entry[metric], int(entry["runs"]), ".4g", ".2g"))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def headline(row: Mapping[str, object]) -> str:
    """The progress line's summary of one finished road run."""
    state = "DEADLOCK" if row["deadlock"] == 1.0 else ("COLLISION" if row["collision"] == 1.0 else "flowed")
    who = describe_priority_first(float(row["priority_first"]))
    return f"{row['scenario']}: {state}, distance {float(row['distance_m']):.1f} m, {who}"
