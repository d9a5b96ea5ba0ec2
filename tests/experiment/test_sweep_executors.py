"""The Dask path against a local cluster, an unreachable scheduler, and the real single-agent episode
on every executor: the oracle is the in-process sweep of the same runs."""

import math
import socket
import threading
from functools import partial

import dask
import distributed
import pytest
import sweep_fakes  # noqa: E402

from pa_compare.experiment.executors import DaskSweepExecutor  # noqa: E402
from pa_compare.experiment.sweep import RunTask, plan_runs, run_sweep  # noqa: E402
from pa_compare.families.single_agent.episode import METRIC_COLUMNS, SCENARIO_NAME, single_agent_episode  # noqa: E402
from pa_compare.families.single_agent.metrics import WALL_CLOCK_METRICS  # noqa: E402
from pa_compare.families.single_agent.scenario import SingleAgentScenario  # noqa: E402
from pa_compare.planning.interface import ProblemKind  # noqa: E402


def behaviour(rows, wall_clock):
    return [
        {
            key: ("nan" if isinstance(value, float) and math.isnan(value) else value)
            for key, value in row.items()
            if key not in wall_clock
        }
        for row in rows
    ]


def fake_sweep(tmp_path, name, **options):
    runs = plan_runs("fake", ["mppi"], [0.0, 2.5], runs=3, seed=10, kind=ProblemKind.UNICYCLE_SINGLE)
    episode = partial(sweep_fakes.fake_episode, tmp_path / f"{name}-calls.txt", fail_seeds={11})
    return run_sweep(episode, runs, tmp_path / f"{name}.csv", sweep_fakes.METRIC_COLUMNS, **options)


def test_a_dask_cluster_gives_the_same_rows_failures_and_logs_as_in_process(tmp_path):
    serial = fake_sweep(tmp_path, "serial")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster:
        on_dask = fake_sweep(tmp_path, "dask", dask_address=cluster.scheduler_address)
        resumed = fake_sweep(tmp_path, "dask", dask_address=cluster.scheduler_address)
    wall = sweep_fakes.WALL_CLOCK_COLUMNS
    assert behaviour(on_dask.rows, wall) == behaviour(serial.rows, wall)
    assert on_dask.failed == serial.failed == 2
    assert on_dask.logs == serial.logs and list(on_dask.logs) == list(serial.logs)
    assert resumed.skipped == 4  # failed runs retried, nothing else
    assert len(sweep_fakes.calls(tmp_path / "dask-calls.txt")) == 6 + 2


def free_port():
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_an_unreachable_dask_address_is_a_clear_error_before_any_run(tmp_path, monkeypatch):
    address = f"tcp://127.0.0.1:{free_port()}"
    timeouts = []
    real_client = distributed.Client

    def client(*args, **kwargs):
        timeouts.append(kwargs.get("timeout"))
        return real_client(*args, **kwargs)

    monkeypatch.setattr(distributed, "Client", client)
    with pytest.raises(ConnectionError, match=f"cannot connect to the Dask scheduler at '{address}' within 1 s"):
        fake_sweep(tmp_path, "x", dask_address=address, dask_connect_timeout_s=1.0)
    assert timeouts == [1.0]  # the connection attempt is bounded by the configured timeout, not Dask's default
    assert sweep_fakes.calls(tmp_path / "x-calls.txt") == []


def test_a_scheduler_without_workers_is_an_error_not_a_hang(tmp_path):
    with distributed.LocalCluster(n_workers=0, processes=False, dashboard_address=None) as cluster:
        with pytest.raises(ConnectionError, match="has no workers"):
            fake_sweep(tmp_path, "x", dask_address=cluster.scheduler_address, dask_connect_timeout_s=1.0)
    assert sweep_fakes.calls(tmp_path / "x-calls.txt") == []


def test_workers_and_a_dask_address_together_are_rejected(tmp_path):
    with pytest.raises(ValueError, match="workers"):
        fake_sweep(tmp_path, "x", workers=2, dask_address="tcp://127.0.0.1:1")


def test_the_single_agent_episode_gives_the_same_rows_on_every_executor(tmp_path):
    """Same configuration and seed, same numbers: in process, on a spawn pool, on Dask worker processes."""
    scenario = SingleAgentScenario(max_time_s=1.0)
    # One seed per lambda: two runs, so each pool and Dask worker process gets work; the lambdas differ.
    runs = plan_runs(SCENARIO_NAME, ["mppi"], [0.0, 10.0], runs=1, seed=3, kind=ProblemKind.UNICYCLE_SINGLE)
    episode = partial(single_agent_episode, scenario)

    def sweep(name, **options):
        return run_sweep(episode, runs, tmp_path / f"{name}.csv", METRIC_COLUMNS, **options)

    serial = sweep("serial")
    pooled = sweep("pool", workers=2)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        on_dask = sweep("dask", dask_address=cluster.scheduler_address, dask_connect_timeout_s=30.0)
    expected = behaviour(serial.rows, WALL_CLOCK_METRICS)
    assert all(row["status"] == "ok" for row in serial.rows)
    assert behaviour(pooled.rows, WALL_CLOCK_METRICS) == expected
    assert behaviour(on_dask.rows, WALL_CLOCK_METRICS) == expected
    for other in (pooled, on_dask):
        assert list(other.logs) == list(serial.logs)
        for run, log in serial.logs.items():
            assert (other.logs[run].states == log.states).all()


def crash_sweep(tmp_path, runs, allowed_failures):
    """A sweep of ``runs`` fake runs from seed 10 on one single-thread Dask worker process; seed 11
    kills its worker (the crash must take a process down). Returns the result and the calls per seed."""
    planned = plan_runs("fake", ["mppi"], [0.0], runs=runs, seed=10, kind=ProblemKind.UNICYCLE_SINGLE)
    episode = partial(sweep_fakes.fake_episode, tmp_path / "calls.txt", crash_seeds={11})
    with (
        dask.config.set({"distributed.scheduler.allowed-failures": allowed_failures}),
        distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
    ):
        result = run_sweep(
            episode, planned, tmp_path / "r.csv", sweep_fakes.METRIC_COLUMNS, dask_address=cluster.scheduler_address
        )
        # The last death leaves the nanny restarting its worker; closing the cluster in the middle
        # of that restart is a Dask teardown race, so let the worker come back first.
        with distributed.Client(cluster.scheduler_address, set_as_default=False) as client:
            client.wait_for_workers(1, timeout=60)
    seeds = [int(line.split(",")[2]) for line in sweep_fakes.calls(tmp_path / "calls.txt")]
    return result, {seed: seeds.count(seed) for seed in sorted(set(seeds))}


def test_a_run_that_kills_its_dask_worker_becomes_a_failed_row(tmp_path):
    # One worker and one retry (Dask's default is 3). Seed 11 kills its worker; the run is pinned to
    # that worker, so Dask cannot retry it elsewhere and the executor sees its worker leave: it
    # re-runs the run alone, which kills the new worker too, and fails it; the others finish. Before
    # runs were pinned and results released, this setting sometimes never ended (a finished run's
    # result lost with the dying worker while being fetched).
    result, calls = crash_sweep(tmp_path, runs=3, allowed_failures=1)
    assert [(row["seed"], row["status"]) for row in result.rows] == [(10, "ok"), (11, "failed"), (12, "ok")]
    error = result.rows[1]["error"]
    assert error.startswith("worker died: DaskWorkerLost: the Dask worker tcp://"), error
    assert error.endswith("running this run left the cluster"), error
    assert calls == {10: 1, 11: 2, 12: 1}  # in the sweep, then alone; nothing else twice


def test_a_worker_death_never_recomputes_a_finished_run(tmp_path):
    # Oracle: the calls file counts executions across processes. Dask keeps a result on its worker
    # until the client releases it and recomputes it if the worker dies first; every run that
    # finished before (10) or after (12..14) the crashing one must have executed exactly once.
    # No retry: Dask itself gives up on seed 11 with KilledWorker, in the sweep and when run alone.
    result, calls = crash_sweep(tmp_path, runs=5, allowed_failures=0)
    assert [row["seed"] for row in result.rows] == [10, 11, 12, 13, 14]
    assert [row["status"] for row in result.rows] == ["ok", "failed", "ok", "ok", "ok"]
    assert result.rows[1]["error"].startswith("worker died: KilledWorker")
    assert calls == {10: 1, 11: 2, 12: 1, 13: 1, 14: 1}


def test_a_cluster_that_loses_all_its_workers_fails_the_remaining_runs_instead_of_hanging(tmp_path):
    # Seed 10 waits at its gate on the only worker; then the worker leaves for good. Dask would keep
    # the runs waiting for a worker forever; the executor gives each remaining run a failed row.
    planned = plan_runs("fake", ["mppi"], [0.0], runs=3, seed=10, kind=ProblemKind.UNICYCLE_SINGLE)
    gate = tmp_path / "gate"
    gate.mkdir()
    episode = partial(sweep_fakes.fake_episode, tmp_path / "calls.txt", slow_seeds={10}, marker_dir=gate)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        executor = DaskSweepExecutor(cluster.scheduler_address, connect_timeout_s=30.0, lost_run_timeout_s=2.0)
        outcomes = executor.outcomes(RunTask(episode), [(run, False) for run in planned])

        def remove_the_worker():
            sweep_fakes.wait_for_file(gate / "started_10")
            cluster.scale(0)

        remover = threading.Thread(target=remove_the_worker)
        remover.start()
        try:
            errors = {outcome.run.seed: outcome.error for outcome in outcomes}
        finally:
            remover.join()
            (gate / "open_10").write_text("")
    assert sorted(errors) == [10, 11, 12]
    for error in errors.values():
        assert error.startswith("worker died: DaskRunLost: the Dask cluster at ")
        assert "has had no workers for more than 2 s" in error
    assert sweep_fakes.calls(tmp_path / "calls.txt") == ["mppi,0.0,10"]  # 11 and 12 never started


@pytest.mark.parametrize("field", ["connect_timeout_s", "lost_run_timeout_s", "poll_s"])
def test_a_non_positive_dask_timeout_is_rejected_before_connecting(field, monkeypatch):
    def no_connection(*args, **kwargs):
        raise AssertionError("connected before checking the arguments")

    monkeypatch.setattr(distributed, "Client", no_connection)
    with pytest.raises(ValueError, match=field):
        DaskSweepExecutor("tcp://127.0.0.1:1", **{field: 0.0})
