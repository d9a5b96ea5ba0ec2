"""The multi-agent experiment end to end (paper Table 1): runs -> results.csv -> summary.md -> figure -> .rrd.

Each run is one closed-loop episode of a swapping scenario (``pa_compare.episodes_multi``); its row is
written to ``results.csv`` the moment it finishes, so an interrupted sweep keeps every finished run.
``summary.md`` holds mean +- std per (scenario, lambda) in the paper's Table 1 layout, next to the
paper's own numbers (SPEC section 4) for reference. The first run of every (scenario, lambda) is kept
for the figure and its own ``.rrd``; ``record_all`` writes one ``.rrd`` per run as well.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Sequence, TextIO

from pa_compare.episodes_multi import Run, make_agent_planners, run_multi_agent_episode
from pa_compare.metrics import MULTI_AGENT_METRICS, MULTI_AGENT_WALL_CLOCK_METRICS
from pa_compare.planning import check_planner_names
from pa_compare.results import KEY_COLUMNS, ResultsWriter, markdown_table, summarise
from pa_compare.scenarios.swapping import SwapScenario, make_swap_scenario
from pa_compare.types import MultiAgentEpisodeLog
from pa_compare.validation import check_non_negative, check_positive_int

RESULT_COLUMNS: tuple[str, ...] = KEY_COLUMNS + tuple(MULTI_AGENT_METRICS)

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

#: The paper's Table 1 (mean, std) per task and lambda: PE (m^2), Acc, Ang (SPEC section 4).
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


@dataclass(frozen=True)
class MultiAgentOutcome:
    """What the experiment wrote: the summary text, the files by label, whether it was cut short."""

    summary_markdown: str
    files: dict[str, Path]
    interrupted: bool
    rows: list[dict[str, object]] = field(default_factory=list)


ProgressCallback = Callable[[int, int, Run, Mapping[str, object], float], None]


def plan_multi_agent_runs(
    scenarios: Mapping[str, SwapScenario], planners: Sequence[str], lambdas: Sequence[float], runs: int, seed: int
) -> list[Run]:
    """Every (scenario, planner, lambda, run); run ``i`` uses seed ``seed + i``.

    Everything that can be checked without running is checked here, so bad input fails before the
    first episode: planner names and options, lambdas, and every run's perturbed start layout.
    """
    check_planner_names(planners)
    check_positive_int("runs", runs)
    for value in lambdas:
        check_non_negative("lambdas", value)
    for scenario in scenarios.values():
        check_planner_names(scenario.planner_options)
        for planner in planners:
            make_agent_planners(scenario, planner, 0.0, seed)  # bad planner options fail here
        for index in range(runs):
            scenario.initial_states(seed + index)  # perturbed starts that overlap fail here
    return [
        Run(name, planner, float(value), seed + index, index)
        for name in scenarios
        for planner in planners
        for value in lambdas
        for index in range(runs)
    ]


def run_multi_agent_experiment(
    scenarios: Mapping[str, SwapScenario] | Sequence[str],
    lambdas: Sequence[float],
    runs: int,
    seed: int,
    out_dir: Path,
    planners: Sequence[str] = ("mppi",),
    record: bool = True,
    record_all: bool = False,
    progress: ProgressCallback | None = None,
) -> MultiAgentOutcome:
    """Run the lambda sweep of the swapping tasks and write every output into ``out_dir``.

    Files: ``results.csv`` (one row per run, written as each finishes), ``summary.md`` (Table 1
    layout with the paper's numbers), ``paths.png`` (first run of every (scenario, lambda)) and,
    unless ``record`` is false, ``SCENARIO_lambda_L.rrd`` per (scenario, lambda) with its first run;
    ``record_all`` adds ``runs/SCENARIO_lambda_L_seed_S.rrd`` for every run.
    """
    if not isinstance(scenarios, Mapping):
        scenarios = {name: make_swap_scenario(name) for name in scenarios}
    out_dir = Path(out_dir)
    todo = plan_multi_agent_runs(scenarios, planners, lambdas, runs, seed)
    files = {"results": out_dir / "results.csv"}
    rows: list[dict[str, object]] = []
    first_logs: dict[tuple[str, str, float], tuple[MultiAgentEpisodeLog, dict]] = {}
    interrupted = False
    # A plain loop until the sweep runner (process pool / Dask) lands on main; it keeps this contract:
    # rows written as runs finish, the first log of every variant kept, Ctrl-C keeps finished rows.
    with ResultsWriter(files["results"], RESULT_COLUMNS) as writer:
        try:
            for done, run in enumerate(todo, start=1):
                started = time.perf_counter()
                metrics, log = run_multi_agent_episode(run, scenarios[run.scenario])
                row = {"scenario": run.scenario, "planner": run.planner, "lambda": run.predictability_weight,
                       "seed": run.seed, **metrics}
                writer.write(row)
                rows.append(row)
                variant = (run.scenario, run.planner, run.predictability_weight)
                first_logs.setdefault(variant, (log, row))
                if record_all:
                    _record_runs(out_dir / "runs", run_file_stem(run), {variant: (log, row)})
                if progress is not None:
                    progress(done, len(todo), run, row, time.perf_counter() - started)
        except KeyboardInterrupt:
            interrupted = True
    title = f"Swapping tasks: {len(rows)} of {len(todo)} runs, base seed {seed}"
    summary_text = table_1_markdown(rows, title)
    files["summary"] = out_dir / "summary.md"
    files["summary"].write_text(summary_text)
    if first_logs:
        from pa_compare.figures_multi import paths_figure

        files["figure"] = paths_figure({key: log for key, (log, _) in first_logs.items()}, out_dir / "paths.png", title)
        if record:
            for variant, entry in first_logs.items():
                scenario, planner, value = variant
                stem = variant_file_stem(scenario, planner, value)
                files[f"recording {stem}"] = _record_runs(out_dir, stem, {variant: entry})
    return MultiAgentOutcome(summary_text, files, interrupted, rows)


def variant_file_stem(scenario: str, planner: str, predictability_weight: float) -> str:
    """File name stem of one variant, e.g. ``swap-sym_lambda_2p5`` (the planner is added unless mppi)."""
    from pa_compare.recording import number_name

    planner_part = "" if planner == "mppi" else f"_{planner}"
    return f"{scenario}{planner_part}_lambda_{number_name(predictability_weight)}"


def run_file_stem(run: Run) -> str:
    return f"{variant_file_stem(run.scenario, run.planner, run.predictability_weight)}_seed_{run.seed}"


def _record_runs(folder: Path, stem: str, entries: Mapping[tuple[str, str, float], tuple[MultiAgentEpisodeLog, dict]]) -> Path:
    # Imported here: rerun is only loaded when a recording is asked for.
    from pa_compare.recording import MultiAgentRecorder, variant_path

    recorder = MultiAgentRecorder(recording_id=stem)
    for (scenario, planner, value), (log, row) in entries.items():
        metrics = {name: float(row[name]) for name in MULTI_AGENT_METRICS if name not in MULTI_AGENT_WALL_CLOCK_METRICS}
        recorder.log_multi_agent_episode(f"{scenario}/{variant_path(planner, value)}", log, metrics)
    return recorder.save(Path(folder) / f"{stem}.rrd")


def table_1_markdown(rows: Sequence[Mapping[str, object]], title: str) -> str:
    """``summary.md``: per scenario, mean +- std per lambda, then the paper's Table 1 for reference."""
    summary = summarise(rows, list(MULTI_AGENT_METRICS))
    parts = [f"# {title}\n", "mean +- std over runs; PE is the paper's index-aligned formula, PE aligned the",
             "time-aligned variant (zero for a plan that never changes); see docs/design.md.\n"]
    for scenario in dict.fromkeys(row["scenario"] for row in rows):  # in run order, like the paper's table
        entries = [entry for entry in summary if entry["scenario"] == scenario]
        parts.append(f"## {scenario}\n\n{markdown_table(entries, TABLE_1_COLUMNS)}")
    parts.append("## Paper, Table 1 (for reference; trends, not digits, are expected to match)\n")
    parts.append("| task | metric | " + " | ".join(f"lambda={value:g}" for value in PAPER_LAMBDAS) + " |")
    parts.append("|---|---|" + "---|" * len(PAPER_LAMBDAS))
    for task, metrics in PAPER_TABLE_1.items():
        for metric, values in metrics.items():
            cells = " | ".join(f"{mean:.3f} +- {std:.3f}" for mean, std in values)
            parts.append(f"| {task} | {metric} | {cells} |")
    return "\n".join(parts) + "\n"


def print_multi_progress(stream: TextIO = sys.stderr) -> ProgressCallback:
    """One line per finished run with its headline numbers."""

    def report(done: int, total: int, run: Run, row: Mapping[str, object], seconds: float) -> None:
        outcome = "all arrived" if row["reached_fraction"] == 1.0 else f"{row['reached_fraction']:.0%} arrived"
        print(
            f"[{done:>{len(str(total))}}/{total}] {run.scenario} lambda={run.predictability_weight:g} "
            f"seed={run.seed}: {outcome}, PE {row['planning_effort']:.3f}, collisions {row['collision_pairs']}, "
            f"min sep {row['min_separation_m']:.2f} m ({seconds:.1f} s)",
            file=stream,
            flush=True,
        )

    return report
