"""Table 2 with a planner column: one block per planner beside the paper's numbers (hand-built rows)."""

from __future__ import annotations

from pa_compare.families.road.experiment import table_2_markdown
from pa_compare.families.road.metrics import ROAD_METRICS

# (planner, lambda) -> deadlock flag and distance of its two runs.
RUNS = {
    ("mppi", 0.0): ((1.0, 10.0), (0.0, 30.0)),
    ("mppi", 5.0): ((0.0, 40.0), (0.0, 40.0)),
    ("other", 0.0): ((1.0, 5.0), (1.0, 5.0)),
}


def _rows(planners=("mppi", "other")) -> list[dict[str, object]]:
    base = {name: 0.0 for name in ROAD_METRICS}
    return [
        {
            **base,
            "scenario": "t-junction",
            "planner": planner,
            "lambda": value,
            "seed": seed,
            "deadlock": flag,
            "distance_m": distance,
        }
        for (planner, value), runs in RUNS.items()
        if planner in planners
        for seed, (flag, distance) in enumerate(runs)
    ]


def _block(text: str, heading: str) -> str:
    return text.split(f"### {heading}\n")[1].split("###")[0].split("## ")[0]


def test_two_planners_give_one_block_each_beside_the_papers_numbers():
    text = table_2_markdown(_rows(), "title")
    mppi, other = _block(text, "t-junction, mppi"), _block(text, "t-junction, other")
    assert "| metric | mppi lambda=0 (2 runs) | mppi lambda=5 (2 runs) |" in mppi and "other" not in mppi
    assert "| Dlk (%) | 50.0 | 0.0 |" in mppi and "| Dist (m) | 20 +- 10 | 40 +- 0 |" in mppi
    assert "| metric | other lambda=0 (2 runs) |" in other and "| Dlk (%) | 100.0 |" in other
    paper = _block(text, "t-junction, the paper's numbers (its MPPI planner)")
    assert "| Dlk (%) | 30 | 0 | 0 |" in paper and "| PE (m^2) | 1.366 +- 1.126 |" in paper
    assert text.index("### t-junction, mppi") < text.index("### t-junction, other") < text.index("the paper's numbers")
    assert "| other | 0 | 2 |" in text and "## Paper, Table 2" in text


def test_one_planner_has_no_planner_headings():
    text = table_2_markdown(_rows(("mppi",)), "title")
    assert "### t-junction, mppi" not in text and "other" not in text
    assert next(line for line in text.splitlines() if line.startswith("| Dlk (%) |")) == "| Dlk (%) | 50.0 | 0.0 |"
