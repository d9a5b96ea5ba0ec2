"""Saving matplotlib figures (the one place that picks the backend: Agg, no screen needed), and the
planner-comparison panel the experiment figures share."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np

matplotlib.use("Agg")  # files only; no display is needed or assumed


def save_figure(figure, path: Path, title: str = "", dpi: int = 100) -> Path:
    """Title, lay out and write ``figure`` as a PNG at ``path`` (folders created), then close it."""
    if title:
        heading = figure.suptitle(title)
        # tight_layout leaves the suptitle out of its layout, so a title of two lines covered the top
        # row's panel titles: keep the panels below the title's measured height instead.
        title_height = heading.get_window_extent(figure.canvas.get_renderer()).height / figure.bbox.height
        figure.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - title_height - 0.004))
    else:
        figure.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=dpi)
    plt.close(figure)
    return path


def draw_headline(
    axis,
    headline: Mapping[tuple[str, str, float], tuple[float, float, int]],
    scenario: str,
    planners: Sequence[str],
    label: str,
    scale: float = 1.0,
) -> None:
    """One line per planner: the headline metric's mean (+- std as error bars) against lambda.

    Args:
        headline: (scenario, planner, lambda) -> (mean, std, count) over the runs; groups without a
            value (count 0) are left out.
        scale: multiplies means and stds, e.g. 100 for a share of runs in percent.
    """
    colours = plt.get_cmap("tab10")(np.arange(len(planners)) % 10)
    for colour, planner in zip(colours, planners):
        points = sorted(
            (value, mean, std)
            for (name, other, value), (mean, std, count) in headline.items()
            if name == scenario and other == planner and count > 0
        )
        if not points:
            continue
        values, means, stds = (np.array(column, dtype=float) for column in zip(*points))
        axis.errorbar(values, scale * means, yerr=scale * stds, marker="o", capsize=3, color=colour, label=planner)
    axis.set_title(f"{scenario}: {label} per planner", fontsize=9)
    axis.set(xlabel="lambda", ylabel=label)
    axis.grid(alpha=0.3)
    axis.legend(fontsize=8, loc="best")
