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
        # --quick: 3 s swap-sym episodes at dt 0.2 s, 15 game solves, the first one cold.
        assert game["warm"]["count"] == 14 and 0 < game["warm"]["median_ms"] <= game["warm"]["p90_ms"]
        assert 0 <= game["fallbacks"] <= 15 and game["cold_ms"] > 0
    # Every game solver at 4 and 8 agents, on the same replayed states.
    assert [(row["agents"], row["solver"]) for row in report["game"]] == [
        (4, "ipopt"),
        (4, "fatrop"),
        (4, "newton"),
        (8, "ipopt"),
        (8, "fatrop"),
        (8, "newton"),
    ]
    for row in report["game"]:
        assert {"agents", "solver", "warm_median_ms", "warm_p90_ms", "fallbacks"} <= set(row)
        assert 0 < row["warm_median_ms"] <= row["warm_p90_ms"] and row["fallbacks"] >= 0
    # Every solver replays every state after the first: 2 x 14 of swap-sym, 9 of the 2 s circle-8 loop.
    assert [row["warm_solves"] for row in report["game"]] == [28, 28, 28, 9, 9, 9]
    assert [(case["agents"], case["steps"]) for case in report["control_cycle"]] == [(2, 10), (4, 10), (8, 10)]
    for case in report["control_cycle"]:
        assert case["mppi_cycle"]["count"] == case["game"]["count"] == case["steps"] - 1
        assert 0 < case["mppi_cycle"]["median_ms"] <= case["mppi_cycle"]["p90_ms"]
    assert "table_1" not in report and report["machine"]["cores"] >= 1
