"""The multi-agent figure: executed paths of every agent, one panel per (scenario, planner, lambda).

Rows are (scenario, planner), columns lambda values. Each agent has its own colour; circles mark the
starts, stars the goals, crosses a collision. The panel title carries the headline numbers of that
run. With several planners a last column compares them: the headline metric (PE) per planner against
lambda, mean +- std over runs, one panel per scenario.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display is needed or assumed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pa_compare.core.types import MultiAgentEpisodeLog  # noqa: E402
from pa_compare.families.swapping.metrics import ccw_pass_fraction, min_separation_m, pair_distances  # noqa: E402
from pa_compare.recording.figures import save_figure  # noqa: E402
from pa_compare.recording.variant_grid import draw_comparison_column, variant_grid  # noqa: E402


def paths_figure(
    logs: Mapping[tuple[str, str, float], MultiAgentEpisodeLog],
    path: Path,
    title: str = "",
    headline: Mapping[tuple[str, str, float], tuple[float, float, int]] | None = None,
    headline_label: str = "PE (m^2)",
    headline_scale: float = 1.0,
) -> Path:
    """Draw ``logs`` keyed by (scenario, planner, lambda) and save a PNG.

    Args:
        headline: (scenario, planner, lambda) -> (mean, std, count) of the headline metric over the
            runs; drawn against lambda per planner in a last column when ``logs`` has several planners.
        headline_label: the headline metric's name and unit, e.g. ``PE (m^2)``.
        headline_scale: the factor from the metric to ``headline_label``'s unit (100: percent).
    """
    layout = variant_grid(logs, headline)
    figure = plt.figure(figsize=(4.2 * layout.columns, 4.2 * len(layout.rows)))
    grid = figure.add_gridspec(len(layout.rows), layout.columns)
    for row, column, scenario, planner, value, log in layout.panels(logs):
        axis = figure.add_subplot(grid[row, column])
        _draw_paths(axis, log)
        passes = ccw_pass_fraction(log)
        side = "-" if np.isnan(passes) else f"{passes:.0%} CCW"
        axis.set_title(
            f"{scenario}, {planner} lambda={value:g}\nmin sep {min_separation_m(log):.2f} m, passes {side}",
            fontsize=9,
        )
    title = draw_comparison_column(figure, grid, layout, headline, headline_label, title, headline_scale)
    return save_figure(figure, path, title)


def _draw_paths(axis, log: MultiAgentEpisodeLog) -> None:
    colours = plt.get_cmap("tab10")(np.arange(log.num_agents) % 10)
    for agent in range(log.num_agents):
        positions = log.states[:, agent, :2]
        axis.plot(positions[:, 0], positions[:, 1], color=colours[agent], linewidth=1.6)
        axis.plot(*positions[0], marker="o", color=colours[agent])
        axis.plot(*log.goals[agent], marker="*", markersize=12, color=colours[agent])
    touching = pair_distances(log) < 2.0 * log.agent_radius_m
    first, second = np.triu_indices(log.num_agents, k=1)
    for step, pair in zip(*np.nonzero(touching)):
        middle = 0.5 * (log.states[step, first[pair], :2] + log.states[step, second[pair], :2])
        axis.plot(*middle, marker="x", color="red", markersize=9)
    axis.set_aspect("equal", adjustable="datalim")
    axis.grid(alpha=0.3)
    axis.set(xlabel="x (m)", ylabel="y (m)")
