"""Results tables: one CSV row per run, written as each run finishes, and the paper-style summary.

Rows are appended and flushed one at a time, so an interrupted sweep keeps every finished run.
The summary is mean +- std over runs per (scenario, planner, lambda), like the paper's tables.
"""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

KEY_COLUMNS: tuple[str, ...] = ("scenario", "planner", "lambda", "seed")


class ResultsWriter:
    """Appends rows to a CSV file with a fixed header, flushing after every row."""

    def __init__(self, path: Path, columns: Sequence[str]) -> None:
        self.path = Path(path)
        self.columns = tuple(columns)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("w", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=self.columns, extrasaction="raise")
        self._writer.writeheader()
        self._file.flush()

    def write(self, row: Mapping[str, object]) -> None:
        self._writer.writerow({name: _format(row[name]) for name in self.columns})
        self._file.flush()

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> "ResultsWriter":
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


def _format(value: object) -> object:
    if isinstance(value, (bool, np.bool_)):
        return int(value)
    if isinstance(value, float) and math.isnan(value):
        return "nan"
    return value


def read_results(path: Path) -> list[dict[str, object]]:
    """Rows of a results CSV, numbers parsed as floats (``nan`` included)."""
    with Path(path).open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    parsed = []
    for row in rows:
        parsed.append({key: (value if key in ("scenario", "planner") else float(value)) for key, value in row.items()})
    return parsed


def summarise(rows: Iterable[Mapping[str, object]], metrics: Sequence[str]) -> list[dict[str, object]]:
    """Mean, std and count of every metric per (scenario, planner, lambda), NaNs left out.

    Returns one dict per group, ordered by scenario, planner and lambda, with keys ``scenario``,
    ``planner``, ``lambda``, ``runs`` and, per metric, ``(mean, std, count)`` tuples.
    """
    groups: dict[tuple, list[Mapping[str, object]]] = defaultdict(list)
    for row in rows:
        groups[(row["scenario"], row["planner"], float(row["lambda"]))].append(row)
    summary = []
    for (scenario, planner, lambda_value), members in sorted(groups.items()):
        entry: dict[str, object] = {"scenario": scenario, "planner": planner, "lambda": lambda_value, "runs": len(members)}
        for metric in metrics:
            values = np.array([float(member[metric]) for member in members], dtype=float)
            finite = values[np.isfinite(values)]
            if finite.size:
                entry[metric] = (float(finite.mean()), float(finite.std()), int(finite.size))
            else:
                entry[metric] = (float("nan"), float("nan"), 0)
        summary.append(entry)
    return summary


def markdown_table(summary: Sequence[Mapping[str, object]], metrics: Mapping[str, str]) -> str:
    """A paper-style markdown table: one row per group, ``mean +- std`` per metric.

    Args:
        metrics: column name -> header label. A cell shows ``(n/N)`` when only ``n`` of the ``N`` runs
            had a value (e.g. a time to goal when some runs never arrived), and ``-`` when none had.
    """
    header = ["planner", "lambda", "runs", *metrics.values()]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for entry in summary:
        cells = [str(entry["planner"]), f"{entry['lambda']:g}", str(entry["runs"])]
        for metric in metrics:
            mean, std, count = entry[metric]
            if count == 0:
                cells.append("-")
                continue
            cell = f"{mean:.3f} +- {std:.3f}"
            if count < entry["runs"]:
                cell += f" ({count}/{entry['runs']})"
            cells.append(cell)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
