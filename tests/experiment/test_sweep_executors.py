"""The Dask path against a local cluster, an unreachable scheduler, and the real single-agent episode
on every executor: the oracle is the in-process sweep of the same runs."""

import math
import socket
from functools import partial

import dask
import distributed
import pytest
import sweep_fakes  # noqa: E402

from pa_compare.experiment.sweep import plan_runs, run_sweep  # noqa: E402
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


def test_a_run_that_kills_its_dask_worker_becomes_a_failed_row(tmp_path):
    runs = plan_runs("fake", ["mppi"], [0.0], runs=3, seed=10, kind=ProblemKind.UNICYCLE_SINGLE)
    episode = partial(sweep_fakes.fake_episode, tmp_path / "calls.txt", crash_seeds={11})
    # Worker processes (the crash must take a process down). Dask gives up on the first death
    # (allowed-failures 0, its default is 3) with KilledWorker for every run that was on the worker; the
    # executor re-runs each of them alone, and only the run that kills its worker again fails: that run
    # fails, the others finish. The executor sees the same KilledWorker after any number of retries,
    # and every retry costs a worker restart. Two workers, so that a restart never leaves the cluster
    # without one. With one worker or one retry, the sweep sometimes never ended on a loaded 2-core
    # machine (Dask 2026.8 waiting for a finished run's result lost with a restarted worker).
    with (
        dask.config.set({"distributed.scheduler.allowed-failures": 0}),
        distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
    ):
        result = run_sweep(
            episode, runs, tmp_path / "r.csv", sweep_fakes.METRIC_COLUMNS, dask_address=cluster.scheduler_address
        )
    assert [(row["seed"], row["status"]) for row in result.rows] == [(10, "ok"), (11, "failed"), (12, "ok")]
    assert result.rows[1]["error"].startswith("worker died: KilledWorker")
