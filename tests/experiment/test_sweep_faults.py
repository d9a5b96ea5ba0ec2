"""Faults in sweeps lose nothing: a killed sweep process, a killed pool worker, a lost Dask worker, a
full disk. After running the same command again every planned run has exactly one row, ``ok``, with
the metrics its seed gives (``sweep_fakes.expected_metrics``), every line of ``results.csv`` has the
header's column count, and every recording in ``runs/`` passes ``rerun rrd verify``.

The sweeps run in a subprocess (``sweep_fakes.main``). Blocked runs write the pid of the process
running them to a file and wait at a file gate, so every kill lands at a known point, mid-run,
without sleeping for the ordering.
"""

import collections
import csv
import errno
import os
import signal
import subprocess
import sys
import time
from functools import partial
from pathlib import Path

import psutil
import pytest
import sweep_fakes

from pa_compare.core.naming import run_recording_path
from pa_compare.experiment.results import result_columns
from pa_compare.experiment.sweep import plan_runs, run_sweep
from pa_compare.planning.interface import ProblemKind

COLUMNS = result_columns(sweep_fakes.METRIC_COLUMNS)
TESTS = Path(sweep_fakes.__file__).resolve().parent
RERUN = Path(sys.executable).with_name("rerun")
#: Safety nets against a hang; no test waits for them to pass, each waits for a condition.
DEADLINE_S = 60.0


def planned(runs=3, lambdas=sweep_fakes.FAULT_LAMBDAS):
    return plan_runs("fake", ["mppi"], list(lambdas), runs=runs, seed=10, kind=ProblemKind.UNICYCLE_SINGLE)


def sweep_command(tmp_path, *options):
    program = "import sys, sweep_fakes; sys.exit(sweep_fakes.main(sys.argv[1:]))"
    return [sys.executable, "-c", program, str(tmp_path / "out"), "--gate", str(tmp_path / "gate"), *options]


def start(command):
    (Path(command[command.index("--gate") + 1])).mkdir(exist_ok=True)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    # A session of its own: the whole process group can be killed, and nothing of it outlives the test.
    return subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, start_new_session=True
    )


def finish(process):
    stdout, stderr = process.communicate(timeout=120)
    assert process.returncode == 0, stderr
    return stdout.strip().splitlines()[-1]


def kill_group(process):
    try:
        os.killpg(process.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    process.wait(timeout=30)


def wait_until(condition, what, process=None):
    """Poll ``condition`` until true; fail if ``process`` ends first or nothing happens for a minute."""
    deadline = time.monotonic() + DEADLINE_S
    while not condition():
        if process is not None and process.poll() is not None:
            pytest.fail(f"the sweep ended before {what}: {process.communicate()}")
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting until {what}")
        time.sleep(0.01)


def blocked_pid(tmp_path, predictability_weight, seed):
    return int((tmp_path / "gate" / sweep_fakes.gate_name(predictability_weight, seed)).read_text())


def started(tmp_path, predictability_weight, seed):
    return (tmp_path / "gate" / sweep_fakes.gate_name(predictability_weight, seed)).exists()


def is_dead(pid):
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def data_lines(path):
    return len(path.read_text().splitlines()) - 1 if path.exists() else 0


def open_gate(tmp_path):
    (tmp_path / "gate" / "open").write_text("")


def check_table(path, runs):
    """Every planned run exactly once, ``ok``, with its seed's metrics; every line complete."""
    text = path.read_text()
    assert text.endswith("\n")
    lines = list(csv.reader(text.splitlines()))
    assert tuple(lines[0]) == COLUMNS
    assert all(len(cells) == len(COLUMNS) for cells in lines[1:]), lines
    rows = [dict(zip(COLUMNS, cells)) for cells in lines[1:]]
    keys = collections.Counter(
        (row["scenario"], row["planner"], float(row["lambda"]), int(row["seed"]), row["predictability"]) for row in rows
    )
    assert keys == collections.Counter(run.key() for run in runs)
    assert {row["status"] for row in rows} == {"ok"}
    for row in rows:
        expected = sweep_fakes.expected_metrics(int(row["seed"]), float(row["lambda"]))
        assert float(row["score"]) == expected["score"]


def check_recordings(runs_dir, runs):
    """One recording per planned run, none left half-written, all valid for ``rerun rrd verify``."""
    expected = {run_recording_path(runs_dir, r.scenario, r.planner, r.predictability_weight, r.seed) for r in runs}
    assert set(runs_dir.iterdir()) == expected
    verify = subprocess.run([str(RERUN), "rrd", "verify", *map(str, sorted(expected))], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr


@pytest.mark.parametrize("target", ["sweep process", "process group"])
def test_a_sigkilled_sweep_loses_nothing_and_its_workers_stop(tmp_path, target):
    runs = planned()  # seeds 10..12 at two lambdas; both seed-12 runs block in the middle of their save
    command = sweep_command(tmp_path, "--workers", "2", "--record-all", "--block-seeds", "12", "--block-in", "save")
    results = tmp_path / "out" / "results.csv"
    process = start(command)
    try:
        # Both workers hold a half-written recording and the four other rows are in the table.
        wait_until(
            lambda: started(tmp_path, 0.0, 12) and started(tmp_path, 2.5, 12) and data_lines(results) == 4,
            "both workers were blocked mid-save",
            process,
        )
        workers = [blocked_pid(tmp_path, 0.0, 12), blocked_pid(tmp_path, 2.5, 12)]
        if target == "sweep process":
            os.kill(process.pid, signal.SIGKILL)  # the workers are not told
        else:
            os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=30)
        # Orphaned workers end too: none goes on writing next to the resumed sweep.
        wait_until(lambda: all(is_dead(pid) for pid in workers), "the workers of the killed sweep ended")
    finally:
        kill_group(process)
    half_written = sorted((tmp_path / "out" / "runs").glob("*.partial.rrd"))
    assert [path.name for path in half_written] == [
        "fake_mppi_lambda_0_seed_12.partial.rrd",
        "fake_mppi_lambda_2p5_seed_12.partial.rrd",
    ]
    assert subprocess.run([str(RERUN), "rrd", "verify", str(half_written[0])], capture_output=True).returncode != 0
    # A kill in the middle of appending a row leaves at most a partial last line: add one.
    with results.open("a") as handle:
        handle.write("fake,mppi,0.0,12,2,ok,0.12")
    open_gate(tmp_path)
    assert finish(start(command)) == "skipped=4 failed=0 interrupted=False rows=6"
    check_table(results, runs)
    check_recordings(tmp_path / "out" / "runs", runs)


def test_a_pool_worker_killed_mid_run_is_run_again_and_the_sweep_completes(tmp_path):
    runs = planned(runs=4, lambdas=(0.0,))  # seeds 10..13; seed 11 blocks mid-save
    command = sweep_command(
        tmp_path, "--workers", "2", "--runs", "4", "--lambdas", "0", "--record-all", "--block-seeds", "11",
        "--block-in", "save",
    )  # fmt: skip
    process = start(command)
    try:
        wait_until(lambda: started(tmp_path, 0.0, 11), "seed 11 was blocked mid-save", process)
        worker = blocked_pid(tmp_path, 0.0, 11)
        os.kill(worker, signal.SIGKILL)
        wait_until(lambda: is_dead(worker), "the killed worker ended")
        open_gate(tmp_path)  # the run of the killed worker may finish now, wherever it runs again
        summary = finish(process)
    finally:
        kill_group(process)
    # The pool re-runs the runs of a broken pool one at a time: the killed run finishes as well.
    assert summary == "skipped=0 failed=0 interrupted=False rows=4"
    assert finish(start(command)) == "skipped=4 failed=0 interrupted=False rows=4"
    check_table(tmp_path / "out" / "results.csv", runs)
    check_recordings(tmp_path / "out" / "runs", runs)


def test_a_lost_dask_worker_loses_no_run(tmp_path):
    import distributed

    runs = planned(runs=4, lambdas=(0.0,))
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        command = sweep_command(
            tmp_path, "--dask", cluster.scheduler_address, "--runs", "4", "--lambdas", "0", "--record-all",
            "--block-seeds", "11",
        )  # fmt: skip
        process = start(command)
        try:
            wait_until(lambda: started(tmp_path, 0.0, 11), "seed 11 was blocked on a Dask worker", process)
            worker = blocked_pid(tmp_path, 0.0, 11)
            assert worker != process.pid  # it runs in a worker process of the cluster
            os.kill(worker, signal.SIGKILL)
            wait_until(lambda: is_dead(worker), "the killed Dask worker ended")
            open_gate(tmp_path)
            summary = finish(process)
        finally:
            kill_group(process)
        # Dask runs the lost worker's tasks again on a live worker.
        assert summary == "skipped=0 failed=0 interrupted=False rows=4"
        assert finish(start(command)) == "skipped=4 failed=0 interrupted=False rows=4"
    check_table(tmp_path / "out" / "results.csv", runs)
    check_recordings(tmp_path / "out" / "runs", runs)


class FullDisk:
    """``os.write`` on a disk that fills up while ``results.csv`` is written: the first
    ``complete_writes`` writes to that file succeed, the next one is cut short, later ones fail."""

    def __init__(self, path, complete_writes, real_write=os.write):
        self.path = str(Path(path).resolve())
        self.complete_writes = complete_writes
        self.writes = 0
        self._write = real_write

    def __call__(self, fd, data):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            target = None
        if target != self.path:
            return self._write(fd, data)
        self.writes += 1
        if self.writes <= self.complete_writes:
            return self._write(fd, data)
        if self.writes == self.complete_writes + 1:
            return self._write(fd, bytes(data)[: len(data) // 2])
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


@pytest.mark.parametrize("workers", [1, 2])
def test_a_full_disk_while_writing_results_is_a_clear_error_and_a_rerun_completes_the_table(
    tmp_path, monkeypatch, workers
):
    runs = planned()
    path = tmp_path / "results.csv"
    episode = partial(sweep_fakes.fake_episode, tmp_path / "calls.txt")
    disk = FullDisk(path, complete_writes=3)  # the header and two rows fit
    monkeypatch.setattr(os, "write", disk)
    with pytest.raises(OSError) as raised:
        run_sweep(episode, runs, path, sweep_fakes.METRIC_COLUMNS, workers=workers)
    monkeypatch.undo()
    assert raised.value.errno == errno.ENOSPC
    message = str(raised.value)
    assert str(path) in message and "No space left on device" in message and "run the same command again" in message
    assert disk.writes == 5  # the short write, the rest of it failing, and the sweep stopped there
    # Only complete rows: the half-written row was cut back at once.
    lines = path.read_text().splitlines(keepends=True)
    assert len(lines) == 3 and all(line.endswith("\n") for line in lines)
    assert all(len(cells) == len(COLUMNS) for cells in csv.reader(lines))
    result = run_sweep(episode, runs, path, sweep_fakes.METRIC_COLUMNS, workers=workers)
    assert result.skipped == 2 and result.failed == 0
    check_table(path, runs)
