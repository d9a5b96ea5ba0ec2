"""``benchmarks/swapping_planners_step.py`` runs end to end and writes the JSON its docstring promises (no timing).

It runs in this process (``main``), so that the planners it builds can be followed: every planner of
every case plans exactly the replayed problems of agent 0's closed loop, in order, once.
"""

import json

PLANNERS = ("mppi", "casadi_mpc", "convex_qp")


def test_swapping_planners_benchmark_writes_every_planner_next_to_mppi(tmp_path, bench, planners_built):
    script = bench("swapping_planners_step")
    built, replays = planners_built(script)
    out = tmp_path / "swapping_planners.json"
    assert script.main(["--quick", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["settings"]["quick"] is True
    assert report["settings"]["episode"]["scenario"] == "swap-sym"
    assert report["settings"]["planners"][0] == "mppi"
    assert set(report["settings"]["planners"]) >= set(PLANNERS)
    # --quick: one round, the first 10 problems of one closed loop, replayed by a fresh planner of
    # every kind at each lambda (interleaved, so built lambda by lambda).
    (replayed,) = replays
    assert report["replayed_steps"] == 10 <= len(replayed)
    assert [(name, value) for name, value, _ in built] == [
        (name, value) for value in (0.0, 5.0) for name in report["settings"]["planners"]
    ]
    for _, _, problems in built:
        assert len(problems) == 10 and all(a is b for a, b in zip(problems, replayed))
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
        assert 0 < case["warm_median_ms"] <= case["warm_p90_ms"] <= case["warm_max_ms"]
        mppi = next(c for c in cases if (c["planner"], c["lambda"]) == ("mppi", case["lambda"]))
        assert case["mppi_warm_median_ms"] == mppi["warm_median_ms"]  # the same run's mppi
        assert case["ratio_to_mppi"] == case["warm_median_ms"] / case["mppi_warm_median_ms"]
    assert report["machine"]["cores"] >= 1
    assert report["machine"]["load_average_start"] is not None
