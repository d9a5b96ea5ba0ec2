"""The sweep runner: resume, failures, interrupts, partial lines, header checks, executors agree.

The oracle for every row is ``sweep_fakes.expected_metrics`` (a seeded draw, known per run) or, for
the executors, the in-process sweep of the same runs; call counts come from a file that every worker
appends to.
"""

import csv
import math
import multiprocessing
from functools import partial

import psutil
import pytest
import sweep_fakes

from pa_compare.experiment.results import read_results, result_columns
from pa_compare.experiment.sweep import Run, first_run_of_variant, kept_logs, plan_runs, run_sweep
from pa_compare.planning.interface import ProblemKind

COLUMNS = result_columns(sweep_fakes.METRIC_COLUMNS)


def planned(runs=3, lambdas=(0.0, 2.5)):
    return plan_runs("fake", ["mppi"], list(lambdas), runs=runs, seed=10, kind=ProblemKind.UNICYCLE_SINGLE)


def sweep(tmp_path, runs, **options):
    fake = {
        key: options.pop(key)
        for key in ("fail_seeds", "interrupt_seeds", "slow_seeds", "crash_seeds")
        if key in options
    }
    episode = partial(sweep_fakes.fake_episode, tmp_path / "calls.txt", marker_dir=tmp_path, **fake)
    return run_sweep(episode, runs, tmp_path / "results.csv", sweep_fakes.METRIC_COLUMNS, **options)


def behaviour(rows):
    """Rows without the wall-clock column, NaN spelled so that equal rows compare equal."""
    return [
        {
            key: ("nan" if isinstance(value, float) and math.isnan(value) else value)
            for key, value in row.items()
            if key not in sweep_fakes.WALL_CLOCK_COLUMNS
        }
        for row in rows
    ]


def expected_row(run, status="ok", error=""):
    metrics = sweep_fakes.expected_metrics(run.seed, run.predictability_weight)
    return {
        "scenario": run.scenario,
        "planner": run.planner,
        "lambda": run.predictability_weight,
        "predictability": run.predictability,
        "seed": run.seed,
        "run_index": run.run_index,
        "status": status,
        "score": metrics["score"],
        "flag": float(metrics["flag"]),
        "error": error,
    }


def test_rows_hold_the_key_columns_and_the_episode_metrics_in_planned_order(tmp_path):
    runs = planned()
    result = sweep(tmp_path, runs)
    assert behaviour(result.rows) == [expected_row(run) for run in runs]
    assert behaviour(read_results(tmp_path / "results.csv")) == behaviour(result.rows)
    with (tmp_path / "results.csv").open() as handle:
        assert tuple(next(csv.reader(handle))) == COLUMNS
    assert list(result.logs) == [run for run in runs if run.run_index == 0]
    assert result.logs[runs[0]] == {"seed": runs[0].seed}
    assert not result.interrupted and result.skipped == 0 and result.failed == 0


def test_a_rerun_skips_finished_runs_and_runs_only_the_new_ones(tmp_path):
    sweep(tmp_path, planned(runs=2))
    assert len(sweep_fakes.calls(tmp_path / "calls.txt")) == 4
    more = planned(runs=3)
    result = sweep(tmp_path, more)
    calls = sweep_fakes.calls(tmp_path / "calls.txt")
    assert len(calls) == 6  # only run_index 2 of both lambdas is new
    assert calls[4:] == ["mppi,0.0,12", "mppi,2.5,12"]
    assert result.skipped == 4
    assert behaviour(result.rows) == [expected_row(run) for run in more]
    assert len(read_results(tmp_path / "results.csv")) == 6  # no duplicate rows


def test_a_failing_run_is_recorded_with_its_error_and_the_others_finish(tmp_path):
    runs = planned()
    result = sweep(tmp_path, runs, fail_seeds={11})
    assert result.failed == 2
    failed = [row for row in result.rows if row["status"] == "failed"]
    assert [(row["lambda"], row["seed"]) for row in failed] == [(0.0, 11), (2.5, 11)]
    for row in failed:
        assert row["error"].startswith("ValueError: the episode broke on seed 11, with a second line [at ")
        assert all(math.isnan(row[name]) for name in sweep_fakes.METRIC_COLUMNS)
    ok = [row for row in result.rows if row["status"] == "ok"]
    assert behaviour(ok) == [expected_row(run) for run in runs if run.seed != 11]
    # One line per row even though the message had a line break.
    assert len((tmp_path / "results.csv").read_text().splitlines()) == 1 + len(runs)


def test_failed_runs_are_retried_on_resume_and_both_rows_are_kept(tmp_path):
    runs = planned()
    sweep(tmp_path, runs, fail_seeds={11})
    result = sweep(tmp_path, runs)  # the cause is gone now
    calls = sweep_fakes.calls(tmp_path / "calls.txt")
    assert calls[len(runs) :] == ["mppi,0.0,11", "mppi,2.5,11"]
    assert result.skipped == 4 and result.failed == 0
    assert behaviour(result.rows) == [expected_row(run) for run in runs]
    statuses = [(row["seed"], row["status"]) for row in read_results(tmp_path / "results.csv")]
    assert statuses.count((11, "failed")) == 2 and statuses.count((11, "ok")) == 2
    assert len(read_results(tmp_path / "results.csv", ok_only=True)) == len(runs)


def test_an_episode_returning_the_wrong_metrics_is_a_failed_run(tmp_path):
    runs = planned(runs=1)
    result = run_sweep(sweep_fakes.wrong_metrics_episode, runs, tmp_path / "r.csv", sweep_fakes.METRIC_COLUMNS)
    assert [row["status"] for row in result.rows] == ["failed", "failed"]
    assert result.rows[0]["error"] == ("episode returned the wrong metrics: missing ['flag'], unexpected ['extra']")


def test_an_interrupt_keeps_every_finished_row_and_says_so(tmp_path):
    runs = planned()
    result = sweep(tmp_path, runs, interrupt_seeds={12})
    assert result.interrupted
    # In process the runs go in planned order: seeds 10 and 11 of lambda 0 finished before the interrupt.
    assert behaviour(result.rows) == [expected_row(run) for run in runs[:2]]
    assert behaviour(read_results(tmp_path / "results.csv")) == behaviour(result.rows)
    resumed = sweep(tmp_path, runs)
    assert resumed.skipped == 2 and behaviour(resumed.rows) == [expected_row(run) for run in runs]


def test_an_interrupt_stops_the_process_pool_without_waiting_for_running_runs(tmp_path):
    runs = planned(runs=3, lambdas=(0.0,))  # seeds 10, 11, 12
    # Seed 10 starts and waits for a gate that never opens; seed 11 interrupts once it has started.
    result = sweep(tmp_path, runs, workers=2, interrupt_seeds={11}, slow_seeds={10})
    assert result.interrupted
    # Seed 10 was stopped, not awaited: its process is gone and it never finished.
    slow_pid = int((tmp_path / "started_10").read_text())
    assert not psutil.pid_exists(slow_pid) or psutil.Process(slow_pid).status() == psutil.STATUS_ZOMBIE
    assert not (tmp_path / "finished_10").exists()
    # Seed 12 may have finished on the other worker meanwhile; the interrupted and stopped runs did not.
    assert {row["seed"] for row in result.rows} <= {12}
    assert behaviour(read_results(tmp_path / "results.csv")) == behaviour(result.rows)
    # Every worker was stopped and joined before run_sweep returned.
    assert multiprocessing.active_children() == []


def test_a_partial_last_line_from_a_crash_is_dropped_and_its_run_redone(tmp_path):
    runs = planned(runs=2, lambdas=(0.0,))
    sweep(tmp_path, runs)
    path = tmp_path / "results.csv"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:2]) + lines[2][: len(lines[2]) // 2])  # a write cut in the middle
    result = sweep(tmp_path, runs)
    assert result.skipped == 1
    assert sweep_fakes.calls(tmp_path / "calls.txt")[2:] == ["mppi,0.0,11"]
    assert behaviour(read_results(path)) == [expected_row(run) for run in runs]


def test_a_results_table_with_another_header_is_an_error_that_names_the_difference(tmp_path):
    path = tmp_path / "results.csv"
    path.write_text("scenario,planner,lambda,predictability,seed,run_index,status,score,other,error\n")
    with pytest.raises(ValueError, match=r"missing columns \['flag', 'wall_s'\], unexpected columns \['other'\]"):
        sweep(tmp_path, planned())
    reordered = ",".join(COLUMNS[:-2] + (COLUMNS[-1], COLUMNS[-2])) + "\n"
    path.write_text(reordered)
    with pytest.raises(ValueError, match="same columns in another order"):
        sweep(tmp_path, planned())
    assert sweep_fakes.calls(tmp_path / "calls.txt") == []


def test_the_process_pool_gives_the_same_rows_and_logs_as_in_process(tmp_path):
    runs = planned()
    serial = sweep(tmp_path / "serial", runs)
    pooled = sweep(tmp_path / "pool", runs, workers=2)
    assert behaviour(pooled.rows) == behaviour(serial.rows)
    assert pooled.logs == serial.logs and list(pooled.logs) == list(serial.logs)
    # Rows reach the file in completion order; as a set they are the same.
    in_file = behaviour(read_results(tmp_path / "pool" / "results.csv"))
    assert sorted(in_file, key=lambda row: (row["lambda"], row["seed"])) == behaviour(serial.rows)


def test_a_worker_that_dies_fails_only_its_own_run_and_the_pool_sweep_goes_on(tmp_path):
    runs = planned(runs=4)  # seeds 10..13 at two lambdas: 8 runs, 4 in flight on 2 workers
    result = sweep(tmp_path, runs, workers=2, crash_seeds=(11,))
    failed = [(row["lambda"], row["seed"]) for row in result.rows if row["status"] == "failed"]
    assert failed == [(0.0, 11), (2.5, 11)]
    assert all(
        row["error"].startswith("worker died: BrokenProcessPool") for row in result.rows if row["status"] == "failed"
    )
    for row in result.rows:
        if row["status"] == "ok":
            assert row["score"] == sweep_fakes.expected_metrics(row["seed"], row["lambda"])["score"]
    assert len(read_results(tmp_path / "results.csv")) == 8


def test_the_recording_hook_runs_in_the_worker_for_every_run_and_its_failure_fails_the_run(tmp_path):
    runs = planned(runs=2, lambdas=(0.0,))
    episode = partial(sweep_fakes.fake_episode, tmp_path / "calls.txt")
    run_sweep(
        episode,
        runs,
        tmp_path / "a.csv",
        sweep_fakes.METRIC_COLUMNS,
        workers=2,
        record_run=partial(sweep_fakes.recording_hook, tmp_path),
    )
    for run in runs:
        score = sweep_fakes.expected_metrics(run.seed, 0.0)["score"]
        assert (tmp_path / f"run_{run.seed}.txt").read_text() == f"{score!r} {run.seed}"
    result = run_sweep(
        episode, runs, tmp_path / "b.csv", sweep_fakes.METRIC_COLUMNS, record_run=sweep_fakes.failing_recording_hook
    )
    assert [row["status"] for row in result.rows] == ["failed", "failed"]
    assert result.rows[0]["error"].startswith("OSError: disk full while recording")


def test_keep_log_chooses_which_logs_come_back_and_kept_logs_recomputes_skipped_ones(tmp_path):
    runs = planned(runs=2)
    result = sweep(tmp_path, runs, keep_log=lambda run: run.seed == 11)
    assert list(result.logs) == [run for run in runs if run.seed == 11]
    episode = partial(sweep_fakes.fake_episode, tmp_path / "calls.txt")
    resumed = sweep(tmp_path, runs)
    assert resumed.logs == {} and resumed.skipped == 4
    logs = kept_logs(episode, resumed, runs, first_run_of_variant)
    assert logs == {run: {"seed": run.seed} for run in runs if run.run_index == 0}


def test_duplicate_runs_and_bad_runs_are_rejected_naming_the_field(tmp_path):
    run = Run("fake", "mppi", 1.0, 3, 0)
    with pytest.raises(ValueError, match="same"):
        sweep(tmp_path, [run, Run("fake", "mppi", 1.0, 3, 1)])
    with pytest.raises(ValueError, match="predictability_weight"):
        Run("fake", "mppi", -1.0, 3, 0)
    with pytest.raises(ValueError, match="seed"):
        Run("fake", "mppi", 1.0, 2.5, 0)
    with pytest.raises(ValueError, match="run_index"):
        Run("fake", "mppi", 1.0, 3, -1)
    with pytest.raises(ValueError, match="scenario"):
        Run("", "mppi", 1.0, 3, 0)
    with pytest.raises(ValueError, match="workers"):
        sweep(tmp_path, [run], workers=0)
    assert run.key() == ("fake", "mppi", 1.0, 3, "fixed")
