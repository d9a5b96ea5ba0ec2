"""The skeleton every multi-run experiment shares: sweep -> results.csv -> summary.md -> figure -> .rrd.

The runs go through the sweep runner (``pa_compare.experiment.sweep.run_sweep``: in this process, on a local
process pool, or on a Dask cluster; resumable, each finished row appended at once). An experiment
supplies what differs (``ExperimentParts``): its episode, metric columns, summary table, figure and
recorders. The first run of every (scenario, planner, lambda) is the chosen run for the figure and for
that variant's ``.rrd``; ``record_all`` has every worker record each of its runs as well.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

from pa_compare.core.naming import number_name, variant_path
from pa_compare.experiment.progress import ProgressPrinter, ProgressReporter
from pa_compare.experiment.results import read_results
from pa_compare.experiment.settings import check_settings
from pa_compare.experiment.sweep import Run, SweepResult, kept_logs, run_sweep

Row = Mapping[str, object]


@dataclass(frozen=True)
class ExperimentOutcome:
    """What an experiment wrote: the summary text, the files by label, whether it was cut short, and
    the ``ok`` rows of ``results.csv`` that the summary was made from."""

    summary_markdown: str
    files: dict[str, Path]
    interrupted: bool
    rows: list[dict[str, object]] = field(default_factory=list)


@dataclass(frozen=True)
class ExperimentParts:
    """What one experiment family plugs into ``run_experiment``.

    Attributes:
        episode: ``run -> (metrics, log)``; picklable (a module-level function or a ``partial`` of one).
        metric_columns: the metric columns of ``results.csv``.
        summary: ``(finished rows, title) -> summary.md text``.
        title: ``(finished rows, planned runs, sweep result) -> the summary's title``.
        headline: ``row -> the progress line's summary of one finished run``.
        figure: ``(logs by run, path, title) -> path`` and its file name, or ``None``.
        record_variant: ``(path, run, log, row) -> path``, one ``.rrd`` per chosen run, or ``None``.
        variant_stem: ``run -> file stem`` of its variant's ``.rrd``.
        record_run: ``(runs_dir, run, metrics, log) -> path``, for ``record_all``, or ``None``.
    """

    episode: Callable[[Run], tuple[dict[str, object], Any]]
    metric_columns: Sequence[str]
    summary: Callable[[Sequence[Row], str], str]
    title: Callable[[Sequence[Row], Sequence[Run], SweepResult], str]
    headline: Callable[[Row], str]
    figure: Callable[[Mapping[Run, Any], Path, str], Path] | None = None
    figure_name: str = "paths.png"
    record_variant: Callable[[Path, Run, Any, Row], Path] | None = None
    variant_stem: Callable[[Run], str] | None = None
    record_run: Callable[[Path, Run, Mapping[str, object], Any], Path] | None = None


def sweep_title(label: str, seed: int) -> Callable[[Sequence[Row], Sequence[Run], SweepResult], str]:
    """The usual ``ExperimentParts.title``: what ran and how many finished, e.g. ``Road scenarios: 180 finished ...``."""

    def title(finished: Sequence[Row], planned: Sequence[Run], sweep: SweepResult) -> str:
        return (
            f"{label}: {len(finished)} finished runs in results.csv ({len(planned)} planned now, "
            f"{sweep.failed} failed), base seed {seed}"
        )

    return title


def variant_entity(run: Run) -> str:
    """The entity prefix of a run's variant in a recording, e.g. ``t-junction/mppi/lambda_2p5``."""
    return f"{run.scenario}/{variant_path(run.planner, run.predictability_weight)}"


def variant_file_stem(run: Run) -> str:
    """File name stem of a run's variant, e.g. ``swap-sym_lambda_2p5`` (the planner is added unless mppi)."""
    planner_part = "" if run.planner == "mppi" else f"_{run.planner}"
    return f"{run.scenario}{planner_part}_lambda_{number_name(run.predictability_weight)}"


def scenario_for_run(run: Run, scenarios: Mapping[str, Any] | None, make_default: Callable[[str], Any]) -> Any:
    """The scenario ``run`` names: from ``scenarios`` (e.g. with config overrides), else the default one."""
    scenario = (scenarios or {}).get(run.scenario) or make_default(run.scenario)
    if scenario.name != run.scenario:
        raise ValueError(f"scenarios: {run.scenario!r} maps to a scenario named {scenario.name!r}")
    return scenario


def run_experiment(
    parts: ExperimentParts,
    planned: Sequence[Run],
    settings: Mapping[str, Any],
    out_dir: Path,
    record: bool = True,
    *,
    record_all: bool = False,
    workers: int = 1,
    dask_address: str | None = None,
    fresh: bool = False,
    progress: ProgressReporter | None = None,
) -> ExperimentOutcome:
    """Run ``planned`` and write every output into ``out_dir``.

    Files: ``results.csv`` (a row per run, appended as each finishes; resumed if it exists unless
    ``fresh``), ``settings.json`` (resuming with other settings is an error), ``summary.md`` (over every
    ``ok`` row), the figure, unless ``record`` is false one ``.rrd`` per variant with its first run, and
    with ``record_all`` one ``runs/*.rrd`` per run.
    """
    out_dir = Path(out_dir)
    files = {"results": out_dir / "results.csv"}
    if fresh:
        files["results"].unlink(missing_ok=True)
    check_settings(out_dir / "settings.json", settings, files["results"].exists())
    record_run = parts.record_run if record_all else None
    sweep = run_sweep(
        parts.episode,
        planned,
        files["results"],
        parts.metric_columns,
        workers=workers,
        dask_address=dask_address,
        progress=progress if progress is not None else ProgressPrinter(describe=parts.headline),
        record_run=partial(record_run, out_dir / "runs") if record_run is not None else None,
    )
    if record_run is not None:
        files["runs"] = out_dir / "runs"
    finished = read_results(files["results"], ok_only=True)
    title = parts.title(finished, planned, sweep)
    summary_text = parts.summary(finished, title)
    files["summary"] = out_dir / "summary.md"
    files["summary"].write_text(summary_text)
    # After an interrupt, draw what finished rather than simulate more.
    logs = dict(sweep.logs) if sweep.interrupted else kept_logs(parts.episode, sweep, planned)
    if logs and parts.figure is not None:
        files["figure"] = parts.figure(logs, out_dir / parts.figure_name, title)
    if logs and record and parts.record_variant is not None and parts.variant_stem is not None:
        rows = {(row["scenario"], row["planner"], row["lambda"], row["seed"]): row for row in sweep.rows}
        for run, log in logs.items():
            stem = parts.variant_stem(run)
            row = rows[run.scenario, run.planner, run.predictability_weight, run.seed]
            files[f"recording {stem}"] = parts.record_variant(out_dir / f"{stem}.rrd", run, log, row)
    return ExperimentOutcome(summary_text, files, sweep.interrupted, finished)
