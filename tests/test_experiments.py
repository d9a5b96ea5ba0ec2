"""The experiment end to end with its recording: every variant recorded, reproducible content."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from rerun.chunk import RrdReader

from pa_compare.experiments import run_single_agent_experiment
from pa_compare.scenarios.single_agent import SingleAgentScenario

SHORT = SingleAgentScenario(max_time_s=2.0)


def run(out_dir):
    return run_single_agent_experiment(SHORT, ["mppi"], [0.0, 2.5], runs=2, seed=0, out_dir=out_dir)


def entity_paths(path):
    return {str(chunk.entity_path) for chunk in RrdReader(path).stream().to_chunks()}


def test_the_recording_holds_every_variant_and_the_files_are_listed(tmp_path):
    outcome = run(tmp_path)
    assert set(outcome.files) == {"results", "summary", "figure", "recording"}
    assert all(path.exists() for path in outcome.files.values())
    paths = entity_paths(outcome.files["recording"])
    for variant in ("mppi/lambda_0", "mppi/lambda_2p5"):
        assert f"/{variant}/scene/world/plan" in paths
        assert f"/{variant}/belief/B" in paths
    assert not any("lambda_5" in path for path in paths)


def rerun_cli():
    candidate = Path(sys.executable).with_name("rerun")
    return str(candidate) if candidate.exists() else shutil.which("rerun")


@pytest.mark.skipif(rerun_cli() is None, reason="the rerun command is not installed next to this Python")
def test_the_same_configuration_gives_the_same_recording(tmp_path):
    first, second = run(tmp_path / "a"), run(tmp_path / "b")
    result = subprocess.run(
        [rerun_cli(), "rrd", "compare", str(first.files["recording"]), str(second.files["recording"])],
        capture_output=True, text=True, timeout=120,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    rows = [line.split(",") for line in first.files["results"].read_text().splitlines()]
    again = [line.split(",") for line in second.files["results"].read_text().splitlines()]
    wall_clock = rows[0].index("median_solve_time_ms")
    for table in (rows, again):
        for line in table:
            del line[wall_clock]
    assert rows == again
