"""The command line end to end on a small sweep, its usage errors, and an interrupted sweep."""

import csv

import pytest
from rerun.chunk import RrdReader

from pa_compare import cli
from pa_compare.experiment.results import read_results, result_columns
from pa_compare.families.single_agent import experiment as experiments
from pa_compare.families.single_agent.metrics import SINGLE_AGENT_METRICS


def test_list_names_scenarios_and_planners(capsys):
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    assert "single-agent" in out and "mppi" in out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["run", "no-such-scenario"], "valid scenarios: single-agent"),
        (
            ["run", "single-agent", "--planners", "mppi,nope"],
            "valid planners: casadi_mpc, convex_qp, legibility, legibility_mpc, mppi",
        ),
    ],
)
def test_unknown_names_exit_2_and_list_the_valid_ones(argv, message, capsys):
    assert cli.main(argv) == 2
    assert message in capsys.readouterr().err


def test_bad_lambda_is_a_usage_error(tmp_path, capsys):
    assert cli.main(["run", "single-agent", "--lambdas", "-1", "--out", str(tmp_path)]) == 2
    assert "lambdas" in capsys.readouterr().err


def test_run_writes_table_summary_and_figure(tmp_path, capsys):
    code = cli.main(
        [
            "run",
            "single-agent",
            "--lambdas",
            "0,40",
            "--runs",
            "2",
            "--seed",
            "5",
            "--out",
            str(tmp_path),
            "--no-record",
        ]
    )
    assert code == 0
    rows = read_results(tmp_path / "results.csv")
    with (tmp_path / "results.csv").open() as handle:
        header = next(csv.reader(handle))
    assert header == list(result_columns(SINGLE_AGENT_METRICS))
    assert header[:7] == ["scenario", "planner", "lambda", "predictability", "seed", "run_index", "status"]
    assert [(row["lambda"], row["seed"]) for row in rows] == [(0.0, 5.0), (0.0, 6.0), (40.0, 5.0), (40.0, 6.0)]
    assert [row["reached_goal"] for row in rows] == [1.0, 1.0, 0.0, 0.0]
    summary = (tmp_path / "summary.md").read_text()
    assert "| mppi | 0 | 2 |" in summary and "| mppi | 40 | 2 |" in summary
    assert (tmp_path / "single-agent.png").stat().st_size > 10_000
    assert not (tmp_path / "single-agent.rrd").exists()
    assert "| planner | lambda |" in capsys.readouterr().out


def test_an_interrupted_sweep_keeps_every_finished_run(tmp_path, monkeypatch, capsys):
    real_episode = experiments.single_agent_episode
    calls = []

    def interrupted_on_the_third_run(scenario, run):
        calls.append(run)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real_episode(scenario, run)

    monkeypatch.setattr(experiments, "single_agent_episode", interrupted_on_the_third_run)
    code = cli.main(
        [
            "run",
            "single-agent",
            "--lambdas",
            "0,5",
            "--runs",
            "2",
            "--out",
            str(tmp_path),
            "--no-record",
            "--config",
            str(_short_config(tmp_path)),
        ]
    )
    assert code == cli.EXIT_INTERRUPTED
    rows = read_results(tmp_path / "results.csv")
    assert [(row["lambda"], row["seed"], row["status"]) for row in rows] == [(0.0, 0, "ok"), (0.0, 1, "ok")]
    assert "interrupted" in capsys.readouterr().err
    assert "| mppi | 0 | 2 |" in (tmp_path / "summary.md").read_text()


def _short_config(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text("max_time_s = 2.0\n")
    return path


def test_a_second_run_resumes_and_fresh_starts_over(tmp_path, capsys):
    argv = [
        "run",
        "single-agent",
        "--lambdas",
        "0",
        "--runs",
        "2",
        "--out",
        str(tmp_path),
        "--no-record",
        "--config",
        str(_short_config(tmp_path)),
    ]
    assert cli.main(argv) == 0
    first = (tmp_path / "results.csv").read_text()
    capsys.readouterr()
    assert cli.main(argv + ["--runs", "3"]) == 0
    assert "2 already finished" in capsys.readouterr().err
    assert (tmp_path / "results.csv").read_text().startswith(first)  # finished rows left untouched
    assert [row["seed"] for row in read_results(tmp_path / "results.csv")] == [0, 1, 2]
    assert "| mppi | 0 | 3 |" in (tmp_path / "summary.md").read_text()
    assert cli.main(argv + ["--fresh"]) == 0
    assert [row["seed"] for row in read_results(tmp_path / "results.csv")] == [0, 1]


def test_resuming_with_other_settings_is_an_error_naming_them(tmp_path, capsys):
    argv = [
        "run",
        "single-agent",
        "--lambdas",
        "0",
        "--out",
        str(tmp_path),
        "--no-record",
        "--config",
        str(_short_config(tmp_path)),
    ]
    assert cli.main(argv) == 0
    before = (tmp_path / "results.csv").read_text()
    assert cli.main(argv + ["--kl-method", "variational"]) == 2
    assert "cost.kl_method: 'weighted' -> 'variational'" in capsys.readouterr().err
    assert (tmp_path / "results.csv").read_text() == before
    assert cli.main(argv + ["--kl-method", "variational", "--fresh"]) == 0


def test_record_all_writes_one_recording_per_run_from_the_pool_workers(tmp_path):
    code = cli.main(
        [
            "run",
            "single-agent",
            "--lambdas",
            "0,2.5",
            "--runs",
            "1",
            "--out",
            str(tmp_path),
            "--config",
            str(_short_config(tmp_path)),
            "--record-all",
            "--workers",
            "2",
        ]
    )
    assert code == 0
    names = sorted(path.name for path in (tmp_path / "runs").iterdir())
    assert names == ["single-agent_mppi_lambda_0_seed_0.rrd", "single-agent_mppi_lambda_2p5_seed_0.rrd"]
    chunks = RrdReader(tmp_path / "runs" / names[1]).stream().to_chunks()
    assert "/mppi/lambda_2p5/scene/world/plan" in {str(chunk.entity_path) for chunk in chunks}
    assert (tmp_path / "single-agent.rrd").exists()


@pytest.mark.parametrize("flag, value", [("--workers", "0"), ("--workers", "two")])
def test_bad_worker_counts_are_usage_errors(flag, value, capsys):
    assert cli.main(["run", "single-agent", flag, value]) == 2  # argparse's error, returned as the status
    assert "--workers" in capsys.readouterr().err


def test_kl_method_flag_changes_the_surrogate(tmp_path):
    code = cli.main(
        ["run", "single-agent", "--lambdas", "10", "--kl-method", "variational", "--out", str(tmp_path), "--no-record"]
    )
    assert code == 0
    assert "KL variational" in (tmp_path / "summary.md").read_text()
    weighted = tmp_path / "weighted"
    assert cli.main(["run", "single-agent", "--lambdas", "10", "--out", str(weighted), "--no-record"]) == 0
    rows = read_results(tmp_path / "results.csv"), read_results(weighted / "results.csv")
    assert rows[0][0]["t_belief_0p5_s"] != rows[1][0]["t_belief_0p5_s"]
