"""Predictability modes (issue 13): task performance against predictability, per experiment.

For every experiment, the fixed-lambda sweep as a curve and the adaptive and lexicographic modes (at
the one set of defaults, ``pa_compare.costs.predictability_modes``) as points, mean over seeds, with
the per-seed values faint behind them. Runs through the CLI (``pa-compare run``), so every run is an
ordinary sweep run in ``docs/studies/predictability_modes/<experiment>/results.csv`` (resumable: a
second call only runs what is missing)::

    .venv/bin/python docs/studies/predictability_modes/pareto.py            # run what is missing, plot
    .venv/bin/python docs/studies/predictability_modes/pareto.py --plot-only
    .venv/bin/python docs/studies/predictability_modes/pareto.py --workers 2

Figures: ``<experiment>_pareto.png`` (two panels: task metric against mean_prediction_kl, and against
PE; copied to ``docs/images/predictability_modes_<experiment>.png``), and ``summary.md`` (the means per
variant). Every experiment runs at the modes' one set of defaults (rho 0.3, slack 0.2; ``pa_compare.costs.predictability_modes``).
"""

from __future__ import annotations

import argparse
import csv
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[2]
IMAGES = REPO / "docs" / "images"

#: experiment -> (scenario, fixed lambdas, seeds, task metric, its label, extra metrics for the summary)
EXPERIMENTS: dict[str, dict] = {
    "single-agent": {
        "lambdas": "0,2,5,10,15,20,40",
        "runs": 5,
        "task": ("time_to_goal_s", "time to B (s)"),
        "summary": (
            "reached_goal",
            "t_belief_0p5_s",
            "mean_prediction_kl",
            "planning_effort",
            "final_belief_true_goal",
        ),
    },
    "swap-sym": {
        "lambdas": "0,2.5,5",
        "runs": 10,
        "task": ("time_to_goal_s", "time to goal (s)"),
        "summary": ("collision", "reached_fraction", "min_separation_m", "mean_prediction_kl", "planning_effort"),
    },
    "t-junction": {
        "lambdas": "0,2.5,5",
        "runs": 5,
        "task": ("distance_m", "distance travelled in 15 s (m, higher is better)"),
        "summary": ("deadlock", "collision", "min_gap_m", "time_to_goal_s", "mean_prediction_kl", "planning_effort"),
    },
}
PREDICTABILITY_AXES = (("mean_prediction_kl", "mean prediction KL (nats)"), ("planning_effort", "PE (m^2)"))
MODE_STYLE = {"adaptive": ("tab:orange", "s"), "lexicographic": ("tab:green", "D")}


def run_experiment(name: str, workers: int) -> None:
    spec = EXPERIMENTS[name]
    command = [
        str(REPO / ".venv" / "bin" / "pa-compare"),
        "run",
        name,
        "--lambdas",
        spec["lambdas"],
        "--runs",
        str(spec["runs"]),
        "--predictability",
        "fixed,adaptive,lexicographic",
        "--no-record",
        "--workers",
        str(workers),
        "--out",
        str(HERE / name),
    ]
    started = time.perf_counter()
    print("$", " ".join(command), flush=True)
    subprocess.run(command, check=True, cwd=REPO)
    print(f"{name}: {time.perf_counter() - started:.0f} s", flush=True)


def read_rows(name: str) -> list[dict[str, str]]:
    with open(HERE / name / "results.csv", newline="") as handle:
        return [row for row in csv.DictReader(handle) if row["status"] == "ok"]


def value(row: dict[str, str], column: str) -> float:
    text = row.get(column, "")
    try:
        return float(text)
    except ValueError:
        return float("nan")


def variants(rows: list[dict[str, str]]) -> dict[tuple[str, float], list[dict[str, str]]]:
    """``(mode, lambda column)`` -> its rows, fixed first in lambda order."""
    grouped: dict[tuple[str, float], list[dict[str, str]]] = {}
    for row in rows:
        grouped.setdefault((row.get("predictability") or "fixed", float(row["lambda"])), []).append(row)
    order = {"fixed": 0, "adaptive": 1, "lexicographic": 2}
    return dict(sorted(grouped.items(), key=lambda item: (order[item[0][0]], item[0][1])))


def mean(rows: list[dict[str, str]], column: str) -> float:
    values = np.array([value(row, column) for row in rows])
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else float("nan")


def plot(name: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spec = EXPERIMENTS[name]
    task, task_label = spec["task"]
    grouped = variants(read_rows(name))
    figure, axes = plt.subplots(1, 2, figsize=(11, 4.4))
    for axis, (column, label) in zip(axes, PREDICTABILITY_AXES):
        fixed = [(key, group) for key, group in grouped.items() if key[0] == "fixed"]
        xs = [mean(group, column) for _, group in fixed]
        ys = [mean(group, task) for _, group in fixed]
        for _, group in fixed:  # the seeds, faint
            axis.scatter(
                [value(r, column) for r in group], [value(r, task) for r in group], color="tab:blue", alpha=0.2, s=12
            )
        axis.plot(xs, ys, "-o", color="tab:blue", label="fixed lambda (mean over seeds)")
        # A variant whose task metric is NaN on every seed (never reached its goal) is drawn at the top.
        finite = [y for y in ys if np.isfinite(y)]
        ceiling = 1.1 * max(finite) if finite else 1.0
        for ((_, lam), _group), x, y in zip(fixed, xs, ys):
            text = f"{lam:g}" if np.isfinite(y) else f"{lam:g}: not reached"
            y = y if np.isfinite(y) else ceiling
            if text.endswith("reached"):
                axis.scatter([x], [y], marker="x", color="tab:red", s=50, zorder=5)
            axis.annotate(text, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8, color="tab:blue")
        for (mode, parameter), group in grouped.items():
            if mode == "fixed":
                continue
            colour, marker = MODE_STYLE[mode]
            axis.scatter(
                [value(r, column) for r in group], [value(r, task) for r in group], color=colour, alpha=0.25, s=14
            )
            what = "rho" if mode == "adaptive" else "slack"
            axis.scatter(
                [mean(group, column)],
                [mean(group, task)],
                color=colour,
                marker=marker,
                s=70,
                edgecolor="black",
                label=f"{mode} ({what} {parameter:g})",
                zorder=5,
            )
        axis.set_xlabel(label)
        axis.set_ylabel(task_label)
        axis.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    seeds = spec["runs"]
    better = "upper left" if name == "t-junction" else "lower left"
    figure.suptitle(f"{name}: task performance against predictability ({seeds} seeds; {better} is better)")
    figure.tight_layout()
    path = HERE / f"{name}_pareto.png"
    figure.savefig(path, dpi=110)
    plt.close(figure)
    # The copy the docs link to (docs/design.md, "Predictability modes").
    shutil.copyfile(path, IMAGES / f"predictability_modes_{name}.png")
    return path


def summary(names: list[str]) -> Path:
    lines = ["# Predictability modes: means over seeds (generated by pareto.py)", ""]
    for name in names:
        spec = EXPERIMENTS[name]
        columns = (spec["task"][0], *spec["summary"])
        lines += [f"## {name}", "", "| variant | runs | " + " | ".join(columns) + " |"]
        lines.append("|---" * (len(columns) + 2) + "|")
        for (mode, parameter), group in variants(read_rows(name)).items():
            label = f"{mode} {'lambda' if mode == 'fixed' else 'rho' if mode == 'adaptive' else 'slack'}={parameter:g}"
            cells = [f"{mean(group, column):.4g}" for column in columns]
            lines.append(f"| {label} | {len(group)} | " + " | ".join(cells) + " |")
        lines.append("")
    path = HERE / "summary.md"
    path.write_text("\n".join(lines))
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--plot-only", action="store_true", help="only redraw from the existing results")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("experiments", nargs="*", help=f"default: all of {', '.join(EXPERIMENTS)}")
    args = parser.parse_args(argv)
    unknown = [name for name in args.experiments if name not in EXPERIMENTS]
    if unknown:
        parser.error(f"unknown experiment(s) {', '.join(unknown)}; valid: {', '.join(EXPERIMENTS)}")
    args.experiments = args.experiments or list(EXPERIMENTS)
    for name in args.experiments:
        if not args.plot_only:
            run_experiment(name, args.workers)
        print("figure:", plot(name))
    print("summary:", summary([name for name in EXPERIMENTS if (HERE / name / "results.csv").is_file()]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
