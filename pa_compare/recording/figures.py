"""Saving matplotlib figures: the one place that picks the backend (Agg, no screen needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt  # noqa: E402

matplotlib.use("Agg")  # files only; no display is needed or assumed


def save_figure(figure, path: Path, title: str = "", dpi: int = 100) -> Path:
    """Title, lay out and write ``figure`` as a PNG at ``path`` (folders created), then close it."""
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=dpi)
    plt.close(figure)
    return path
