"""``benchmarks/road_planners_step.py`` runs end to end and writes the JSON its docstring promises (no timing).

It runs in this process (``main``), so that the planners it builds can be followed: every planner of
every case plans exactly the replayed problems of the ego's closed loop of its scene, in order, once.
"""

import json


def test_road_planners_benchmark_writes_every_planner_next_to_mppi(tmp_path, bench, planners_built):
    script = bench("road_planners_step")
    built, replays = planners_built(script)
    out = tmp_path / "road_planners.json"
    assert script.main(["--quick", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["settings"]["quick"] is True
    assert report["settings"]["planners"] == ["mppi", "casadi_mpc", "convex_qp"]
    # --quick: one round; per case (others, lambda) a fresh planner of every kind replays the ego's
    # problems of that scene's closed loop (1 other vehicle: t-junction, 2: t-junction-3).
    assert [len(problems) for problems in replays] == [report["replayed_steps"][str(others + 1)] for others in (1, 2)]
    assert all(len(problems) > 1 for problems in replays)
    cases_in_order = [(others, value) for others in (1, 2) for value in (0.0, 5.0)]
    assert [(name, value) for name, value, _ in built] == [
        (name, value) for _, value in cases_in_order for name in report["settings"]["planners"]
    ]
    for index, (_, _, problems) in enumerate(built):
        replayed = replays[cases_in_order[index // len(report["settings"]["planners"])][0] - 1]
        assert len(problems) == len(replayed) and all(a is b for a, b in zip(problems, replayed))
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
        assert 0 < case["warm_median_ms"] <= case["warm_p90_ms"] <= case["warm_max_ms"]
        mppi = next(
            c for c in cases if (c["planner"], c["others"], c["lambda"]) == ("mppi", case["others"], case["lambda"])
        )
        assert case["mppi_warm_median_ms"] == mppi["warm_median_ms"]  # the same run's mppi
        assert case["ratio_to_mppi"] == case["warm_median_ms"] / case["mppi_warm_median_ms"]
        assert case["meets_target"] == (case["ratio_to_mppi"] <= case["target_ratio"])
    assert report["machine"]["cores"] >= 1
