"""The road figure: per (scenario, planner, lambda), the lanes, each vehicle's path with footprints
every second, and below it every vehicle's speed over time (a deadlock is both speeds at zero).

Rows are (scenario, planner), columns lambda values. With several planners a last column compares
them: the headline metric (the deadlock rate) per planner against lambda, one panel per scenario."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display is needed or assumed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from pa_compare.core.roads import Polyline  # noqa: E402
from pa_compare.core.types import RoadEpisodeLog  # noqa: E402
from pa_compare.families.road.metrics import deadlock, describe_priority_first, priority_first, vehicle_corners  # noqa: E402
from pa_compare.recording.figures import save_figure  # noqa: E402
from pa_compare.recording.variant_grid import draw_comparison_column, variant_grid  # noqa: E402

FOOTPRINT_EVERY_S = 1.0
FRAME_MARGIN_M = 12.0


def road_figure(
    logs: Mapping[tuple[str, str, float], RoadEpisodeLog],
    path: Path,
    title: str = "",
    headline: Mapping[tuple[str, str, float], tuple[float, float, int]] | None = None,
    headline_label: str = "deadlock rate (%)",
    headline_scale: float = 100.0,
) -> Path:
    """Draw ``logs`` keyed by (scenario, planner, lambda) and save a PNG.

    Args:
        headline: (scenario, planner, lambda) -> (mean, std, count) of the headline metric over the
            runs; drawn against lambda per planner in a last column when ``logs`` has several planners.
        headline_label, headline_scale: its name and unit, and the factor to that unit (100: percent).
    """
    layout = variant_grid(logs, headline)
    rows = len(layout.rows)
    figure = plt.figure(figsize=(5.0 * layout.columns, 6.4 * rows))
    grid = figure.add_gridspec(2 * rows, layout.columns, height_ratios=[2.2, 1.0] * rows)
    for row, column, scenario, planner, value, log in layout.panels(logs):
        top, bottom = figure.add_subplot(grid[2 * row, column]), figure.add_subplot(grid[2 * row + 1, column])
        _draw_scene(top, log)
        who = describe_priority_first(priority_first(log))
        top.set_title(
            f"{scenario}, {planner} lambda={value:g}\n{'deadlock' if deadlock(log) else 'no deadlock'}, {who}",
            fontsize=9,
        )
        _draw_speeds(bottom, log)
    title = draw_comparison_column(
        figure, grid, layout, headline, headline_label, title, headline_scale, grid_rows_per_panel=2
    )
    return save_figure(figure, path, title)


def _colours(count: int) -> np.ndarray:
    return plt.get_cmap("tab10")(np.arange(count) % 10)


def _draw_scene(axis, log: RoadEpisodeLog) -> None:
    for lane in log.network.lanes:
        axis.add_patch(Polygon(lane.polygon, closed=True, facecolor="0.9", edgecolor="0.6", linewidth=0.6))
    colours = _colours(log.num_vehicles)
    corners = vehicle_corners(log)
    every = max(int(round(FOOTPRINT_EVERY_S / log.dt_s)), 1)
    for i in range(log.num_vehicles):
        positions = log.states[:, i, :2]
        axis.plot(positions[:, 0], positions[:, 1], color=colours[i], linewidth=1.4, label=log.vehicle_names[i])
        for step in range(0, log.num_steps + 1, every):
            alpha = 0.15 + 0.6 * step / max(log.num_steps, 1)
            axis.add_patch(Polygon(corners[step, i], closed=True, facecolor=colours[i], alpha=alpha, edgecolor="none"))
    # Frame the interaction: the starts and the conflict points, not the whole drive past the goals.
    points = [log.states[0, :, :2]]
    for first, _, first_s, _ in log.conflicts:
        points.append(Polyline(log.reference_paths[first]).pose_at(np.array([first_s]))[0])
    span = np.vstack(points)
    low, high = span.min(axis=0) - FRAME_MARGIN_M, span.max(axis=0) + FRAME_MARGIN_M
    axis.set_xlim(low[0], high[0])
    axis.set_ylim(low[1], high[1])
    axis.set_aspect("equal")
    axis.legend(fontsize=8, loc="best")
    axis.set(xlabel="x (m)", ylabel="y (m)")


def _draw_speeds(axis, log: RoadEpisodeLog) -> None:
    colours = _colours(log.num_vehicles)
    for i in range(log.num_vehicles):
        axis.plot(log.times_s, log.states[:, i, 3], color=colours[i], label=log.vehicle_names[i])
    axis.axhline(log.deadlock_speed_mps, color="0.5", linestyle=":", linewidth=1.0)
    axis.set(xlabel="time (s)", ylabel="speed (m/s)")
    axis.grid(alpha=0.3)


def table_3_paths_figure(
    scenes: Mapping[str, Sequence[tuple[float, RoadEpisodeLog, np.ndarray | None]]],
    pooled: Mapping[float, tuple[float, float]],
    path: Path,
    title: str,
) -> Path:
    """Table 3's figure: per scene the ego's executed path per lambda over the human's (dashed) and the replayed
    vehicles' tracks (grey); last panel: human L2 (m) and collisions (%) per lambda over all scenes.

    Args:
        scenes: scene -> ``(lambda, log, human positions or None)`` per variant.
        pooled: lambda -> (mean human L2, collision share) over all scenes.
    """
    import math

    count = len(scenes) + 1
    columns = min(count, 3)
    lines = math.ceil(count / columns)
    figure, axes = plt.subplots(lines, columns, figsize=(5 * columns, 4 * lines), squeeze=False)
    colours = plt.get_cmap("viridis")
    lambdas = sorted({value for entries in scenes.values() for value, _, _ in entries})
    for axis, (scene, entries) in zip(axes.flat, scenes.items()):
        log, human = entries[0][1], entries[0][2]
        for lane in log.network.lanes:
            axis.plot(*lane.left.T, color="0.85", lw=0.6)
            axis.plot(*lane.right.T, color="0.85", lw=0.6)
        for j in range(log.replayed_states.shape[1]):
            track = log.replayed_states[:, j, :2]
            axis.plot(track[:, 0], track[:, 1], color="0.5", lw=0.8, alpha=0.7)
        if human is not None:
            axis.plot(human[:, 0], human[:, 1], "k--", lw=1.5, label="human", zorder=5)
        for value, variant_log, _ in sorted(entries, key=lambda item: item[0]):
            shade = colours(lambdas.index(value) / max(len(lambdas) - 1, 1))
            positions = variant_log.states[:, 0, :2]
            axis.plot(positions[:, 0], positions[:, 1], color=shade, lw=1.8, label=f"lambda={value:g}")
        axis.set_title(scene, fontsize=9)
        axis.set_aspect("equal", adjustable="datalim")
        axis.legend(fontsize=7)
    axis = axes.flat[len(scenes)]
    xs = sorted(pooled)
    axis.bar(np.arange(len(xs)) - 0.2, [pooled[x][0] for x in xs], 0.4, label="human L2 (m)")
    axis.bar(np.arange(len(xs)) + 0.2, [100 * pooled[x][1] for x in xs], 0.4, label="collisions (%)")
    axis.set_xticks(np.arange(len(xs)), [f"lambda={x:g}" for x in xs])
    axis.legend(fontsize=8)
    axis.set_title("all scenes")
    for extra in list(axes.flat)[count:]:
        extra.axis("off")
    figure.suptitle(title, fontsize=10)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path
