"""The summary table's cells: the value alone over one run, mean +- std over several, NaNs left out."""

from __future__ import annotations

import math

from pa_compare.experiment.results import markdown_table, summarise, summary_cell

METRICS = {"effort": "PE", "time": "time (s)"}


def _row(planner: str, lambda_value: float, seed: int, effort: float, time: float) -> dict[str, object]:
    return {
        "scenario": "single-agent",
        "planner": planner,
        "lambda": lambda_value,
        "seed": seed,
        "run_index": seed,
        "status": "ok",
        "effort": effort,
        "time": time,
    }


def _table_rows(table: str) -> dict[tuple[str, str], list[str]]:
    """(planner, lambda) -> that table row's cells after the two key cells (runs, then the metrics)."""
    rows = {}
    for line in table.splitlines()[2:]:
        cells = [cell.strip() for cell in line.strip("|").split("|")]
        rows[(cells[0], cells[1])] = cells[2:]
    return rows


ROWS = [
    # one run
    _row("mppi", 0.0, 0, 0.512, 16.0),
    # three runs, one without a time (never arrived)
    _row("mppi", 10.0, 0, 1.0, 20.0),
    _row("mppi", 10.0, 1, 2.0, 30.0),
    _row("mppi", 10.0, 2, 3.0, math.nan),
    # two runs, only one with a time
    _row("qp", 0.0, 0, 0.25, math.nan),
    _row("qp", 0.0, 1, 0.75, 12.5),
    # one run without a time
    _row("qp", 5.0, 0, 0.1, math.nan),
]


def test_a_cell_over_one_run_shows_the_value_alone_and_over_several_mean_and_std():
    table = markdown_table(summarise(ROWS, list(METRICS)), METRICS)
    assert table.splitlines()[:2] == ["| planner | lambda | runs | PE | time (s) |", "|---|---|---|---|---|"]
    assert _table_rows(table) == {
        ("mppi", "0"): ["1", "0.512", "16.000"],
        # effort over 1, 2, 3: mean 2, population std sqrt(2/3); time over 20 and 30 (the NaN left out)
        ("mppi", "10"): ["3", "2.000 +- 0.816", "25.000 +- 5.000 (2/3)"],
        # one time of two runs: the value alone, with the share of runs that had one
        ("qp", "0"): ["2", "0.500 +- 0.250", "12.500 (1/2)"],
        ("qp", "5"): ["1", "0.100", "-"],
    }


def test_summary_cell_formats():
    assert summary_cell((0.512, 0.0, 1), runs=1) == "0.512"
    assert summary_cell((0.512, 0.0, 1), runs=4) == "0.512 (1/4)"
    assert summary_cell((1.5, 0.5, 2), runs=2) == "1.500 +- 0.500"
    assert summary_cell((math.nan, math.nan, 0), runs=3) == "-"
    assert summary_cell((25.0, math.sqrt(125), 4), runs=4, mean_format=".4g", std_format=".2g") == "25 +- 11"
    assert summary_cell((25.0, 0.0, 1), runs=1, mean_format=".4g", std_format=".2g") == "25"
