"""``pa_compare.recording.variant_grid``: the panel layout of the multi-scenario figures, checked on a
real matplotlib figure (where each comparison panel sits in the grid)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402

from pa_compare.recording.variant_grid import VariantGrid, draw_comparison_column, variant_grid  # noqa: E402

LOGS = {
    ("b", "mppi", 2.5): "b mppi 2.5",
    ("b", "mppi", 0.0): "b mppi 0",
    ("a", "qp", 0.0): "a qp 0",
    ("a", "mppi", 0.0): "a mppi 0",
}
HEADLINE = {("a", "mppi", 0.0): (1.0, 0.5, 2), ("b", "qp", 2.5): (2.0, 0.0, 1)}


def test_the_layout_keeps_first_seen_order_and_compares_only_several_planners_with_a_headline():
    layout = variant_grid(LOGS, HEADLINE)
    assert layout == VariantGrid(("b", "a"), ("mppi", "qp"), (2.5, 0.0), compare=True)
    assert layout.rows == [("b", "mppi"), ("b", "qp"), ("a", "mppi"), ("a", "qp")]
    assert layout.columns == 3
    assert not variant_grid(LOGS, None).compare and variant_grid(LOGS, None).columns == 2
    one = {key: log for key, log in LOGS.items() if key[1] == "mppi"}
    assert not variant_grid(one, HEADLINE).compare
    with pytest.raises(ValueError, match="logs: nothing to draw"):
        variant_grid({}, HEADLINE)


def test_panels_are_every_logged_variant_row_by_row_and_missing_ones_stay_empty():
    panels = list(variant_grid(LOGS, HEADLINE).panels(LOGS))
    assert panels == [
        (0, 0, "b", "mppi", 2.5, "b mppi 2.5"),
        (0, 1, "b", "mppi", 0.0, "b mppi 0"),
        (2, 1, "a", "mppi", 0.0, "a mppi 0"),
        (3, 1, "a", "qp", 0.0, "a qp 0"),
    ]


@pytest.mark.parametrize("per_panel", [1, 2])
def test_the_comparison_column_spans_each_scenarios_planner_rows(per_panel):
    layout = variant_grid(LOGS, HEADLINE)
    figure = plt.figure()
    grid = figure.add_gridspec(per_panel * len(layout.rows), layout.columns)
    title = draw_comparison_column(figure, grid, layout, HEADLINE, "PE (m^2)", "sweep", 100.0, per_panel)
    assert title == "sweep\nlast column: PE (m^2) per planner against lambda (mean +- std over runs)"
    spans = [(axis.get_subplotspec().rowspan, axis.get_subplotspec().colspan) for axis in figure.axes]
    span = per_panel * 2  # two planners per scenario
    assert spans == [(range(0, span), range(2, 3)), (range(span, 2 * span), range(2, 3))]
    assert [axis.get_title() for axis in figure.axes] == ["b: PE (m^2) per planner", "a: PE (m^2) per planner"]
    # Each scenario's panel has its own headline points, scaled by 100: b's qp at 2.5, a's mppi at 0.
    for axis, (lambda_value, mean) in zip(figure.axes, ((2.5, 200.0), (0.0, 100.0))):
        (errorbar,) = axis.containers
        line = errorbar.lines[0]
        assert list(line.get_xdata()) == [lambda_value] and list(line.get_ydata()) == [mean]
    plt.close(figure)


def test_without_a_comparison_nothing_is_drawn_and_the_title_stays():
    layout = variant_grid(LOGS, None)
    figure = plt.figure()
    grid = figure.add_gridspec(len(layout.rows), layout.columns)
    assert draw_comparison_column(figure, grid, layout, None, "PE", "sweep") == "sweep"
    assert figure.axes == []
    plt.close(figure)
