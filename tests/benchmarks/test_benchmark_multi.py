"""The multi-agent benchmark runs end to end and writes the JSON its docs promise (a smoke test, no timing)."""

import json
import subprocess
import sys
from pathlib import Path

BENCHMARK = Path(__file__).resolve().parents[2] / "benchmarks" / "multi_agent.py"


def test_multi_agent_benchmark_quick_writes_its_json(tmp_path):
    out = tmp_path / "bench.json"
    completed = subprocess.run(
        [sys.executable, str(BENCHMARK), "--quick", "--skip-table", "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert completed.returncode == 0, completed.stderr
    report = json.loads(out.read_text())
    assert [game["lambda"] for game in report["game"]] == [0.0, 2.5]
    for game in report["game"]:
        assert game["warm"]["count"] == 29 and 0 < game["warm"]["median_ms"] <= game["warm"]["p90_ms"]
    assert [case["agents"] for case in report["control_cycle"]] == [2, 4, 8]
    assert "table_1" not in report and report["machine"]["cores"] >= 1
