"""One experiment end to end: sweep -> results table -> summary -> figure -> recording."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Unpack

from pa_compare.core.types import EpisodeLog
from pa_compare.costs.predictability_modes import FIXED, PredictabilityMode, mode_planner_options
from pa_compare.experiment.results import markdown_table, summarise
from pa_compare.experiment.runner import ExperimentOutcome, ExperimentParts, Row, run_experiment, sweep_title
from pa_compare.experiment.scenario_sweep import SweepOptions, planner_options_errors
from pa_compare.experiment.settings import settings_of
from pa_compare.experiment.sweep import Run, SweepResult, plan_runs
from pa_compare.families.single_agent.episode import (
    METRIC_COLUMNS,
    SCENARIO_NAME,
    record_single_agent_run,
    recorded_metrics,
    single_agent_episode,
)
from pa_compare.families.single_agent.figure import single_agent_figure
from pa_compare.families.single_agent.metrics import SINGLE_AGENT_METRICS
from pa_compare.families.single_agent.scenario import SingleAgentScenario
from pa_compare.planning.interface import ProblemKind
from pa_compare.planning.registry import check_planners_solve, make_planner, uses_predictability_weight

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


def variant_label(planner: str, predictability_weight: float, predictability: str = "fixed") -> str:
    """A human label for a (planner, lambda) variant, e.g. ``mppi lambda=2.5``, or the planner's
    name alone for a planner that ignores lambda (``legibility``); a non-fixed mode names its
    parameter (``mppi adaptive rho=0.5``, ``mppi lexicographic slack=0.2``)."""
    if not uses_predictability_weight(planner):
        return planner
    if predictability == "adaptive":
        return f"{planner} adaptive rho={predictability_weight:g}"
    if predictability == "lexicographic":
        return f"{planner} lexicographic slack={predictability_weight:g}"
    return f"{planner} lambda={predictability_weight:g}"


def run_single_agent_experiment(
    scenario: SingleAgentScenario,
    planners: Sequence[str],
    lambdas: Sequence[float],
    runs: int,
    seed: int,
    out_dir: Path,
    record: bool = True,
    *,
    modes: Sequence[PredictabilityMode] = (FIXED,),
    **sweep: Unpack[SweepOptions],
) -> ExperimentOutcome:
    """Run the lambda sweep of the single-agent experiment and write every output into ``out_dir``
    (``pa_compare.experiment.runner.run_experiment``).

    Files: ``results.csv`` (a row per run, appended as each finishes; resumed if it exists unless
    ``fresh``), ``settings.json`` (the scenario settings; resuming with others is an error),
    ``summary.md`` (every ``ok`` row of ``results.csv``, earlier invocations included),
    ``single-agent.png`` (first run of every variant), unless ``record`` is false ``single-agent.rrd``
    (first run of every variant, side by side), and with ``record_all`` one ``runs/*.rrd`` per run,
    written by the worker that ran it.

    Args:
        modes: the predictability modes to run.
        sweep: where and how the runs execute (``SweepOptions``: ``record_all``, ``workers``,
            ``dask_address``, ``fresh``, ``progress``).
    """
    planned = plan_runs(SCENARIO_NAME, planners, lambdas, runs, seed, ProblemKind.UNICYCLE_SINGLE, modes)
    # Options for a planner that is not installed are a typo, not something to ignore.
    check_planners_solve(
        scenario.planner_options, ProblemKind.UNICYCLE_SINGLE, "planner_options of the single-agent task"
    )
    for name in planners:  # bad planner options fail here, before any run starts
        # At the largest lambda: some checks only apply with a predictability term (a gradient
        # planner refuses a KL method without a closed form, e.g. monte_carlo, only for lambda > 0).
        weight = max(lambdas, default=0.0) if uses_predictability_weight(name) else 0.0
        with planner_options_errors(name, scenario.planner_options.get(name, {})):
            make_planner(name, scenario.planner_spec(weight, seed), **scenario.planner_options.get(name, {}))
            for mode in modes if uses_predictability_weight(name) else ():
                if not mode.is_fixed:  # a planner without the mode refuses it here
                    options = mode_planner_options(scenario.planner_options.get(name, {}), mode.kind, mode.parameter)
                    make_planner(name, scenario.planner_spec(1.0, seed), **options)
    base_title = sweep_title(SCENARIO_NAME, seed)

    def title(finished: Sequence[Row], runs_planned: Sequence[Run], sweep: SweepResult) -> str:
        return f"{base_title(finished, runs_planned, sweep)}, KL {scenario.cost.kl_method}"

    parts = ExperimentParts(
        episode=partial(single_agent_episode, scenario),
        metric_columns=METRIC_COLUMNS,
        summary=summary_markdown,
        title=title,
        headline=_headline,
        figure=_figure,
        figure_name=f"{SCENARIO_NAME}.png",
        record_scenario=_record,
        record_run=record_single_agent_run,
    )
    # Resuming under other settings would mix two experiments in one table (run_experiment checks).
    return run_experiment(parts, planned, settings_of(scenario), out_dir, record, **sweep)


def summary_markdown(rows: Sequence[Row], title: str) -> str:
    """``summary.md``: mean +- std per (planner, lambda) over every finished run."""
    summary = markdown_table(summarise(rows, list(SINGLE_AGENT_METRICS)), SUMMARY_COLUMNS)
    return f"# {title}\n\nmean +- std over runs\n\n{summary}"


def _headline(row: Mapping[str, object]) -> str:
    """The progress line's summary of one finished single-agent run."""
    outcome = f"reached in {row['time_to_goal_s']:.1f} s" if row["reached_goal"] == 1 else "did not reach the goal"
    return f"{outcome}, final belief {row['final_belief_true_goal']:.2f}"


def _figure(logs: Mapping[Run, EpisodeLog], rows: Sequence[Row], path: Path, title: str) -> Path:
    """``single-agent.png``: the kept run of every variant, grouped by planner."""
    labelled = {
        variant_label(run.planner, run.predictability_weight, run.predictability): log for run, log in logs.items()
    }
    planner_of = {
        variant_label(run.planner, run.predictability_weight, run.predictability): run.planner for run in logs
    }
    return single_agent_figure(labelled, path, title=title, groups=planner_of)


def _record(path: Path, variants: Sequence[tuple[Run, EpisodeLog, Row]]) -> Path:
    """One .rrd with the kept run of every variant under its own entity prefix."""
    # Imported here: rerun is only loaded when a recording is asked for.
    from pa_compare.core.naming import check_variant, variant_path
    from pa_compare.families.single_agent.recorder import EpisodeRecorder

    recorder = EpisodeRecorder(recording_id=SCENARIO_NAME)
    for run, log, row in variants:
        # A planner that ignores lambda is recorded under its name alone, e.g. ``legibility``.
        entity = (
            variant_path(run.variant_planner, run.predictability_weight)
            if uses_predictability_weight(run.planner)
            else check_variant(run.planner)
        )
        recorder.log_single_agent_episode(entity, log, recorded_metrics(row))
    return recorder.save(path)
