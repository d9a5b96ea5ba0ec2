"""The sweep's progress display: one line per finished run, with runs done, failures and time left."""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol, TextIO


@dataclass(frozen=True)
class SweepProgress:
    """The state of a sweep after one more run finished.

    Attributes:
        done: finished runs, counting those skipped because an earlier invocation finished them.
        total: planned runs.
        failed: runs of this invocation that failed so far.
        run: the run that just finished (a ``pa_compare.experiment.sweep.Run``).
        row: its results row (status ``ok`` or ``failed``, ``error`` for a failure).
        run_seconds: its wall time inside the worker (s).
        elapsed_s: wall time since the sweep started (s).
        time_left_s: estimated wall time until every run is done (s), see ``estimate_time_left_s``.
    """

    done: int
    total: int
    failed: int
    run: Any
    row: Mapping[str, object]
    run_seconds: float
    elapsed_s: float
    time_left_s: float


def estimate_time_left_s(remaining_runs: int, mean_run_seconds: float, worker_count: int) -> float:
    """Remaining runs times the mean run time, shared by the workers that run at once (s)."""
    return remaining_runs * mean_run_seconds / max(worker_count, 1)


class ProgressReporter(Protocol):
    """What ``run_sweep`` tells about its progress."""

    def started(self, total: int, skipped: int, worker_count: int, where: str) -> None: ...

    def finished(self, progress: SweepProgress) -> None: ...


def format_duration(seconds: float) -> str:
    """``m:ss`` (or ``h:mm:ss`` from one hour on); ``?`` when unknown."""
    if not math.isfinite(seconds):
        return "?"
    whole = int(round(seconds))
    hours, rest = divmod(whole, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes}:{secs:02d}"


class ProgressPrinter:
    """Prints the progress to a text stream (stderr by default), one line per finished run.

    Example line::

        [ 3/14] ok     mppi lambda=2.5 seed=1 (4.2 s) reached in 21.4 s | 0 failed | elapsed 0:12 | left ~0:30

    Args:
        stream: where to print.
        describe: optional headline of an ``ok`` row, e.g. ``reached in 21.4 s``.
    """

    def __init__(
        self, stream: TextIO | None = None, describe: Callable[[Mapping[str, object]], str] | None = None
    ) -> None:
        self._stream = stream
        self._describe = describe

    def started(self, total: int, skipped: int, worker_count: int, where: str) -> None:
        resumed = f", {skipped} already finished in the results table" if skipped else ""
        if skipped == total:
            self._print(f"sweep: {total} runs, all already finished in the results table; nothing to run")
            return
        self._print(f"sweep: {total} runs{resumed}; running {total - skipped} {where}")

    def finished(self, progress: SweepProgress) -> None:
        run, row = progress.run, progress.row
        width = len(str(progress.total))
        status = str(row.get("status", "ok"))
        if status == "ok":
            detail = f" {self._describe(row)}" if self._describe is not None else ""
        else:
            detail = f": {row.get('error', '')}"
        self._print(
            f"[{progress.done:>{width}}/{progress.total}] {status:<6} {run.planner} "
            f"lambda={run.predictability_weight:g} seed={run.seed} ({progress.run_seconds:.1f} s){detail}"
            f" | {progress.failed} failed | elapsed {format_duration(progress.elapsed_s)}"
            f" | left ~{format_duration(progress.time_left_s)}"
        )

    def _print(self, line: str) -> None:
        print(line, file=self._stream if self._stream is not None else sys.stderr, flush=True)
