"""The command line for the multi-agent scenarios: listing, a tiny sweep, bad input, interruption."""

import csv
import json
import math

from pa_compare import cli
from pa_compare.experiment.results import read_results, result_columns
from pa_compare.families.swapping import experiment as experiments_multi
from pa_compare.families.swapping.metrics import MULTI_AGENT_METRICS, MULTI_AGENT_WALL_CLOCK_METRICS

SHORT = "max_time_s = 1.0\n"


def test_list_shows_the_multi_agent_scenarios(capsys):
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    for name in ("swap-sym", "swap-unsym", "double-cross", "circle-N", "table-1"):
        assert name in out


def test_unknown_circle_size_lists_the_valid_names(capsys):
    assert cli.main(["run", "circle-9"]) == 2
    err = capsys.readouterr().err
    assert "scenario 'circle-9'" in err and "circle-N" in err and "swap-sym" in err


def test_a_tiny_sweep_writes_rows_summary_figure_and_recordings(tmp_path, capsys):
    config = tmp_path / "short.toml"
    config.write_text(SHORT)
    out = tmp_path / "out"
    code = cli.main(
        [
            "run",
            "circle-2",
            "--lambdas",
            "0,2.5",
            "--runs",
            "2",
            "--seed",
            "3",
            "--out",
            str(out),
            "--config",
            str(config),
            "--record-all",
        ]
    )
    assert code == 0
    with (out / "results.csv").open() as handle:
        assert next(csv.reader(handle)) == list(result_columns(list(MULTI_AGENT_METRICS)))
    rows = read_results(out / "results.csv")
    assert [(row["scenario"], row["lambda"], row["seed"]) for row in rows] == [
        ("circle-2", 0.0, 3.0),
        ("circle-2", 0.0, 4.0),
        ("circle-2", 2.5, 3.0),
        ("circle-2", 2.5, 4.0),
    ]
    summary = (out / "summary.md").read_text()
    assert "## circle-2" in summary and "| mppi | 2.5 | 2 |" in summary and "Paper, Table 1" in summary
    assert (out / "paths.png").stat().st_size > 10_000
    assert sorted(p.name for p in out.glob("*.rrd")) == ["circle-2.rrd"]
    assert len(list((out / "runs").glob("*.rrd"))) == 4
    assert "## circle-2" in capsys.readouterr().out


def test_game_solver_flag_selects_the_solver_over_the_config_file(tmp_path):
    config = tmp_path / "short.toml"
    config.write_text(SHORT + '\n[game]\nsolver = "fatrop"\n')
    out = tmp_path / "out"
    argv = ["run", "circle-2", "--lambdas", "0", "--out", str(out), "--config", str(config), "--no-record"]
    assert cli.main([*argv, "--game-solver", "newton"]) == 0
    settings = json.loads((out / "settings.json").read_text())
    assert settings["circle-2"]["game"]["solver"] == "newton"
    (row,) = read_results(out / "results.csv")
    assert row["status"] == "ok" and row["game_failures"] == 0


def test_a_process_pool_gives_the_same_rows_and_a_rerun_resumes(tmp_path, capsys):
    config = tmp_path / "short.toml"
    config.write_text(SHORT)
    common = ["run", "circle-2", "--lambdas", "2.5", "--runs", "2", "--config", str(config), "--no-record"]
    assert cli.main([*common, "--out", str(tmp_path / "here")]) == 0
    assert cli.main([*common, "--out", str(tmp_path / "pool"), "--workers", "2"]) == 0

    def behaviour(folder):
        """Rows by seed without wall-clock columns, NaN spelled out so that equal rows compare equal."""
        rows = sorted(read_results(tmp_path / folder / "results.csv"), key=lambda row: row["seed"])
        return [
            {
                k: ("nan" if isinstance(v, float) and math.isnan(v) else v)
                for k, v in row.items()
                if k not in MULTI_AGENT_WALL_CLOCK_METRICS
            }
            for row in rows
        ]

    assert behaviour("here") == behaviour("pool")
    capsys.readouterr()
    assert cli.main([*common, "--out", str(tmp_path / "here")]) == 0
    assert "all already finished" in capsys.readouterr().err
    assert len(behaviour("here")) == 2


def test_overlapping_starts_fail_before_any_run(tmp_path, capsys):
    config = tmp_path / "bad.toml"
    config.write_text("starts = [[0.0, 0.0], [0.3, 0.0]]\ngoals = [[10.0, 0.0], [-10.0, 0.0]]\n")
    out = tmp_path / "out"
    assert cli.main(["run", "circle-2", "--out", str(out), "--config", str(config)]) == 2
    assert "starts: agents 0 and 1 overlap" in capsys.readouterr().err
    assert not (out / "results.csv").exists()


def test_a_perturbation_that_makes_starts_overlap_fails_before_any_run(tmp_path, capsys):
    # Two agents 1 m apart with 0.4 m bodies: a 0.5 m perturbation overlaps them in some of 20 seeds.
    config = tmp_path / "bad.toml"
    config.write_text(
        "starts = [[0.0, 0.0], [1.0, 0.0]]\ngoals = [[10.0, 5.0], [-10.0, 5.0]]\nstart_position_std_m = 0.5\n"
    )
    assert cli.main(["run", "circle-2", "--runs", "20", "--out", str(tmp_path / "out"), "--config", str(config)]) == 2
    assert "seed" in capsys.readouterr().err and not (tmp_path / "out" / "results.csv").exists()


def test_an_unreachable_dask_scheduler_fails_before_any_run(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["run", "circle-2", "--out", str(out), "--dask", "tcp://127.0.0.1:9"]) == 2
    assert "127.0.0.1:9" in capsys.readouterr().err
    assert not (out / "results.csv").exists() or len(read_results(out / "results.csv")) == 0


def test_unknown_config_key_is_named(tmp_path, capsys):
    config = tmp_path / "bad.toml"
    config.write_text("[game]\nseparation = 2.0\n")
    assert cli.main(["run", "swap-sym", "--out", str(tmp_path), "--config", str(config)]) == 2
    assert "game.separation: unknown setting" in capsys.readouterr().err


def test_an_interrupted_sweep_keeps_the_finished_runs(tmp_path, monkeypatch):
    config = tmp_path / "short.toml"
    config.write_text(SHORT)
    real = experiments_multi.run_multi_agent_episode
    calls = []

    def interrupted_on_the_second_run(run, scenarios=None):
        calls.append(run)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(run, scenarios)

    monkeypatch.setattr(experiments_multi, "run_multi_agent_episode", interrupted_on_the_second_run)
    code = cli.main(
        [
            "run",
            "circle-2",
            "--runs",
            "3",
            "--lambdas",
            "0",
            "--out",
            str(tmp_path / "out"),
            "--config",
            str(config),
            "--no-record",
        ]
    )
    assert code == 130
    assert len(read_results(tmp_path / "out" / "results.csv")) == 1
