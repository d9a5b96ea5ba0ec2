"""The command line end to end on a small sweep, its usage errors, and an interrupted sweep."""

import csv

import pytest

from pa_compare import cli, sweep
from pa_compare.metrics import SINGLE_AGENT_METRICS
from pa_compare.results import read_results
from pa_compare.scenarios.single_agent import SingleAgentScenario


def test_list_names_scenarios_and_planners(capsys):
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    assert "single-agent" in out and "mppi" in out


@pytest.mark.parametrize(
    "argv, message",
    [(["run", "no-such-scenario"], "valid scenarios: single-agent"),
     (["run", "single-agent", "--planners", "mppi,nope"], "valid planners: casadi_mpc, convex_qp, legibility, legibility_mpc, mppi")],
)
def test_unknown_names_exit_2_and_list_the_valid_ones(argv, message, capsys):
    assert cli.main(argv) == 2
    assert message in capsys.readouterr().err


def test_bad_lambda_is_a_usage_error(tmp_path, capsys):
    assert cli.main(["run", "single-agent", "--lambdas", "-1", "--out", str(tmp_path)]) == 2
    assert "lambdas" in capsys.readouterr().err


def test_run_writes_table_summary_and_figure(tmp_path, capsys):
    code = cli.main(["run", "single-agent", "--lambdas", "0,40", "--runs", "2", "--seed", "5",
                     "--out", str(tmp_path), "--no-record"])
    assert code == 0
    rows = read_results(tmp_path / "results.csv")
    with (tmp_path / "results.csv").open() as handle:
        header = next(csv.reader(handle))
    assert header == ["scenario", "planner", "lambda", "seed", *SINGLE_AGENT_METRICS]
    assert [(row["lambda"], row["seed"]) for row in rows] == [(0.0, 5.0), (0.0, 6.0), (40.0, 5.0), (40.0, 6.0)]
    assert [row["reached_goal"] for row in rows] == [1.0, 1.0, 0.0, 0.0]
    summary = (tmp_path / "summary.md").read_text()
    assert "| mppi | 0 | 2 |" in summary and "| mppi | 40 | 2 |" in summary
    assert (tmp_path / "single-agent.png").stat().st_size > 10_000
    assert not (tmp_path / "single-agent.rrd").exists()
    assert "| planner | lambda |" in capsys.readouterr().out


def test_an_interrupted_sweep_keeps_every_finished_run(tmp_path, monkeypatch):
    real_run_episode = sweep.run_episode
    calls = []

    def interrupted_on_the_third_run(scenario, run):
        calls.append(run)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real_run_episode(scenario, run)

    monkeypatch.setattr(sweep, "run_episode", interrupted_on_the_third_run)
    runs = sweep.plan_runs(["mppi"], [0.0, 5.0], runs=2, seed=0)
    result = sweep.run_sweep(SingleAgentScenario(max_time_s=2.0), runs, tmp_path / "results.csv")
    assert result.interrupted
    rows = read_results(tmp_path / "results.csv")
    assert [(row["lambda"], row["seed"]) for row in rows] == [(0.0, 0.0), (0.0, 1.0)]
    assert len(result.rows) == 2


def test_kl_method_flag_changes_the_surrogate(tmp_path):
    code = cli.main(["run", "single-agent", "--lambdas", "10", "--kl-method", "variational",
                     "--out", str(tmp_path), "--no-record"])
    assert code == 0
    assert "KL variational" in (tmp_path / "summary.md").read_text()
    weighted = tmp_path / "weighted"
    assert cli.main(["run", "single-agent", "--lambdas", "10", "--out", str(weighted), "--no-record"]) == 0
    rows = read_results(tmp_path / "results.csv"), read_results(weighted / "results.csv")
    assert rows[0][0]["t_belief_0p5_s"] != rows[1][0]["t_belief_0p5_s"]
