"""The command line for the road scenarios: listing, a tiny sweep with recordings, bad input, the same rows on a pool."""

import csv
import math

from pa_compare import cli
from pa_compare.experiment.results import read_results, result_columns
from pa_compare.families.road.experiment import table_2_markdown
from pa_compare.families.road.metrics import ROAD_METRICS, ROAD_WALL_CLOCK_METRICS

# Short episodes and few samples keep the test fast; the planner options table also checks the override path.
SHORT = "max_time_s = 1.0\n[planner_options.mppi]\nnum_samples = 64\n"


def test_list_shows_the_road_scenarios_and_planners(capsys):
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    for name in ("t-junction", "lane-merge", "table-2", "planners (x: solves the family's problem)"):
        assert name in out


def test_a_tiny_road_sweep_writes_rows_summary_and_figure(tmp_path, capsys):
    config = tmp_path / "short.toml"
    config.write_text(SHORT)
    out = tmp_path / "out"
    code = cli.main(
        [
            "run",
            "table-2",
            "--lambdas",
            "0,5",
            "--runs",
            "1",
            "--seed",
            "2",
            "--out",
            str(out),
            "--config",
            str(config),
            "--record-all",
        ]
    )
    assert code == 0
    with (out / "results.csv").open() as handle:
        assert next(csv.reader(handle)) == list(result_columns(list(ROAD_METRICS)))
    rows = read_results(out / "results.csv")
    assert [(row["scenario"], row["lambda"], row["seed"]) for row in rows] == [
        ("t-junction", 0.0, 2.0),
        ("t-junction", 5.0, 2.0),
        ("lane-merge", 0.0, 2.0),
        ("lane-merge", 5.0, 2.0),
    ]
    assert all(row["status"] == "ok" for row in rows)
    summary = (out / "summary.md").read_text()
    assert "## t-junction" in summary and "## lane-merge" in summary and "Paper, Table 2" in summary
    assert "| Dlk (%) |" in summary
    assert (out / "paths.png").stat().st_size > 10_000
    assert sorted(p.name for p in out.glob("*.rrd")) == ["lane-merge.rrd", "t-junction.rrd"]
    assert len(list((out / "runs").glob("*.rrd"))) == 4
    capsys.readouterr()


def test_bad_road_input_is_a_usage_error(tmp_path, capsys):
    assert cli.main(["run", "t-junction", "--planners", "no-such", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "unknown planner(s) no-such" in err and "mppi" in err
    assert cli.main(["run", "lane-merge", "--kl-method", "weighted", "--out", str(tmp_path)]) == 2
    assert "--kl-method" in capsys.readouterr().err
    config = tmp_path / "bad.toml"
    config.write_text("max_time_s = 1.0\nno_such_setting = 3\n")
    assert cli.main(["run", "t-junction", "--config", str(config), "--out", str(tmp_path)]) == 2
    assert "no_such_setting: unknown setting" in capsys.readouterr().err
    config.write_text('vehicles = [{name = "x"}, {name = "y"}]\n')
    assert cli.main(["run", "t-junction", "--config", str(config), "--out", str(tmp_path)]) == 2
    assert "vehicles: the roads and vehicles come from the scenario" in capsys.readouterr().err


def test_a_process_pool_gives_the_same_road_rows(tmp_path, capsys):
    config = tmp_path / "short.toml"
    config.write_text(SHORT)
    common = ["run", "t-junction", "--lambdas", "2.5", "--runs", "2", "--config", str(config), "--no-record"]
    assert cli.main([*common, "--out", str(tmp_path / "here")]) == 0
    assert cli.main([*common, "--out", str(tmp_path / "pool"), "--workers", "2"]) == 0

    def behaviour(folder):
        rows = sorted(read_results(tmp_path / folder / "results.csv"), key=lambda row: row["seed"])
        return [
            {
                k: ("nan" if isinstance(v, float) and math.isnan(v) else v)
                for k, v in row.items()
                if k not in ROAD_WALL_CLOCK_METRICS
            }
            for row in rows
        ]

    assert behaviour("here") == behaviour("pool")
    capsys.readouterr()


def test_table_2_shows_shares_of_runs_in_percent():
    base = {name: 0.0 for name in ROAD_METRICS}
    rows = [
        {
            **base,
            "scenario": "t-junction",
            "planner": "mppi",
            "lambda": 0.0,
            "seed": seed,
            "deadlock": value,
            "priority_first": 1.0,
            "distance_m": 10.0 * (seed + 1),
        }
        for seed, value in enumerate((1.0, 0.0, 0.0, 1.0))
    ]
    text = table_2_markdown(rows, "title")
    line = next(line for line in text.splitlines() if line.startswith("| Dlk (%) |"))
    assert line == "| Dlk (%) | 50.0 |"
    line = next(line for line in text.splitlines() if line.startswith("| Dist (m) |"))
    assert line == f"| Dist (m) | 25 +- {math.sqrt(125):.2g} |"


def test_export_then_run_a_commonroad_file(tmp_path, capsys):
    import commonroad  # noqa: F401  (the dev extra installs commonroad-io: missing, this fails)

    path = tmp_path / "my-merge.xml"
    assert cli.main(["export", "lane-merge", str(path)]) == 0
    config = tmp_path / "short.toml"
    config.write_text(SHORT)
    out = tmp_path / "out"
    assert (
        cli.main(
            [
                "run",
                str(path),
                "--runs",
                "1",
                "--lambdas",
                "0",
                "--config",
                str(config),
                "--out",
                str(out),
                "--no-record",
            ]
        )
        == 0
    )
    rows = read_results(out / "results.csv")
    assert [(row["scenario"], row["status"]) for row in rows] == [("my-merge", "ok")]
    capsys.readouterr()


def test_a_broken_commonroad_file_is_a_usage_error_naming_the_file(tmp_path, capsys):
    import commonroad  # noqa: F401  (the dev extra installs commonroad-io: missing, this fails)

    path = tmp_path / "broken.xml"
    path.write_text("<commonRoad")
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    assert str(path) in capsys.readouterr().err
    assert cli.main(["export", "no-such-scenario", str(tmp_path / "x.xml")]) == 2
    assert "unknown road scenario 'no-such-scenario'" in capsys.readouterr().err


def _ego_moved(tmp_path, name: str, old: str, new: str):
    """The benchmark fixture (one ego among recorded obstacles) with one value of its planning problem changed."""
    from pathlib import Path

    source = (Path(__file__).parent / "data" / "commonroad" / "ego-obstacles-2020a.xml").read_text()
    start = source.index("<planningProblem")
    assert old in source[start:]
    path = tmp_path / name
    path.write_text(source[:start] + source[start:].replace(old, new, 1))
    return path


def test_a_commonroad_scene_whose_ego_cannot_be_placed_is_skipped_with_its_reason(tmp_path, capsys):
    import commonroad  # noqa: F401  (the dev extra installs commonroad-io: missing, this fails)

    # Ego start x = 20 m -> 46 m: on obstacle 100 (x = 45 m, same lane) at the first step.
    overlap = _ego_moved(tmp_path, "overlap.xml", "<x>20.0</x>", "<x>46.0</x>")
    # Ego start y = -1.75 m -> 30 m: on no lanelet (the road spans y in [-3.5, 3.5] m).
    offroad = _ego_moved(tmp_path, "offroad.xml", "<y>-1.75</y>", "<y>30.0</y>")
    for path, reason in ((overlap, "its start overlaps obstacle_100"), (offroad, "is on no lanelet")):
        out = tmp_path / path.stem
        assert cli.main(["run", str(path), "--out", str(out)]) == cli.EXIT_SKIPPED == 3
        captured = capsys.readouterr()
        assert captured.out == ""
        (line,) = captured.err.splitlines()  # one line: what was skipped and why
        assert line.startswith(f"skipped {path.stem}: planning problem 300") and reason in line, line
        assert str(out / "summary.md") in line
        summary = (out / "summary.md").read_text()
        assert "## Skipped scenes" in summary and f"| {path.stem} | planning problem 300" in summary
        assert reason in summary
        assert sorted(p.name for p in out.iterdir()) == ["summary.md"]  # nothing ran: no results, no recording
    # The same file with the ego where the fixture has it runs (the skip is about the placement, not the file).
    fine = _ego_moved(tmp_path, "fine.xml", "<x>20.0</x>", "<x>20.0</x>")
    config = tmp_path / "short.toml"
    config.write_text(SHORT)
    args = ["run", str(fine), "--lambdas", "0", "--config", str(config), "--out", str(tmp_path / "fine"), "--no-record"]
    assert cli.main(args) == 0
    assert [row["status"] for row in read_results(tmp_path / "fine" / "results.csv")] == ["ok"]
    capsys.readouterr()


def test_a_missing_commonroad_file_and_a_bad_config_stay_usage_errors(tmp_path, capsys):
    import commonroad  # noqa: F401  (the dev extra installs commonroad-io: missing, this fails)

    missing = tmp_path / "missing.xml"
    assert cli.main(["run", str(missing), "--out", str(tmp_path / "out")]) == 2
    assert str(missing) in capsys.readouterr().err
    overlap = _ego_moved(tmp_path, "overlap.xml", "<x>20.0</x>", "<x>46.0</x>")
    config = tmp_path / "bad.toml"
    config.write_text("max_time_s = [\n")
    assert cli.main(["run", str(overlap), "--config", str(config), "--out", str(tmp_path / "o")]) == 2
    assert "--config" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
