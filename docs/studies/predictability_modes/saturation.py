"""Issue 13, the saturation rule: where the rule's criterion does not bind, the smallest lambda that
already gets ``saturation`` of what the bracket's top gets (``predictability_modes.weight_shift_search``,
``constrained_search``), against the bracket's top itself (saturation 1, the rule of before).

Runs the adaptive and lexicographic modes of one experiment through the CLI in this process (one
worker: the saturation is set on the module, ``DEFAULT_SATURATION``, which a spawned worker would not
see) with the seeds of ``pareto.py``, into ``saturation/<saturation>/<experiment>/<mode>/results.csv``, and
counts how often each branch of the two rules is taken (``branches.json`` beside it). Then compares
with ``<experiment>/results.csv`` (the fixed sweep and the rule of before, ``pareto.py``)::

    .venv/bin/python docs/studies/predictability_modes/saturation.py run swap-sym --modes adaptive
    .venv/bin/python docs/studies/predictability_modes/saturation.py run t-junction --saturation 1
    .venv/bin/python docs/studies/predictability_modes/saturation.py compare

``compare`` prints, per experiment and mode, mean +- sample std over seeds of PE (and the summary
columns of ``pareto.py``), and the per-seed paired difference of PE against the best fixed lambda
(lowest mean PE), and writes ``saturation.json``.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import time
from pathlib import Path

import numpy as np

from pa_compare.costs import predictability_modes as modes

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from pareto import EXPERIMENTS, mean, read_rows, value, variants  # noqa: E402 - the same seeds and columns


def out_dir(saturation: float, name: str, kind: str) -> Path:
    """One folder per mode: two processes may run the two modes of one experiment at once."""
    return HERE / "saturation" / f"{saturation:g}" / name / kind


def run(name: str, saturation: float, kinds: list[str]) -> None:
    from pa_compare.cli import main

    modes.DEFAULT_SATURATION = saturation
    counts: dict[str, collections.Counter] = {"adaptive": collections.Counter(), "lexicographic": collections.Counter()}
    weight_shift_search, constrained_search = modes.weight_shift_search, modes.constrained_search

    def counted_weight_shift(rho, task, kl, temperature_of, saturation=None):
        found, branch = weight_shift_search(rho, task, kl, temperature_of, saturation)
        counts["adaptive"][branch] += 1
        return found

    def counted_constrained(slack, task, kl, temperature_of, saturation=None):
        found, branch = constrained_search(slack, task, kl, temperature_of, saturation)
        counts["lexicographic"][branch] += 1
        return found

    # The planners reach both through the module's attributes (adaptive_lambda; mode_importance_step's
    # import at call time).
    modes.weight_shift_lambda, modes.constrained_lambda = counted_weight_shift, counted_constrained
    for kind in kinds:
        folder = out_dir(saturation, name, kind)
        argv = ["run", name, "--runs", str(EXPERIMENTS[name]["runs"]), "--predictability", kind]
        argv += ["--no-record", "--workers", "1", "--out", str(folder)]
        started = time.perf_counter()
        status = main(argv)
        elapsed = time.perf_counter() - started
        (folder / "branches.json").write_text(json.dumps(dict(counts[kind]), indent=2) + "\n")
        print(f"{name} {kind} saturation {saturation:g}: {elapsed:.0f} s, status {status}, {dict(counts[kind])}")


def compare(saturations: list[float]) -> dict:
    report: dict = {}
    for name, spec in EXPERIMENTS.items():
        columns = (spec["task"][0], *spec["summary"], "planning_effort_aligned", "mean_abs_acc")
        stored = variants(read_rows(name))
        fixed = {lam: group for (mode, lam), group in stored.items() if mode == "fixed"}
        best = min(fixed, key=lambda lam: mean(fixed[lam], "planning_effort"))
        seeds_of = {int(row["seed"]): value(row, "planning_effort") for row in fixed[best]}
        rows = {f"fixed {lam:g}": group for lam, group in fixed.items()}
        rows.update({f"{mode} (stored, before)": group for (mode, _), group in stored.items() if mode != "fixed"})
        for saturation in saturations:
            for kind in ("adaptive", "lexicographic"):
                folder = out_dir(saturation, name, kind)
                if (folder / "results.csv").is_file():
                    for (mode, _), group in variants(read_rows(str(folder.relative_to(HERE)))).items():
                        rows[f"{mode} saturation {saturation:g}"] = group
        entry = {"best_fixed_lambda": best, "variants": {}}
        print(f"\n## {name} (best fixed lambda by PE: {best:g})")
        for label, group in rows.items():
            stats = {}
            for column in columns:
                values = np.array([value(row, column) for row in group])
                values = values[np.isfinite(values)]
                stats[column] = [float(values.mean()), float(values.std(ddof=1))] if values.size > 1 else None
            paired = [value(row, "planning_effort") / seeds_of[int(row["seed"])] - 1.0 for row in group]
            stats["pe_paired_vs_best_fixed"] = [float(np.mean(paired)), float(np.std(paired, ddof=1))]
            stats["runs"] = len(group)
            if name == "single-agent":  # the goals, per seed: reaches B, belief by lambda 10's, KL below lambda 0's
                by_seed = {lam: {row["seed"]: row for row in fixed[lam]} for lam in (0.0, 10.0)}
                stats["goals_per_seed"] = {
                    "reaches_b": sum(value(row, "reached_goal") == 1 for row in group),
                    "belief_0p5_by_lambda_10": sum(
                        value(row, "t_belief_0p5_s") <= value(by_seed[10.0][row["seed"]], "t_belief_0p5_s")
                        for row in group
                    ),
                    "kl_below_lambda_0": sum(
                        value(row, "mean_prediction_kl") < value(by_seed[0.0][row["seed"]], "mean_prediction_kl")
                        for row in group
                    ),
                    "of": len(group),
                }
            entry["variants"][label] = stats
            cells = " ".join(
                f"{column}={stats[column][0]:.4g}+-{stats[column][1]:.2g}" if stats[column] else f"{column}=nan"
                for column in columns
            )
            pair = stats["pe_paired_vs_best_fixed"]
            goals = stats.get("goals_per_seed", "")
            print(f"{label:32s} n={len(group)} PE paired {100 * pair[0]:+.1f}+-{100 * pair[1]:.1f} % {goals} | {cells}")
        report[name] = entry
    (HERE / "saturation.json").write_text(json.dumps(report, indent=2) + "\n")
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("action", choices=("run", "compare"))
    parser.add_argument("experiment", nargs="?", choices=list(EXPERIMENTS))
    parser.add_argument("--saturation", type=float, default=0.9)
    parser.add_argument("--modes", default="adaptive,lexicographic")
    parser.add_argument("--compare-saturations", default="0.9,0.99,1")
    args = parser.parse_args(argv)
    if args.action == "run":
        if args.experiment is None:
            parser.error("run: name the experiment")
        run(args.experiment, modes.check_saturation(args.saturation), args.modes.split(","))
    else:
        compare([float(item) for item in args.compare_saturations.split(",")])
    return 0


if __name__ == "__main__":
    sys.exit(main())
