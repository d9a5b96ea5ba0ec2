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
    assert [game["lambda"] for game in report["game_closed_loop"]] == [0.0, 2.5]
    for game in report["game_closed_loop"]:
        assert game["warm"]["count"] == 29 and 0 < game["warm"]["median_ms"] <= game["warm"]["p90_ms"]
    # Both game solvers at 4 and 8 agents, on the same replayed states.
    assert [(row["agents"], row["solver"]) for row in report["game"]] == [
        (4, "ipopt"),
        (4, "fatrop"),
        (8, "ipopt"),
        (8, "fatrop"),
    ]
    for row in report["game"]:
        assert {"agents", "solver", "warm_median_ms", "warm_p90_ms", "fallbacks"} <= set(row)
        assert 0 < row["warm_median_ms"] <= row["warm_p90_ms"] and row["fallbacks"] >= 0
    assert [row["warm_solves"] for row in report["game"]] == [58, 58, 14, 14]
    assert [case["agents"] for case in report["control_cycle"]] == [2, 4, 8]
    assert "table_1" not in report and report["machine"]["cores"] >= 1
