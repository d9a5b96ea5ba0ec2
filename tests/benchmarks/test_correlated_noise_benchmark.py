"""``benchmarks/mppi_correlated_noise.py --quick`` runs end to end (in this process) and writes the JSON its
docstring promises.

Oracles: the rho = 0 rows against the executed speeds of the same seeded episodes simulated here
without the script (the default scenario, no planner override: so the ``noise_correlation = 0``
override is also checked to be the default), |acc| and |jerk| computed from those speeds by hand;
the summary and the paired changes against numpy over the JSON's own rows.
"""

import contextlib
import importlib
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from pa_compare.families.road.closed_loop import simulate_road
from pa_compare.families.road.episode import make_vehicle_planners
from pa_compare.families.road.scenario import make_road_scenario

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "mppi_correlated_noise.py"
ROW_KEYS = {
    "lambda",
    "rho",
    "seed",
    "steps",
    "mean_abs_acc",
    "mean_abs_jerk",
    "mean_abs_yaw_rate",
    "time_to_goal_s",
    "min_gap_m",
    "deadlock",
    "collision",
    "wall_s",
}


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """The --quick study's JSON, run once for this module in this process (``main``; a subprocess would
    import the project a second time)."""
    out = tmp_path_factory.mktemp("correlated") / "study.json"
    printed = io.StringIO()
    with pytest.MonkeyPatch.context() as patch:
        patch.syspath_prepend(str(SCRIPT.parent))
        script = importlib.import_module(SCRIPT.stem)
        with contextlib.redirect_stdout(printed):
            assert script.main(["--quick", "--json", str(out)]) == 0
    assert "| lambda | rho |" in printed.getvalue()  # the table is printed
    return json.loads(out.read_text())


def test_quick_study_writes_rows_summary_and_paired_changes(report):
    settings = report["settings"]
    assert (settings["lambdas"], settings["rhos"], settings["seeds"]) == ([5.0], [0.0, 0.8], {"0": 2, "0.8": 2})
    assert settings["quick"] is True and settings["max_time_s"] == 3.0
    rows = report["rows"]
    assert [(row["rho"], row["seed"]) for row in rows] == [(0.0, 0), (0.0, 1), (0.8, 0), (0.8, 1)]
    assert all(set(row) == ROW_KEYS and row["lambda"] == 5.0 for row in rows)
    assert all(row["steps"] == 30 for row in rows)  # 3 s of 0.1 s steps
    assert [(entry["lambda"], entry["rho"], entry["runs"]) for entry in report["summary"]] == [
        (5.0, 0.0, 2),
        (5.0, 0.8, 2),
    ]
    assert [(entry["lambda"], entry["rho"]) for entry in report["paired"]] == [(5.0, 0.8)]
    assert "load_average_start" in report["machine"] and "load_average_end" in report["machine"]


@pytest.mark.parametrize("seed", [0, 1])
def test_white_noise_rows_equal_the_executed_speeds_of_the_same_episode(report, seed):
    scenario = make_road_scenario("t-junction", max_time_s=3.0)
    log = simulate_road(scenario, make_vehicle_planners(scenario, "mppi", 5.0, seed), scenario.initial_states(seed))
    speed = log.states[:, :, 3]  # (T + 1, N) m/s
    acc = (speed[1:] - speed[:-1]) / scenario.dt_s
    jerk = (acc[1:] - acc[:-1]) / scenario.dt_s
    row = next(row for row in report["rows"] if row["rho"] == 0.0 and row["seed"] == seed)
    assert row["mean_abs_acc"] == pytest.approx(np.abs(acc).mean(), rel=1e-12)
    assert row["mean_abs_jerk"] == pytest.approx(np.abs(jerk).mean(), rel=1e-12)
    # The correlated noise reached the planner: the same seed drives differently.
    correlated = next(row for row in report["rows"] if row["rho"] == 0.8 and row["seed"] == seed)
    assert abs(correlated["mean_abs_jerk"] - row["mean_abs_jerk"]) > 1e-3


def test_summary_and_paired_changes_are_the_statistics_of_the_rows(report):
    rows = report["rows"]
    for entry in report["summary"]:
        chosen = [row for row in rows if row["rho"] == entry["rho"]]
        for name in ("mean_abs_acc", "mean_abs_jerk", "min_gap_m"):
            values = np.array([row[name] for row in chosen])
            assert entry[name] == pytest.approx([values.mean(), values.std(ddof=1)], rel=1e-12)
        assert entry["deadlocks"] == sum(row["deadlock"] for row in chosen)
        assert entry["arrived"] == sum(math.isfinite(row["time_to_goal_s"]) for row in chosen)
    base = {row["seed"]: row for row in rows if row["rho"] == 0.0}
    (paired,) = report["paired"]
    for name in ("mean_abs_acc", "mean_abs_jerk"):
        differences = np.array([row[name] - base[row["seed"]][name] for row in rows if row["rho"] == 0.8])
        assert paired[name]["seeds"] == 2
        assert paired[name]["change"] == pytest.approx(differences.mean(), rel=1e-12)
        assert paired[name]["standard_error"] == pytest.approx(differences.std(ddof=1) / np.sqrt(2), rel=1e-12)
