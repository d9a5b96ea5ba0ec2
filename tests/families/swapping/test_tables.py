"""Table 1 with a planner column: one block per planner beside the paper's numbers (hand-built rows)."""

from __future__ import annotations

from pa_compare.families.swapping.experiment import PAPER_TABLE_1, table_1_markdown
from pa_compare.families.swapping.metrics import MULTI_AGENT_METRICS

# (planner, lambda) -> the PE of its two runs; Acc and Ang follow from it.
PE = {
    ("mppi", 0.0): (2.0, 1.0),
    ("mppi", 2.5): (0.5, 0.5),
    ("convex_qp", 0.0): (4.0, 2.0),
    ("convex_qp", 2.5): (1.0, 3.0),
}


def _rows() -> list[dict[str, object]]:
    base = {name: 0.0 for name in MULTI_AGENT_METRICS}
    return [
        {
            **base,
            "scenario": "swap-sym",
            "planner": planner,
            "lambda": value,
            "seed": seed,
            "planning_effort": pe,
            "mean_abs_acc": pe / 10.0,
            "mean_abs_ang_vel": pe / 100.0,
        }
        for (planner, value), values in PE.items()
        for seed, pe in enumerate(values)
    ]


def _line(text: str, start: str) -> str:
    return next(line for line in text.splitlines() if line.startswith(start))


def test_two_planners_give_one_block_each_beside_the_papers_numbers():
    text = table_1_markdown(_rows(), "title")
    assert "| planner | metric | lambda=0 | lambda=2.5 | lambda=5 |" in text
    paper = PAPER_TABLE_1["swap-sym"]["PE"]
    assert _line(text, "| paper | PE (m^2) |") == (
        f"| paper | PE (m^2) | {paper[0][0]:.3f} +- {paper[0][1]:.3f} | {paper[1][0]:.3f} +- {paper[1][1]:.3f} "
        f"| {paper[2][0]:.3f} +- {paper[2][1]:.3f} |"
    )
    # mean +- std (population std, like summarise) over the two runs; lambda 5 did not run: "-".
    assert _line(text, "| mppi | PE (m^2) |") == "| mppi | PE (m^2) | 1.500 +- 0.500 | 0.500 +- 0.000 | - |"
    assert _line(text, "| convex_qp | PE (m^2) |") == "| convex_qp | PE (m^2) | 3.000 +- 1.000 | 2.000 +- 1.000 | - |"
    assert (
        _line(text, "| convex_qp | Acc (m/s^2) |")
        == "| convex_qp | Acc (m/s^2) | 0.300 +- 0.100 | 0.200 +- 0.100 | - |"
    )
    assert _line(text, "| mppi | Ang (rad/s) |") == "| mppi | Ang (rad/s) | 0.015 +- 0.005 | 0.005 +- 0.000 | - |"
    # The blocks come in run order (mppi first), the paper's first of all.
    lines = text.splitlines()
    order = [lines.index(_line(text, f"| {name} | PE (m^2) |")) for name in ("paper", "mppi", "convex_qp")]
    assert order == sorted(order)
    # Every variant's full row, one table per planner.
    assert "### swap-sym, mppi" in text and "### swap-sym, convex_qp" in text
    mppi_block = text.split("### swap-sym, mppi")[1].split("###")[0]
    assert "| mppi | 2.5 | 2 |" in mppi_block and "convex_qp" not in mppi_block
    assert "## Paper, Table 1" in text


def test_one_planner_keeps_one_table_without_planner_headings():
    rows = [row for row in _rows() if row["planner"] == "mppi"]
    text = table_1_markdown(rows, "title")
    assert "###" not in text and "convex_qp" not in text
    assert "| mppi | 0 | 2 |" in text and "| mppi | PE (m^2) |" in text and "| paper | PE (m^2) |" in text
