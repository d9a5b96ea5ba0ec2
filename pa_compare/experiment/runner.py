"""The skeleton every multi-run experiment shares: sweep -> results.csv -> summary.md -> figure -> .rrd.

The runs go through the sweep runner (``pa_compare.experiment.sweep.run_sweep``: in this process, on a local
process pool, or on a Dask cluster; resumable, each finished row appended at once). An experiment
supplies what differs (``ExperimentParts``): its episode, metric columns, summary table, figure and
recorders. The first run of every (scenario, planner, lambda) is the chosen run for the figure and for
its scenario's ``SCENARIO.rrd``, which holds every chosen (planner, lambda) variant of that scenario,
each under its own entity prefix; ``record_all`` has every worker record each of its runs as well.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

from pa_compare.core.naming import variant_path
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
        figure: ``(logs by run, finished rows, path, title) -> path`` and its file name, or ``None``.
        record_scenario: ``(path, [(run, log, row), ...]) -> path``: one ``SCENARIO.rrd`` per scenario
            holding the chosen run of each of its variants, in the planned order; or ``None``.
        record_run: ``(runs_dir, run, metrics, log) -> path``, for ``record_all``, or ``None``.
    """

    episode: Callable[[Run], tuple[dict[str, object], Any]]
    metric_columns: Sequence[str]
    summary: Callable[[Sequence[Row], str], str]
    title: Callable[[Sequence[Row], Sequence[Run], SweepResult], str]
    headline: Callable[[Row], str]
    figure: Callable[[Mapping[Run, Any], Sequence[Row], Path, str], Path] | None = None
    figure_name: str = "paths.png"
    record_scenario: Callable[[Path, Sequence[tuple[Run, Any, Row]]], Path] | None = None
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
    return f"{run.scenario}/{variant_path(run.variant_planner, run.predictability_weight)}"


def scenario_variants(
    logs: Mapping[Run, Any], rows: Sequence[Row], planned: Sequence[Run]
) -> dict[str, list[tuple[Run, Any, Row]]]:
    """The chosen runs grouped by scenario: ``scenario -> [(run, log, its results row), ...]``.

    Scenarios and variants in the planned order (after an interrupt ``logs`` is in finishing order),
    so the same sweep gives the same recording.
    """
    by_key = {
        (row["scenario"], row["planner"], row["lambda"], row["seed"], row.get("predictability", "fixed")): row
        for row in rows
    }
    position = {run: index for index, run in enumerate(planned)}
    grouped: dict[str, list[tuple[Run, Any, Row]]] = {}
    for run in sorted(logs, key=lambda run: position.get(run, len(position))):
        row = by_key[run.scenario, run.planner, run.predictability_weight, run.seed, run.predictability]
        grouped.setdefault(run.scenario, []).append((run, logs[run], row))
    return grouped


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
    ``ok`` row), the figure, unless ``record`` is false one ``SCENARIO.rrd`` per scenario with the first
    run of each of its variants, and with ``record_all`` one ``runs/*.rrd`` per run.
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
        files["figure"] = parts.figure(logs, finished, out_dir / parts.figure_name, title)
    if logs and record and parts.record_scenario is not None:
        for scenario, variants in scenario_variants(logs, sweep.rows, planned).items():
            files[f"recording {scenario}"] = parts.record_scenario(out_dir / f"{scenario}.rrd", variants)
    return ExperimentOutcome(summary_text, files, sweep.interrupted, finished)
