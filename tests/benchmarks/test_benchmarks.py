"""The benchmark script runs end to end and writes the JSON its docs promise (a smoke test, no timing)."""

import json
import subprocess
import sys
from pathlib import Path

BENCHMARK = Path(__file__).resolve().parents[2] / "benchmarks" / "mppi_step.py"


def test_mppi_step_benchmark_writes_its_json(tmp_path):
    out = tmp_path / "bench.json"
    completed = subprocess.run(
        [sys.executable, str(BENCHMARK), "--repeats", "5", "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert completed.returncode == 0, completed.stderr
    report = json.loads(out.read_text())
    assert [(case["samples"], case["horizon"]) for case in report["cases"]] == [(800, 20), (4000, 30)]
    for case in report["cases"]:
        assert set(case) >= {
            "samples",
            "horizon",
            "ours_ms",
            "ours_philox_ms",
            "pytorch_mppi_ms",
            "ratio",
            "jax_ms",
            "jax_ratio",
            "philox_ratio",
            "philox_jax_ratio",
        }
        assert case["ours_ms"] > 0 and case["ours_philox_ms"] > 0
        # Every ratio is peer / ours, and both sides are in the record (null without the [bench] extra).
        for peer, ratio, ours in (
            ("pytorch_mppi_ms", "ratio", "ours_ms"),
            ("jax_ms", "jax_ratio", "ours_ms"),
            ("pytorch_mppi_ms", "philox_ratio", "ours_philox_ms"),
            ("jax_ms", "philox_jax_ratio", "ours_philox_ms"),
        ):
            if case[peer] is None:
                assert case[ratio] is None
            else:
                assert case[ratio] == case[peer] / case[ours]
    assert report["machine"]["cores"] >= 1


def test_legibility_step_benchmark_writes_its_json(tmp_path):
    out = tmp_path / "legibility.json"
    script = BENCHMARK.parent / "legibility_step.py"
    completed = subprocess.run(
        [sys.executable, str(script), "--repeats", "5", "--json", str(out)], capture_output=True, text=True, timeout=600
    )
    assert completed.returncode == 0, completed.stderr
    report = json.loads(out.read_text())
    assert [case["setup"] for case in report["cases"]] == [
        "predictability",
        "legibility, numba",
        "legibility, numpy",
        "rollout_positions",
        "term.numpy",
    ]
    assert all(case["median_ms"] > 0 for case in report["cases"])


def test_planner_step_benchmark_times_every_registered_planner(tmp_path):
    from pa_compare.planning.registry import available_planners

    out = tmp_path / "planner_step.json"
    script = Path(__file__).resolve().parents[2] / "benchmarks" / "planner_step.py"
    completed = subprocess.run(
        [sys.executable, str(script), "--steps", "4", "--rounds", "1", "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert completed.returncode == 0, completed.stderr
    report = json.loads(out.read_text())
    assert [entry["planner"] for entry in report["planners"]] == sorted(available_planners())
    for entry in report["planners"]:
        assert entry["warm_steps"] == 3
        assert 0 < entry["warm_median_ms"] <= entry["warm_p90_ms"] <= entry["warm_max_ms"]
        assert entry["failed_steps"] == 0


SWEEP_BENCHMARK = BENCHMARK.with_name("sweep_scaling.py")


def test_sweep_scaling_benchmark_writes_its_json(tmp_path):
    out = tmp_path / "sweep.json"
    completed = subprocess.run(
        [sys.executable, str(SWEEP_BENCHMARK), "--repeats", "1", "--runs", "1", "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert completed.returncode == 0, completed.stderr
    report = json.loads(out.read_text())
    assert [entry["executor"] for entry in report["executors"]] == ["in-process", "pool-2", "dask-2"]
    assert report["sweep"]["total_runs"] == 4
    in_process = report["executors"][0]["median_s"]
    for entry in report["executors"]:
        assert entry["median_s"] == entry["all_s"][0] > 0
        assert entry["speedup_vs_in_process"] == in_process / entry["median_s"]


def test_road_mppi_step_benchmark_quick_writes_its_json(tmp_path):
    out = tmp_path / "road.json"
    script = BENCHMARK.with_name("road_mppi_step.py")
    completed = subprocess.run(
        [sys.executable, str(script), "--quick", "--json", str(out)], capture_output=True, text=True, timeout=600
    )
    assert completed.returncode == 0, completed.stderr
    report = json.loads(out.read_text())
    assert [(case["others"], case["lambda"]) for case in report["cases"]] == [(1, 0.0), (1, 5.0), (2, 0.0), (2, 5.0)]
    steps = report["replayed_steps"]
    for case in report["cases"]:
        assert case["warm_steps"] == steps[str(case["others"] + 1)] - 1
        assert 0 < case["warm_median_ms"] <= case["warm_p90_ms"] <= case["warm_max_ms"]
        assert 0 < case["kernel_median_ms"] and case["cold_ms"] > 0
        assert case["meets_target"] == (case["warm_median_ms"] <= case["target_ms"])
        # Both sides of the ratio to the unicycle 800 x 20 step timed in the same process.
        assert case["unicycle_800x20_ms"] == report["unicycle_800x20_ms"] > 0
        assert case["unicycle_ratio"] == case["warm_median_ms"] / case["unicycle_800x20_ms"]
    unicycle = report["unicycle"]
    assert (unicycle["samples"], unicycle["horizon"], unicycle["calls"] > 0) == (800, 20, True)
    target = next(case for case in report["cases"] if (case["others"], case["lambda"]) == (2, 5.0))
    assert unicycle["road_warm_median_ms"] == target["warm_median_ms"]
    assert unicycle["ratio"] == target["unicycle_ratio"]
    assert unicycle["meets_ratio_target"] == (unicycle["ratio"] <= unicycle["ratio_target"] == 1.5)
    assert [entry["vehicles"] for entry in report["predictor"]] == [2, 3]
    assert all(0 < entry["median_ms"] <= entry["max_ms"] for entry in report["predictor"])
    assert report["machine"]["cores"] >= 1 and "load_average_end" in report["machine"]
