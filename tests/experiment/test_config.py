"""Config files map onto the frozen dataclasses; unknown keys and bad values are named errors."""

import pytest

from pa_compare import cli
from pa_compare.experiment.config import apply_overrides, load_overrides
from pa_compare.families.single_agent.scenario import SingleAgentScenario


def test_nested_overrides_reach_every_level_and_keep_the_rest():
    scenario = apply_overrides(
        SingleAgentScenario(),
        {
            "prediction_std_m": 0.5,
            "goals": [[10, 5], [10, -5]],
            "cost": {"kl_method": "variational"},
            "bounds": {"high": [1.0, 1.0]},
            "planner_options": {"mppi": {"temperature": 1.0}},
        },
    )
    assert scenario.prediction_std_m == 0.5
    assert scenario.goals == ((10, 5), (10, -5))
    assert scenario.cost.kl_method == "variational" and scenario.cost.discount == 0.6
    assert scenario.bounds.high == (1.0, 1.0) and scenario.bounds.low == (0.0, -1.3)
    assert scenario.planner_options["mppi"] == {"num_samples": 800, "temperature": 1.0, "warmup_iterations": 10}
    assert SingleAgentScenario().planner_options["mppi"]["temperature"] == 3.0  # defaults untouched


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"prediction_sd": 0.5}, "prediction_sd: unknown setting; valid: bounds"),
        ({"cost": {"gamma": 0.5}}, "cost.gamma: unknown setting"),
        ({"cost": {"discount": 1.5}}, "discount"),
        ({"prior": [0.9, 0.3]}, "prior"),
    ],
)
def test_bad_overrides_are_named(overrides, message):
    with pytest.raises(ValueError, match=message):
        apply_overrides(SingleAgentScenario(), overrides)


@pytest.mark.parametrize(
    "text, message",
    [
        (
            "[planner_options.mpi]\ntemperature = 1.0\n",
            "unknown planner(s) mpi; valid planners: casadi_mpc, convex_qp, legibility, legibility_mpc, mppi",
        ),
        ("[cost]\npredictability_weight = 3.0\n", "cost.predictability_weight: set by --lambdas"),
        ("[planner_options]\nmppi = 3\n", "planner_options.mppi: expected a table of settings"),
    ],
)
def test_cli_rejects_config_entries_that_would_be_ignored(tmp_path, capsys, text, message):
    config = tmp_path / "config.toml"
    config.write_text(text)
    assert cli.main(["run", "single-agent", "--config", str(config), "--out", str(tmp_path / "out")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out" / "results.csv").exists()


@pytest.mark.parametrize("scenario", ["single-agent", "swap-sym", "t-junction"])
def test_a_bad_planner_option_value_is_named_by_its_config_path(tmp_path, capsys, scenario):
    # The planner names the field alone; the error names where the user wrote it, in every family.
    bad = tmp_path / "bad.toml"
    bad.write_text("[planner_options.mppi]\nnum_samples = -5\n")
    assert cli.main(["run", scenario, "--config", str(bad), "--out", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err
    assert f"error: --config {bad}: planner_options.mppi.num_samples: must be an integer >= 1, got -5" in error
    assert not (tmp_path / "out" / "results.csv").exists()


def test_cli_reads_a_config_file_and_rejects_bad_planner_options(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[planner_options.mppi]\nsamples = 10\n")
    assert cli.main(["run", "single-agent", "--config", str(bad), "--out", str(tmp_path)]) == 2
    assert f"--config {bad}: planner_options.mppi: unknown MPPI option(s) samples" in capsys.readouterr().err
    broken = tmp_path / "broken.toml"
    broken.write_text("prediction_std_m = = 1\n")
    with pytest.raises(ValueError, match="broken.toml"):
        load_overrides(broken)
    good = tmp_path / "good.toml"
    good.write_text("max_time_s = 4.0\n[planner_options.mppi]\nnum_samples = 64\n")
    assert (
        cli.main(
            [
                "run",
                "single-agent",
                "--config",
                str(good),
                "--lambdas",
                "0",
                "--out",
                str(tmp_path / "out"),
                "--no-record",
            ]
        )
        == 0
    )
    assert "| mppi | 0 | 1 |" in (tmp_path / "out" / "summary.md").read_text()
