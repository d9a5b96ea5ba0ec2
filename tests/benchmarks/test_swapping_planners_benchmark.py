"""``benchmarks/swapping_planners_step.py`` runs end to end and writes the JSON its docstring promises (no timing)."""

import json
import subprocess
import sys
from pathlib import Path

BENCHMARK = Path(__file__).resolve().parents[2] / "benchmarks" / "swapping_planners_step.py"
PLANNERS = ("mppi", "casadi_mpc", "convex_qp")


def test_swapping_planners_benchmark_writes_every_planner_next_to_mppi(tmp_path):
    out = tmp_path / "swapping_planners.json"
    completed = subprocess.run(
        [sys.executable, str(BENCHMARK), "--quick", "--json", str(out)], capture_output=True, text=True, timeout=900
    )
    assert completed.returncode == 0, completed.stderr
    report = json.loads(out.read_text())
    assert report["settings"]["quick"] is True
    assert report["settings"]["episode"]["scenario"] == "swap-sym"
    assert report["settings"]["planners"][0] == "mppi"
    assert set(report["settings"]["planners"]) >= set(PLANNERS)
    cases = report["cases"]
    assert {(case["planner"], case["lambda"]) for case in cases} == {
        (planner, value) for planner in report["settings"]["planners"] for value in (0.0, 5.0)
    }
    fields = {
        "cold_ms",
        "warm_median_ms",
        "warm_p90_ms",
        "warm_max_ms",
        "warm_steps",
        "failures",
        "mppi_warm_median_ms",
        "ratio_to_mppi",
    }
    for case in cases:
        assert set(case) >= fields
        assert case["warm_median_ms"] > 0 and case["warm_steps"] == report["replayed_steps"] - 1
        mppi = next(c for c in cases if (c["planner"], c["lambda"]) == ("mppi", case["lambda"]))
        assert case["mppi_warm_median_ms"] == mppi["warm_median_ms"]  # the same run's mppi
        assert case["ratio_to_mppi"] == case["warm_median_ms"] / case["mppi_warm_median_ms"]
    assert report["machine"]["cores"] >= 1
    assert report["machine"]["load_average_start"] is not None
