"""``benchmarks/road_planners_step.py`` runs end to end and writes the JSON its docstring promises (no timing)."""

import json
import subprocess
import sys
from pathlib import Path

BENCHMARK = Path(__file__).resolve().parents[2] / "benchmarks" / "road_planners_step.py"


def test_road_planners_benchmark_writes_every_planner_next_to_mppi(tmp_path):
    out = tmp_path / "road_planners.json"
    completed = subprocess.run(
        [sys.executable, str(BENCHMARK), "--quick", "--json", str(out)], capture_output=True, text=True, timeout=900
    )
    assert completed.returncode == 0, completed.stderr
    report = json.loads(out.read_text())
    assert report["settings"]["quick"] is True
    assert report["settings"]["planners"] == ["mppi", "casadi_mpc", "convex_qp"]
    cases = report["cases"]
    assert {(case["planner"], case["others"], case["lambda"]) for case in cases} == {
        (planner, others, value)
        for planner in ("mppi", "casadi_mpc", "convex_qp")
        for others in (1, 2)
        for value in (0.0, 5.0)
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
        "target_ratio",
        "meets_target",
    }
    for case in cases:
        assert set(case) >= fields
        # --quick: one round, so every replayed problem but the first (cold) is a warm step.
        assert (
            case["warm_median_ms"] > 0 and case["warm_steps"] == report["replayed_steps"][str(case["others"] + 1)] - 1
        )
        assert case["warm_steps"] > 0
        mppi = next(
            c for c in cases if (c["planner"], c["others"], c["lambda"]) == ("mppi", case["others"], case["lambda"])
        )
        assert case["mppi_warm_median_ms"] == mppi["warm_median_ms"]  # the same run's mppi
        assert case["ratio_to_mppi"] == case["warm_median_ms"] / case["mppi_warm_median_ms"]
        assert case["meets_target"] == (case["ratio_to_mppi"] <= case["target_ratio"])
    assert report["machine"]["cores"] >= 1
