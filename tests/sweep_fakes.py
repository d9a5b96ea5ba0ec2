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
    """Metrics of ``expected_metrics`` and a small log; raises for ``fail_seeds``; for ``crash_seeds``
    kills its own process, as a segfault in native code would.

    ``slow_seeds`` and ``interrupt_seeds`` order themselves through files in ``marker_dir``, never
    through sleeps: a slow run leaves ``started_SEED`` (its pid) and waits for ``open_SEED``, then
    leaves ``finished_SEED``; an interrupting run waits until every slow run has started, then
    raises ``Interrupt``. Every wait gives up after ``GATE_TIMEOUT_S`` so a broken test fails
    instead of hanging."""
    _note_call(calls_file, run)
    if run.seed in crash_seeds:
        os._exit(3)
    if run.seed in fail_seeds:
        raise ValueError(f"the episode broke on seed {run.seed},\nwith a second line")
    if run.seed in interrupt_seeds:
        for seed in slow_seeds:
            wait_for_file(Path(marker_dir) / f"started_{seed}")
        raise Interrupt
    if run.seed in slow_seeds:
        write_atomically(Path(marker_dir) / f"started_{run.seed}", str(os.getpid()))
        wait_for_file(Path(marker_dir) / f"open_{run.seed}")
        (Path(marker_dir) / f"finished_{run.seed}").write_text("slow run finished")
    metrics = {**expected_metrics(run.seed, run.predictability_weight), "wall_s": time.perf_counter()}
    return metrics, {"seed": run.seed}


#: How long a gated fake waits for its gate before it gives up (a safety net, never an ordering).
GATE_TIMEOUT_S = 120.0


def wait_for_file(path: Path, timeout_s: float = GATE_TIMEOUT_S) -> None:
    """Block until ``path`` exists (another process creates it); TimeoutError after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not Path(path).exists():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{path} did not appear within {timeout_s:g} s")
        time.sleep(0.01)


def write_atomically(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that a reader sees the whole text or no file."""
    path = Path(path)
    temporary = path.with_name(path.name + f".{os.getpid()}.tmp")
    temporary.write_text(text)
    os.replace(temporary, path)


def wrong_metrics_episode(run):
    """Returns a metrics dict that lacks a column and has an extra one."""
    return {"score": 1.0, "extra": 2.0, "wall_s": 0.0}, None


def recording_hook(out_dir: Path, run, metrics, log) -> None:
    """A ``record_run`` that writes one small file per run, from inside the worker."""
    (Path(out_dir) / f"run_{run.seed}.txt").write_text(f"{metrics['score']!r} {log['seed']}")


def failing_recording_hook(run, metrics, log) -> None:
    raise OSError("disk full while recording")


# A sweep to kill: ``python -c "import sweep_fakes, sys; sys.exit(sweep_fakes.main(sys.argv[1:]))" ...``
# (with this folder on PYTHONPATH) runs a small fake sweep that the fault tests kill and run again.
# Runs listed in ``--block-seeds`` leave ``GATE/started_LAMBDA_SEED`` (the pid of the process that
# runs them) and wait for ``GATE/open``: in the episode, or with ``--block-in save`` in the middle of
# writing their recording. The same command runs again once the gate is open.

FAULT_LAMBDAS = (0.0, 2.5)


def gate_name(predictability_weight: float, seed: int) -> str:
    return f"started_{float(predictability_weight)}_{int(seed)}"


def _block(gate_dir: Path, run) -> None:
    write_atomically(Path(gate_dir) / gate_name(run.predictability_weight, run.seed), str(os.getpid()))
    wait_for_file(Path(gate_dir) / "open")


def gated_episode(gate_dir: Path, block_seeds, run):
    """``expected_metrics`` (plus a wall clock), after waiting at the gate for ``block_seeds``."""
    if run.seed in block_seeds:
        _block(gate_dir, run)
    metrics = {**expected_metrics(run.seed, run.predictability_weight), "wall_s": time.perf_counter()}
    return metrics, {"seed": run.seed}


def rrd_recording_hook(runs_dir: Path, gate_dir: Path | None, block_seeds, run, metrics, log) -> Path:
    """A real ``--record-all`` recorder: one small ``.rrd`` per run, saved by ``save_stream``.

    With a ``gate_dir``, runs in ``block_seeds`` first start writing ``*.partial.rrd`` (as a save
    does, without its footer yet) and wait at the gate there: a kill then leaves a truncated file.
    """
    import rerun as rr
    import rerun.blueprint as rrb

    from pa_compare.core.naming import run_recording_path
    from pa_compare.recording.stream import new_stream, save_stream

    path = run_recording_path(runs_dir, run.scenario, run.planner, run.predictability_weight, run.seed)

    def stream_of_run():
        stream = new_stream(path.stem)
        stream.set_time("step", sequence=0)
        stream.log("metrics/score", rr.Scalars(float(metrics["score"])))
        return stream

    if gate_dir is not None and run.seed in block_seeds:
        path.parent.mkdir(parents=True, exist_ok=True)
        half_saved = stream_of_run()
        half_saved.save(path.with_name(path.stem + ".partial.rrd"))
        half_saved.flush()
        _block(gate_dir, run)
        half_saved.disconnect()
    return save_stream(stream_of_run(), path, rrb.Blueprint())


def main(argv=None) -> int:
    """Run the fault tests' sweep; prints one line ``skipped=N failed=N interrupted=B rows=N``."""
    import argparse
    from functools import partial

    from pa_compare.experiment.sweep import plan_runs, run_sweep
    from pa_compare.planning.interface import ProblemKind

    parser = argparse.ArgumentParser()
    parser.add_argument("out", type=Path)
    parser.add_argument("--gate", type=Path, required=True)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--lambdas", default=",".join(map(str, FAULT_LAMBDAS)))
    parser.add_argument("--block-seeds", default="")
    parser.add_argument("--block-in", choices=("episode", "save"), default="episode")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--dask")
    parser.add_argument("--record-all", action="store_true")
    args = parser.parse_args(argv)
    blocked = frozenset(int(seed) for seed in args.block_seeds.split(",") if seed)
    lambdas = [float(value) for value in args.lambdas.split(",")]
    runs = plan_runs("fake", ["mppi"], lambdas, runs=args.runs, seed=10, kind=ProblemKind.UNICYCLE_SINGLE)
    in_episode = blocked if args.block_in == "episode" else frozenset()
    record_run = None
    if args.record_all:
        gate = args.gate if args.block_in == "save" else None
        record_run = partial(rrd_recording_hook, args.out / "runs", gate, blocked)
    result = run_sweep(
        partial(gated_episode, args.gate, in_episode),
        runs,
        args.out / "results.csv",
        METRIC_COLUMNS,
        workers=args.workers,
        dask_address=args.dask,
        record_run=record_run,
        dask_connect_timeout_s=30.0,
    )
    print(f"skipped={result.skipped} failed={result.failed} interrupted={result.interrupted} rows={len(result.rows)}")
    return 0
