"""The benchmark script runs end to end and writes the JSON its docs promise (a smoke test, no timing)."""

import json
import subprocess
import sys
from pathlib import Path

BENCHMARK = Path(__file__).resolve().parents[1] / "benchmarks" / "mppi_step.py"


def test_mppi_step_benchmark_writes_its_json(tmp_path):
    out = tmp_path / "bench.json"
    completed = subprocess.run(
        [sys.executable, str(BENCHMARK), "--repeats", "5", "--json", str(out)],
        capture_output=True, text=True, timeout=600,
    )
    assert completed.returncode == 0, completed.stderr
    report = json.loads(out.read_text())
    assert [(case["samples"], case["horizon"]) for case in report["cases"]] == [(800, 20), (4000, 30)]
    for case in report["cases"]:
        assert set(case) >= {"samples", "horizon", "ours_ms", "pytorch_mppi_ms", "ratio"}
        assert case["ours_ms"] > 0
        if case["pytorch_mppi_ms"] is None:  # the [bench] extra is not installed
            assert case["ratio"] is None
        else:
            assert case["ratio"] == case["pytorch_mppi_ms"] / case["ours_ms"]
    assert report["machine"]["cores"] >= 1


SWEEP_BENCHMARK = BENCHMARK.with_name("sweep_scaling.py")


def test_sweep_scaling_benchmark_writes_its_json(tmp_path):
    out = tmp_path / "sweep.json"
    completed = subprocess.run(
        [sys.executable, str(SWEEP_BENCHMARK), "--repeats", "1", "--runs", "1", "--json", str(out)],
        capture_output=True, text=True, timeout=600,
    )
    assert completed.returncode == 0, completed.stderr
    report = json.loads(out.read_text())
    assert [entry["executor"] for entry in report["executors"]] == ["in-process", "pool-2", "dask-2"]
    assert report["sweep"]["total_runs"] == 4
    in_process = report["executors"][0]["median_s"]
    for entry in report["executors"]:
        assert entry["median_s"] == entry["all_s"][0] > 0
        assert entry["speedup_vs_in_process"] == in_process / entry["median_s"]
