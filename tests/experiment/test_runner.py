"""The shared experiment skeleton: one recording per scenario holding the kept run of every variant."""

from __future__ import annotations

from functools import partial
from pathlib import Path

from pa_compare.experiment.results import read_results
from pa_compare.experiment.runner import ExperimentParts, run_experiment, scenario_variants, sweep_title
from pa_compare.experiment.sweep import Run
from tests.sweep_fakes import METRIC_COLUMNS, fake_episode

PLANNED = [
    Run(scenario, planner, value, seed, seed)
    for scenario in ("alpha", "beta")
    for planner in ("p", "q")
    for value in (0.0, 2.5)
    for seed in (0, 1)
]


def _parts(calls_file: Path, recorded: list, figures: list) -> ExperimentParts:
    def record_scenario(path, variants):
        recorded.append((path.name, [(run, log, row["score"]) for run, log, row in variants]))
        path.write_text("rrd")
        return path

    def figure(logs, rows, path, title):
        figures.append((list(logs), len(rows)))
        path.write_text("png")
        return path

    return ExperimentParts(
        episode=partial(fake_episode, calls_file),
        metric_columns=METRIC_COLUMNS,
        summary=lambda rows, title: f"# {title}\n",
        title=sweep_title("fake", 0),
        headline=lambda row: "",
        figure=figure,
        record_scenario=record_scenario,
    )


def test_one_recording_per_scenario_holds_the_first_run_of_every_variant(tmp_path):
    recorded, figures = [], []
    outcome = run_experiment(_parts(tmp_path / "calls", recorded, figures), PLANNED, {}, tmp_path / "out")
    assert [name for name, _ in recorded] == ["alpha.rrd", "beta.rrd"]
    for name, variants in recorded:
        runs = [run for run, _, _ in variants]
        assert runs == [run for run in PLANNED if run.scenario == name[:-4] and run.run_index == 0]
        assert [log for _, log, _ in variants] == [{"seed": 0}] * 4
    rows = {
        (row["scenario"], row["planner"], row["lambda"], row["seed"]): row
        for row in read_results(outcome.files["results"])
    }
    for _, variants in recorded:
        for run, _, score in variants:
            assert score == rows[run.scenario, run.planner, run.predictability_weight, run.seed]["score"]
    assert {label for label in outcome.files if label.startswith("recording")} == {"recording alpha", "recording beta"}
    assert outcome.files["recording beta"] == tmp_path / "out" / "beta.rrd"
    # The figure gets the kept logs and every finished row (for the per-planner headline metric).
    assert figures == [([run for run in PLANNED if run.run_index == 0], len(PLANNED))]


def test_no_record_writes_no_recording(tmp_path):
    recorded, figures = [], []
    outcome = run_experiment(
        _parts(tmp_path / "calls", recorded, figures), PLANNED[:4], {}, tmp_path / "out", record=False
    )
    assert recorded == [] and not any(label.startswith("recording") for label in outcome.files)
    assert "figure" in outcome.files


def test_variants_are_grouped_in_the_planned_order_whatever_order_they_finished_in():
    kept = [run for run in PLANNED if run.run_index == 0]
    logs = {run: run.seed for run in reversed(kept)}  # e.g. after an interrupt: finishing order
    rows = [{**run.key_row(), "score": index} for index, run in enumerate(PLANNED)]
    grouped = scenario_variants(logs, rows, PLANNED)
    assert list(grouped) == ["alpha", "beta"]
    assert [run for run, _, _ in grouped["alpha"]] == [run for run in kept if run.scenario == "alpha"]
