"""The progress display: exact line format, the time-left formula, and the events of a real sweep."""

import io
from functools import partial

import pytest
import sweep_fakes

from pa_compare.experiment.progress import ProgressPrinter, SweepProgress, estimate_time_left_s, format_duration
from pa_compare.experiment.sweep import Run, plan_runs, run_sweep
from pa_compare.planning.interface import ProblemKind


@pytest.mark.parametrize(
    "seconds, text",
    [(0.4, "0:00"), (59.6, "1:00"), (61, "1:01"), (3600 + 62, "1:01:02"), (float("nan"), "?"), (float("inf"), "?")],
)
def test_durations_are_minutes_and_seconds(seconds, text):
    assert format_duration(seconds) == text


def test_time_left_is_remaining_runs_times_the_mean_run_time_shared_by_the_workers():
    assert estimate_time_left_s(10, 3.0, 2) == 15.0
    assert estimate_time_left_s(0, 3.0, 4) == 0.0
    assert estimate_time_left_s(5, 2.0, 0) == 10.0  # never divides by zero


def test_the_printer_writes_one_line_per_run_with_done_failures_elapsed_and_time_left():
    stream = io.StringIO()
    printer = ProgressPrinter(stream, describe=lambda row: f"score {row['score']:.1f}")
    printer.started(total=14, skipped=3, worker_count=2, where="on 2 worker processes")
    run = Run("fake", "mppi", 2.5, 11, 1)
    printer.finished(SweepProgress(4, 14, 0, run, {"status": "ok", "score": 1.25}, 4.21, 12.0, 30.4))
    printer.finished(SweepProgress(5, 14, 1, run, {"status": "failed", "error": "ValueError: x"}, 0.1, 13.0, 27.0))
    assert stream.getvalue().splitlines() == [
        "sweep: 14 runs, 3 already finished in the results table; running 11 on 2 worker processes",
        "[ 4/14] ok     mppi lambda=2.5 seed=11 (4.2 s) score 1.2 | 0 failed | elapsed 0:12 | left ~0:30",
        "[ 5/14] failed mppi lambda=2.5 seed=11 (0.1 s): ValueError: x | 1 failed | elapsed 0:13 | left ~0:27",
    ]


class Collect:
    def __init__(self):
        self.start, self.events = None, []

    def started(self, total, skipped, worker_count, where):
        self.start = (total, skipped, worker_count, where)

    def finished(self, progress):
        self.events.append(progress)


def test_a_resumed_sweep_reports_its_skipped_runs_and_counts_up_to_the_total(tmp_path):
    runs = plan_runs("fake", ["mppi"], [0.0], runs=4, seed=0, kind=ProblemKind.UNICYCLE_SINGLE)
    episode = partial(sweep_fakes.fake_episode, tmp_path / "calls.txt", fail_seeds={3})
    run_sweep(episode, runs[:1], tmp_path / "r.csv", sweep_fakes.METRIC_COLUMNS)
    collect = Collect()
    run_sweep(episode, runs, tmp_path / "r.csv", sweep_fakes.METRIC_COLUMNS, progress=collect)
    assert collect.start == (4, 1, 1, "in this process")
    assert [event.done for event in collect.events] == [2, 3, 4]
    assert [event.failed for event in collect.events] == [0, 0, 1]
    assert [event.run for event in collect.events] == runs[1:]
    assert collect.events[-1].time_left_s == 0.0
    mean = sum(event.run_seconds for event in collect.events[:1]) / 1
    assert collect.events[0].time_left_s == pytest.approx(2 * mean)
    again = Collect()
    run_sweep(episode, runs[:3], tmp_path / "r.csv", sweep_fakes.METRIC_COLUMNS, progress=again)
    assert again.start == (3, 3, 0, "") and again.events == []


def test_a_sweep_with_nothing_left_to_run_says_so():
    stream = io.StringIO()
    ProgressPrinter(stream).started(total=7, skipped=7, worker_count=0, where="")
    assert stream.getvalue() == "sweep: 7 runs, all already finished in the results table; nothing to run\n"
