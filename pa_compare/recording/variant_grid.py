"""The layout of the multi-scenario families' figures (swapping, road): one panel per (scenario,
planner, lambda) variant, rows (scenario, planner) and columns lambda, and with several planners a
last column comparing them (``pa_compare.recording.figures.draw_headline``, one panel per scenario).

The family ``figure`` modules draw the panels; this module only lays them out (it does not import
matplotlib: it calls methods of the figure and grid it is given).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from pa_compare.recording.figures import draw_headline

#: (scenario, planner, lambda) -> (mean, std, count) of a headline metric over the runs.
Headline = Mapping[tuple[str, str, float], tuple[float, float, int]]


@dataclass(frozen=True)
class VariantGrid:
    """Which variants a figure shows, in first-seen order of its logs' keys.

    Attributes:
        scenarios, planners, lambdas: the distinct scenarios, planners and lambda values.
        compare: whether the figure has the planner-comparison column (several planners and a headline).
    """

    scenarios: tuple[str, ...]
    planners: tuple[str, ...]
    lambdas: tuple[float, ...]
    compare: bool

    @property
    def rows(self) -> list[tuple[str, str]]:
        """The panel rows: every (scenario, planner), scenario-major."""
        return [(scenario, planner) for scenario in self.scenarios for planner in self.planners]

    @property
    def columns(self) -> int:
        """One column per lambda, and the comparison column if there is one."""
        return len(self.lambdas) + int(self.compare)

    def panels(self, logs: Mapping[tuple[str, str, float], Any]) -> Iterator[tuple[int, int, str, str, float, Any]]:
        """``(row, column, scenario, planner, lambda, log)`` of every variant ``logs`` holds, row by row;
        a (scenario, planner, lambda) without a log leaves its panel empty."""
        for row, (scenario, planner) in enumerate(self.rows):
            for column, value in enumerate(self.lambdas):
                log = logs.get((scenario, planner, value))
                if log is not None:
                    yield row, column, scenario, planner, value, log


def variant_grid(logs: Mapping[tuple[str, str, float], Any], headline: Headline | None) -> VariantGrid:
    """The layout of ``logs`` keyed by (scenario, planner, lambda); ``ValueError`` naming ``logs`` if empty."""
    if not logs:
        raise ValueError("logs: nothing to draw")
    planners = tuple(dict.fromkeys(key[1] for key in logs))
    return VariantGrid(
        scenarios=tuple(dict.fromkeys(key[0] for key in logs)),
        planners=planners,
        lambdas=tuple(dict.fromkeys(key[2] for key in logs)),
        compare=len(planners) > 1 and headline is not None,
    )


def draw_comparison_column(
    figure,
    grid,
    layout: VariantGrid,
    headline: Headline | None,
    label: str,
    title: str,
    scale: float = 1.0,
    grid_rows_per_panel: int = 1,
) -> str:
    """Draw the last column (when ``layout.compare``): per scenario, spanning its planners' rows, the
    headline metric per planner against lambda. Returns ``title``, with a line saying what the
    column shows when it is drawn.

    Args:
        figure, grid: the matplotlib figure and its ``GridSpec`` (``grid_rows_per_panel`` grid rows per
            panel row, e.g. 2 for a scene above a time series).
        label: the headline metric's name and unit; scale: the factor to that unit (100: percent).
    """
    if not layout.compare:
        return title
    span = grid_rows_per_panel * len(layout.planners)
    for index, scenario in enumerate(layout.scenarios):
        axis = figure.add_subplot(grid[index * span : (index + 1) * span, -1])
        draw_headline(axis, headline, scenario, list(layout.planners), label, scale=scale)
    return f"{title}\nlast column: {label} per planner against lambda (mean +- std over runs)"
