"""The experiment end to end with its recording: every variant recorded, reproducible content."""

import shutil
import subprocess
import sys
from pathlib import Path

from rerun.chunk import RrdReader

from pa_compare.experiment.results import read_results
from pa_compare.families.single_agent.experiment import run_single_agent_experiment
from pa_compare.families.single_agent.metrics import WALL_CLOCK_METRICS
from pa_compare.families.single_agent.scenario import SingleAgentScenario

SHORT = SingleAgentScenario(max_time_s=2.0)


def run(out_dir):
    return run_single_agent_experiment(SHORT, ["mppi"], [0.0, 2.5], runs=2, seed=0, out_dir=out_dir)


def entity_paths(path):
    return {str(chunk.entity_path) for chunk in RrdReader(path).stream().to_chunks()}


def test_the_recording_holds_every_variant_and_the_files_are_listed(tmp_path):
    outcome = run(tmp_path)
    assert set(outcome.files) == {"results", "summary", "figure", "recording single-agent"}
    assert outcome.files["recording single-agent"] == tmp_path / "single-agent.rrd"
    assert all(path.exists() for path in outcome.files.values())
    paths = entity_paths(outcome.files["recording single-agent"])
    for variant in ("mppi/lambda_0", "mppi/lambda_2p5"):
        assert f"/{variant}/scene/world/plan" in paths
        assert f"/{variant}/belief/B" in paths
    assert not any("lambda_5" in path for path in paths)


def rerun_cli():
    candidate = Path(sys.executable).with_name("rerun")
    return str(candidate) if candidate.exists() else shutil.which("rerun")


def test_the_same_configuration_gives_the_same_recording(tmp_path):
    first, second = run(tmp_path / "a"), run(tmp_path / "b")
    result = subprocess.run(
        [
            rerun_cli(),
            "rrd",
            "compare",
            str(first.files["recording single-agent"]),
            str(second.files["recording single-agent"]),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert without_wall_clock(first.files["results"]) == without_wall_clock(second.files["results"])


def without_wall_clock(path):
    """The results table without the columns that time the machine."""
    lines = [line.split(",") for line in path.read_text().splitlines()]
    kept = [i for i, name in enumerate(lines[0]) if name not in WALL_CLOCK_METRICS]
    assert len(kept) == len(lines[0]) - len(WALL_CLOCK_METRICS)
    return [[line[i] for i in kept] for line in lines]


def test_one_table_and_one_recording_compare_every_planner_and_lambda(tmp_path):
    planners = ["mppi", "casadi_mpc", "convex_qp"]
    outcome = run_single_agent_experiment(SHORT, planners, [0.0, 2.5], runs=1, seed=0, out_dir=tmp_path)
    rows = read_results(outcome.files["results"])
    assert sorted((row["planner"], row["lambda"]) for row in rows) == sorted(
        (planner, value) for planner in planners for value in (0.0, 2.5)
    )
    assert all(
        row["median_solve_time_ms"] > 0 and row["p90_solve_time_ms"] >= row["median_solve_time_ms"] for row in rows
    )
    assert all(row["planner_failures"] == 0 for row in rows)
    paths = entity_paths(outcome.files["recording single-agent"])
    for planner in planners:
        for variant in (f"{planner}/lambda_0", f"{planner}/lambda_2p5"):
            assert f"/{variant}/scene/world/plan" in paths
    summary = outcome.files["summary"].read_text()
    assert all(f"| {planner} | 2.5 | 1 |" in summary for planner in planners)
