"""Results tables: the columns of a run's row, how values are written and read back, and the summary.

Rows are appended by ``pa_compare.experiment.results_store`` (atomically, one per finished run). The summary is
mean +- std over runs per (scenario, planner, lambda), like the paper's tables (the value alone over one run).
"""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

#: Columns that identify a run, then its outcome; the metrics sit between them in a results table.
#: ``predictability`` (issue 13) is the mode; tables written before it have no such column and
#: cannot be resumed (``--fresh``).
KEY_COLUMNS: tuple[str, ...] = ("scenario", "planner", "lambda", "predictability", "seed", "run_index")
STATUS_COLUMN = "status"
ERROR_COLUMN = "error"
STATUS_OK = "ok"
STATUS_FAILED = "failed"
#: Columns read back as text; ``seed`` and ``run_index`` as integers; every other column as a float.
TEXT_COLUMNS: frozenset[str] = frozenset({"scenario", "planner", "predictability", STATUS_COLUMN, ERROR_COLUMN})
INTEGER_COLUMNS: frozenset[str] = frozenset({"seed", "run_index"})


def result_columns(metric_columns: Sequence[str]) -> tuple[str, ...]:
    """The header of a results table: key columns, status, the metrics, and the error message last."""
    return (*KEY_COLUMNS, STATUS_COLUMN, *metric_columns, ERROR_COLUMN)


def format_value(value: object) -> str:
    """How a value is written to a results table: booleans as 0/1, NaN as ``nan``, None as empty."""
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        # repr round-trips a float exactly, so a resumed sweep matches its planned lambdas.
        return "nan" if math.isnan(value) else repr(float(value))
    return str(value)


def parse_row(row: Mapping[str, str]) -> dict[str, object]:
    """A results-table row as written by ``format_value``, read back: text, integers, floats (NaN for empty)."""
    parsed: dict[str, object] = {}
    for key, value in row.items():
        if key in TEXT_COLUMNS:
            parsed[key] = value
        elif value == "":
            parsed[key] = float("nan")
        elif key in INTEGER_COLUMNS:
            parsed[key] = int(float(value))
        else:
            parsed[key] = float(value)
    return parsed


def read_results(path: Path, ok_only: bool = False) -> list[dict[str, object]]:
    """Rows of a results CSV in file order (see ``parse_row``); ``ok_only`` drops failed runs."""
    with Path(path).open(newline="") as handle:
        rows = [parse_row(row) for row in csv.DictReader(handle)]
    if ok_only:
        rows = [row for row in rows if row.get(STATUS_COLUMN, STATUS_OK) == STATUS_OK]
    return rows


def variant_planner(row: Mapping[str, object]) -> str:
    """A row's planner as summaries show it: ``mppi``, or ``mppi-adaptive`` for a non-fixed mode
    (``pa_compare.experiment.sweep.Run.variant_planner``)."""
    mode = str(row.get("predictability", "fixed") or "fixed")
    return str(row["planner"]) if mode == "fixed" else f"{row['planner']}-{mode}"


def summarise(rows: Iterable[Mapping[str, object]], metrics: Sequence[str]) -> list[dict[str, object]]:
    """Mean, std and count of every metric per (scenario, planner, lambda), NaNs left out; a non-fixed
    predictability mode is its own planner (``variant_planner``), its lambda its parameter.

    Returns one dict per group, ordered by scenario, planner and lambda, with keys ``scenario``,
    ``planner``, ``lambda``, ``runs`` and, per metric, ``(mean, std, count)`` tuples.
    """
    groups: dict[tuple, list[Mapping[str, object]]] = defaultdict(list)
    for row in rows:
        groups[(row["scenario"], variant_planner(row), float(row["lambda"]))].append(row)
    summary = []
    for (scenario, planner, lambda_value), members in sorted(groups.items()):
        entry: dict[str, object] = {
            "scenario": scenario,
            "planner": planner,
            "lambda": lambda_value,
            "runs": len(members),
        }
        for metric in metrics:
            values = np.array([float(member[metric]) for member in members], dtype=float)
            finite = values[np.isfinite(values)]
            if finite.size:
                entry[metric] = (float(finite.mean()), float(finite.std()), int(finite.size))
            else:
                entry[metric] = (float("nan"), float("nan"), 0)
        summary.append(entry)
    return summary


def summary_cell(
    statistics: tuple[float, float, int], runs: int, mean_format: str = ".3f", std_format: str = ".3f"
) -> str:
    """One summary cell from a metric's ``(mean, std, count)`` over a group of ``runs`` runs.

    ``mean +- std`` over several values, the value alone over one (its std would always read 0),
    ``-`` over none; ``(n/N)`` is appended when only ``n`` of the ``N`` runs had a value (e.g. a time
    to goal when some runs never arrived).
    """
    mean, std, count = statistics
    if count == 0:
        return "-"
    cell = f"{mean:{mean_format}}" if count == 1 else f"{mean:{mean_format}} +- {std:{std_format}}"
    if count < runs:
        cell += f" ({count}/{runs})"
    return cell


def markdown_table(summary: Sequence[Mapping[str, object]], metrics: Mapping[str, str]) -> str:
    """A paper-style markdown table: one row per group, one ``summary_cell`` per metric.

    Args:
        metrics: column name -> header label.
    """
    header = ["planner", "lambda", "runs", *metrics.values()]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for entry in summary:
        cells = [str(entry["planner"]), f"{entry['lambda']:g}", str(entry["runs"])]
        cells += [summary_cell(entry[metric], int(entry["runs"])) for metric in metrics]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
