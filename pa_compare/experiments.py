"""One experiment end to end: sweep -> results table -> summary -> figure -> recording."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from pa_compare.figures import single_agent_figure
from pa_compare.metrics import SINGLE_AGENT_METRICS, WALL_CLOCK_METRICS
from pa_compare.planning import check_planner_names, make_planner, uses_predictability_weight
from pa_compare.results import markdown_table, summarise
from pa_compare.scenarios.single_agent import SingleAgentScenario
from pa_compare.sweep import SCENARIO_NAME, SweepResult, plan_runs, print_progress, run_sweep

SUMMARY_COLUMNS: dict[str, str] = {
    "reached_goal": "reached",
    "time_to_goal_s": "time to goal (s)",
    "final_belief_true_goal": "final belief",
    "t_belief_0p5_s": "t belief 0.5 (s)",
    "t_belief_0p8_s": "t belief 0.8 (s)",
    "planning_effort": "PE (m^2)",
    "planning_effort_aligned": "PE aligned (m^2)",
    "mean_abs_acc": "mean abs acc (m/s^2)",
    "mean_abs_ang_vel": "mean abs ang vel (rad/s)",
    "path_length_m": "path (m)",
    "max_lateral_swing_m": "swing from distractor (m)",
    "dragan_legibility_score": "Dragan legibility",
    "planner_failures": "failed steps",
    "median_solve_time_ms": "solve median (ms)",
    "p90_solve_time_ms": "solve p90 (ms)",
}


@dataclass(frozen=True)
class ExperimentOutcome:
    """What an experiment wrote: the summary text, the files by label, whether it was cut short."""

    summary_markdown: str
    files: dict[str, Path]
    interrupted: bool


def variant_label(planner: str, predictability_weight: float) -> str:
    """A human label for a (planner, lambda) variant, e.g. ``mppi lambda=2.5``, or the planner's
    name alone for a planner that ignores lambda (``legibility``)."""
    if not uses_predictability_weight(planner):
        return planner
    return f"{planner} lambda={predictability_weight:g}"


def run_single_agent_experiment(
    scenario: SingleAgentScenario,
    planners: Sequence[str],
    lambdas: Sequence[float],
    runs: int,
    seed: int,
    out_dir: Path,
    record: bool = True,
) -> ExperimentOutcome:
    """Run the lambda sweep of the single-agent experiment and write every output into ``out_dir``.

    Files: ``results.csv`` (a row per run, written as each finishes), ``summary.md``,
    ``single-agent.png`` (first run of every variant) and, unless ``record`` is false,
    ``single-agent.rrd`` (first run of every variant, side by side).
    """
    out_dir = Path(out_dir)
    runs_to_do = plan_runs(planners, lambdas, runs, seed)
    # Options for a planner that is not installed are a typo, not something to ignore.
    check_planner_names(scenario.planner_options)
    for name in planners:  # bad planner options fail here, before any run starts
        make_planner(name, scenario.planner_spec(0.0, seed), **scenario.planner_options.get(name, {}))
    files = {"results": out_dir / "results.csv"}
    sweep = run_sweep(scenario, runs_to_do, files["results"], progress=print_progress())
    title = (
        f"{SCENARIO_NAME}: {len(sweep.rows)} of {len(runs_to_do)} runs, base seed {seed}, "
        f"KL {scenario.cost.kl_method}"
    )
    summary = markdown_table(summarise(sweep.rows, list(SINGLE_AGENT_METRICS)), SUMMARY_COLUMNS)
    summary_text = f"# {title}\n\nmean +- std over runs\n\n{summary}"
    files["summary"] = out_dir / "summary.md"
    files["summary"].write_text(summary_text)
    if sweep.first_logs:
        logs = {variant_label(*key): log for key, log in sweep.first_logs.items()}
        files["figure"] = single_agent_figure(logs, out_dir / f"{SCENARIO_NAME}.png", title=title)
        if record:
            files["recording"] = _record(sweep, out_dir / f"{SCENARIO_NAME}.rrd")
    return ExperimentOutcome(summary_text, files, sweep.interrupted)


def _record(sweep: SweepResult, path: Path) -> Path:
    """One .rrd with the first run of every variant under its own entity prefix."""
    # Imported here: rerun is only loaded when a recording is asked for.
    from pa_compare.recording import EpisodeRecorder, check_variant, variant_path

    recorder = EpisodeRecorder(recording_id=SCENARIO_NAME)
    for (planner, lambda_value), log in sweep.first_logs.items():
        row = sweep.first_rows[planner, lambda_value]
        metrics = {name: float(row[name]) for name in SINGLE_AGENT_METRICS if name not in WALL_CLOCK_METRICS}
        # A planner that ignores lambda is recorded under its name alone, e.g. ``legibility``.
        entity = variant_path(planner, lambda_value) if uses_predictability_weight(planner) else check_variant(planner)
        recorder.log_single_agent_episode(entity, log, metrics)
    return recorder.save(path)
