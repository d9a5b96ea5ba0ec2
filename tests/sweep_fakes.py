"""Cheap, picklable episode functions for the sweep tests (importable by spawn and Dask workers).

Every call appends the run's key to ``calls_file``, which counts episode calls across processes.
The metrics are a pure function of the run (a seeded draw), plus a wall-clock column that is not.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

METRIC_COLUMNS = ("score", "flag", "wall_s")
WALL_CLOCK_COLUMNS = ("wall_s",)


class Interrupt(KeyboardInterrupt):
    """Stands for a Ctrl-C arriving while a given run executes."""


def expected_metrics(seed: int, predictability_weight: float) -> dict[str, object]:
    """The oracle: what ``fake_episode`` returns for a run, wall clock aside."""
    draw = np.random.default_rng(seed).normal()
    return {"score": float(draw + predictability_weight), "flag": bool(draw > 0)}


def _note_call(calls_file: Path, run) -> None:
    with Path(calls_file).open("a") as handle:
        handle.write(f"{run.planner},{run.predictability_weight},{run.seed}\n")


def calls(calls_file: Path) -> list[str]:
    path = Path(calls_file)
    return path.read_text().splitlines() if path.exists() else []


def fake_episode(
    calls_file: Path, run, fail_seeds=(), interrupt_seeds=(), slow_seeds=(), marker_dir=None, crash_seeds=()
):
    """Metrics of ``expected_metrics`` and a small log; raises for ``fail_seeds``, interrupts for
    ``interrupt_seeds``; for ``slow_seeds`` sleeps 30 s, then leaves a marker file in ``marker_dir``;
    for ``crash_seeds`` kills its own process, as a segfault in native code would."""
    _note_call(calls_file, run)
    if run.seed in crash_seeds:
        os._exit(3)
    if run.seed in fail_seeds:
        raise ValueError(f"the episode broke on seed {run.seed},\nwith a second line")
    if run.seed in interrupt_seeds:
        time.sleep(0.5)  # let the quick runs of the other workers finish first
        raise Interrupt
    if run.seed in slow_seeds:
        time.sleep(30.0)
        (Path(marker_dir) / f"finished_{run.seed}").write_text("slow run finished")
    metrics = {**expected_metrics(run.seed, run.predictability_weight), "wall_s": time.perf_counter()}
    return metrics, {"seed": run.seed}


def wrong_metrics_episode(run):
    """Returns a metrics dict that lacks a column and has an extra one."""
    return {"score": 1.0, "extra": 2.0, "wall_s": 0.0}, None


def recording_hook(out_dir: Path, run, metrics, log) -> None:
    """A ``record_run`` that writes one small file per run, from inside the worker."""
    (Path(out_dir) / f"run_{run.seed}.txt").write_text(f"{metrics['score']!r} {log['seed']}")


def failing_recording_hook(run, metrics, log) -> None:
    raise OSError("disk full while recording")
