"""The paper-style single-agent figure: trajectories and the observer's belief in the true goal.

Three panels: the executed paths of every variant with both goals; the belief in the true goal
against normalised time (0 = start, 1 = end of that episode); and against absolute time.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import matplotlib

matplotlib.use("Agg")  # files only; no display is needed or assumed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pa_compare.types import EpisodeLog  # noqa: E402


def single_agent_figure(logs: Mapping[str, EpisodeLog], path: Path, title: str = "") -> Path:
    """Draw the figure for ``logs`` (label -> episode, in legend order) and save it as a PNG."""
    if not logs:
        raise ValueError("logs: nothing to draw")
    first = next(iter(logs.values()))
    figure, (paths_axis, normalised_axis, absolute_axis) = plt.subplots(
        1, 3, figsize=(15, 4.6), gridspec_kw={"width_ratios": [1.25, 1, 1]}
    )
    colours = plt.get_cmap("viridis")(np.linspace(0.0, 0.92, len(logs)))
    true_name = first.goal_names[first.true_goal_index]
    for colour, (label, log) in zip(colours, logs.items()):
        paths_axis.plot(log.states[:, 0], log.states[:, 1], color=colour, label=label, linewidth=1.8)
        belief = log.beliefs[:, log.true_goal_index]
        normalised = log.times_s / max(log.times_s[-1], log.dt_s)
        normalised_axis.plot(normalised, belief, color=colour, label=label)
        absolute_axis.plot(log.times_s, belief, color=colour, label=label)
    for index, (goal, name) in enumerate(zip(first.goals, first.goal_names)):
        marker = "*" if index == first.true_goal_index else "o"
        paths_axis.plot(*goal, marker=marker, markersize=14, color="crimson" if marker == "*" else "grey")
        paths_axis.annotate(name, goal, textcoords="offset points", xytext=(8, 6), fontsize=12)
    paths_axis.plot(*first.states[0, :2], marker="s", color="black")
    paths_axis.set(xlabel="x (m)", ylabel="y (m)", title="Executed paths")
    paths_axis.set_aspect("equal", adjustable="datalim")
    paths_axis.grid(alpha=0.3)
    paths_axis.legend(fontsize=8, loc="best")
    for axis, xlabel in ((normalised_axis, "normalised time"), (absolute_axis, "time (s)")):
        axis.axhline(0.5, color="grey", linestyle=":", linewidth=1)
        axis.set(xlabel=xlabel, ylabel=f"belief in {true_name}", ylim=(-0.02, 1.02))
        axis.grid(alpha=0.3)
    normalised_axis.set_title(f"Observer belief in {true_name} (normalised time)")
    absolute_axis.set_title(f"Observer belief in {true_name}")
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path
