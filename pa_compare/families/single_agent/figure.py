"""The paper-style single-agent figure: trajectories and the observer's belief in the true goal."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt  # noqa: E402

from pa_compare.core.types import EpisodeLog  # noqa: E402

matplotlib.use("Agg")  # files only; no display is needed or assumed


LINE_STYLES = ("-", "--", ":", "-.", (0, (5, 1, 1, 1, 1, 1)), (0, (1, 3)))


def single_agent_figure(
    logs: Mapping[str, EpisodeLog], path: Path, title: str = "", groups: Mapping[str, str] | None = None
) -> Path:
    """Draw the figure for ``logs`` (label -> episode, in legend order) and save it as a PNG.

    ``groups`` (label -> planner name) gives every planner its own line style, and colours run
    through the viridis map within each planner (by lambda, in legend order); without it every
    line is solid and the colours run over all labels.
    """
    if not logs:
        raise ValueError("logs: nothing to draw")
    first = next(iter(logs.values()))
    figure, (paths_axis, normalised_axis, absolute_axis) = plt.subplots(
        1, 3, figsize=(16.5, 4.8), gridspec_kw={"width_ratios": [1.25, 1, 1]}
    )
    true_name = first.goal_names[first.true_goal_index]
    for (colour, style), (label, log) in zip(_styles(list(logs), groups), logs.items()):
        line = {"color": colour, "linestyle": style, "label": label}
        paths_axis.plot(log.states[:, 0], log.states[:, 1], linewidth=1.8, **line)
        belief = log.beliefs[:, log.true_goal_index]
        normalised = log.times_s / max(log.times_s[-1], log.dt_s)
        normalised_axis.plot(normalised, belief, **line)
        absolute_axis.plot(log.times_s, belief, **line)
    for index, (goal, name) in enumerate(zip(first.goals, first.goal_names)):
        marker = "*" if index == first.true_goal_index else "o"
        paths_axis.plot(*goal, marker=marker, markersize=14, color="crimson" if marker == "*" else "grey")
        paths_axis.annotate(name, goal, textcoords="offset points", xytext=(8, 6), fontsize=12)
    paths_axis.plot(*first.states[0, :2], marker="s", color="black")
    paths_axis.set(xlabel="x (m)", ylabel="y (m)", title="Executed paths")
    paths_axis.set_aspect("equal", adjustable="datalim")
    paths_axis.grid(alpha=0.3)
    for axis, xlabel in ((normalised_axis, "normalised time"), (absolute_axis, "time (s)")):
        axis.axhline(0.5, color="grey", linestyle=":", linewidth=1)
        axis.set(xlabel=xlabel, ylabel=f"belief in {true_name}", ylim=(-0.02, 1.02))
        axis.grid(alpha=0.3)
    normalised_axis.set_title(f"Observer belief in {true_name} (normalised time)")
    absolute_axis.set_title(f"Observer belief in {true_name}")
    if title:
        figure.suptitle(title)
    # Outside the panels, so that many variants never hide a path.
    columns = 1 if len(logs) <= 16 else 2
    figure.legend(
        *paths_axis.get_legend_handles_labels(),
        loc="center left",
        bbox_to_anchor=(1.0, 0.5),
        fontsize=8,
        ncol=columns,
        frameon=False,
    )
    figure.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(figure)
    return path


def _styles(labels: list[str], groups: Mapping[str, str] | None) -> list[tuple[object, object]]:
    """``(colour, line style)`` per label: one style per group, viridis within each group."""
    group_of = {label: (groups or {}).get(label, "") for label in labels}
    order = list(dict.fromkeys(group_of.values()))
    members = {group: [label for label in labels if group_of[label] == group] for group in order}
    styles = []
    for label in labels:
        group = group_of[label]
        peers = members[group]
        position = peers.index(label) / max(len(peers) - 1, 1)
        colour = plt.get_cmap("viridis")(0.92 * position)
        styles.append((colour, LINE_STYLES[order.index(group) % len(LINE_STYLES)]))
    return styles
