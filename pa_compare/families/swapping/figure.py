"""The multi-agent figure: executed paths of every agent, one panel per (scenario, lambda).

Rows are scenarios, columns lambda values. Each agent has its own colour; circles mark the starts,
stars the goals, crosses a collision. The panel title carries the headline numbers of that run.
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


def paths_figure(logs: Mapping[tuple[str, str, float], MultiAgentEpisodeLog], path: Path, title: str = "") -> Path:
    """Draw ``logs`` keyed by (scenario, planner, lambda) and save a PNG."""
    if not logs:
        raise ValueError("logs: nothing to draw")
    scenarios = list(dict.fromkeys(key[0] for key in logs))
    columns = list(dict.fromkeys(key[1:] for key in logs))
    figure, axes = plt.subplots(
        len(scenarios), len(columns), figsize=(4.2 * len(columns), 4.2 * len(scenarios)), squeeze=False
    )
    for row, scenario in enumerate(scenarios):
        for column, (planner, value) in enumerate(columns):
            axis = axes[row, column]
            log = logs.get((scenario, planner, value))
            if log is None:
                axis.set_visible(False)
                continue
            _draw_paths(axis, log)
            passes = ccw_pass_fraction(log)
            side = "-" if np.isnan(passes) else f"{passes:.0%} CCW"
            axis.set_title(
                f"{scenario}, {planner} lambda={value:g}\nmin sep {min_separation_m(log):.2f} m, passes {side}",
                fontsize=9,
            )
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
