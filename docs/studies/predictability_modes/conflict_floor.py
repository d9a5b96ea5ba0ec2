"""Issue 13, the conflict floor: lambda may not fall while the conflict grows (``predictability_modes.
conflict_floor``), against the rule alone per iteration (the rule of before).

Runs the adaptive and/or lexicographic mode of one experiment through the CLI in this process (one
worker: the setting is the module's ``DEFAULT_CONFLICT_HYSTERESIS``, which a spawned worker would not
see) with the seeds of ``pareto.py``, into ``conflict_floor/<on|off>/<experiment>/<mode>/results.csv``,
and counts the plan calls whose floor is > 0 and the iterations where it binds (lambda = floor > the
rule's own lambda), in ``floor.json`` beside it::

    .venv/bin/python docs/studies/predictability_modes/conflict_floor.py run swap-sym --modes adaptive
    .venv/bin/python docs/studies/predictability_modes/conflict_floor.py run t-junction --hysteresis off
    .venv/bin/python docs/studies/predictability_modes/conflict_floor.py compare

``compare`` prints, per experiment and variant, mean +- sample std over seeds of the summary columns
of ``pareto.py``, the paired per-seed PE difference against each fixed lambda (mean, sd, paired t,
seeds above), and the single agent's goals per seed; writes ``conflict_floor.json``.
"""

from __future__ import annotations

import argparse
import collections
import csv
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

import planners.mppi.planner as mppi
from pa_compare.costs import predictability_modes as modes

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from pareto import EXPERIMENTS, read_rows, value, variants  # noqa: E402 - the same seeds and columns


def out_dir(hysteresis: bool, name: str, kind: str) -> Path:
    return HERE / "conflict_floor" / ("on" if hysteresis else "off") / name / kind


def run(name: str, hysteresis: bool, kinds: list[str]) -> None:
    from pa_compare.cli import main

    modes.DEFAULT_CONFLICT_HYSTERESIS = hysteresis
    counts: collections.Counter = collections.Counter()
    floor_of, step = modes.conflict_floor, mppi.mode_importance_step
    import planners.mppi.road_planner as road

    road_step = road.mode_importance_step

    def counted_floor(mode, closeness, previous_closeness, previous_lambda):
        found = floor_of(mode, closeness, previous_closeness, previous_lambda)
        counts["calls"] += 1
        counts["calls_with_floor"] += found > 0
        return found

    def counted_step(original):
        def wrapped(config, mode, task, kl, controls, weights_out, closeness=0.0, floor=0.0):
            nominal, ess, weight = original(config, mode, task, kl, controls, weights_out, closeness, floor)
            counts["iterations"] += 1
            if floor > 0:  # the rule's own lambda at this iteration: the same call without the floor
                _, _, own = original(config, mode, task, kl, controls, np.empty_like(weights_out), closeness, 0.0)
                counts["iterations_floor_binds"] += bool(floor > own)
            return nominal, ess, weight

        return wrapped

    modes.conflict_floor = counted_floor
    mppi.mode_importance_step, road.mode_importance_step = counted_step(step), counted_step(road_step)
    for kind in kinds:
        counts.clear()
        folder = out_dir(hysteresis, name, kind)
        argv = ["run", name, "--runs", str(EXPERIMENTS[name]["runs"]), "--predictability", kind]
        argv += ["--no-record", "--workers", "1", "--out", str(folder)]
        started = time.perf_counter()
        status = main(argv)
        elapsed = time.perf_counter() - started
        (folder / "floor.json").write_text(json.dumps(dict(counts), indent=2) + "\n")
        print(f"{name} {kind} hysteresis {hysteresis}: {elapsed:.0f} s, status {status}, {dict(counts)}", flush=True)


def paired(rows, reference) -> dict:
    """Per-seed PE difference ``rows - reference`` (same seeds): mean, sd, paired t, seeds above."""
    by_seed = {int(r["seed"]): value(r, "planning_effort") for r in reference}
    diffs = np.array([value(r, "planning_effort") - by_seed[int(r["seed"])] for r in rows])
    sd = float(diffs.std(ddof=1))
    return {
        "mean": float(diffs.mean()),
        "sd": sd,
        "t": float(diffs.mean() / (sd / math.sqrt(diffs.size))) if sd > 0 else float("nan"),
        "above": int((diffs > 0).sum()),
        "n": int(diffs.size),
    }


def compare() -> dict:
    report: dict = {}
    for name, spec in EXPERIMENTS.items():
        stored = variants(read_rows(name))
        rows = {
            f"{mode} {lam:g}" + (" (pareto.py, default)" if mode != "fixed" else ""): g
            for (mode, lam), g in stored.items()
        }
        before = HERE / name / "results_modes_before_conflict_floor.csv"
        if before.is_file():  # the stored rows of the rule of before (no floor), moved out of results.csv
            with open(before, newline="") as handle:
                old = [row for row in csv.DictReader(handle) if row["status"] == "ok"]
            rows.update({f"{mode} {lam:g} (before, stored)": g for (mode, lam), g in variants(old).items()})
        for setting in ("on", "off"):
            for kind in ("adaptive", "lexicographic"):
                folder = out_dir(setting == "on", name, kind)
                if (folder / "results.csv").is_file():
                    for (mode, _), group in variants(read_rows(str(folder.relative_to(HERE)))).items():
                        rows[f"{mode} floor {setting}"] = group
        fixed = {lam: g for (mode, lam), g in stored.items() if mode == "fixed"}
        columns = (spec["task"][0], *spec["summary"], "planning_effort_aligned", "mean_abs_acc")
        entry: dict = {}
        print(f"\n## {name}")
        for label, group in rows.items():
            stats: dict = {"runs": len(group)}
            for column in columns:
                values = np.array([value(r, column) for r in group])
                values = values[np.isfinite(values)]
                stats[column] = [
                    float(values.mean()),
                    float(values.std(ddof=1)) if values.size > 1 else 0.0,
                    int(values.size),
                ]
            stats["paired_pe_vs_fixed"] = {f"{lam:g}": paired(group, g) for lam, g in fixed.items()}
            if name == "single-agent":
                by_seed = {lam: {r["seed"]: r for r in fixed[lam]} for lam in (0.0, 10.0)}
                stats["goals_per_seed"] = {
                    "reaches_b": int(sum(value(r, "reached_goal") == 1 for r in group)),
                    "belief_0p5_by_lambda_10": int(
                        sum(
                            value(r, "t_belief_0p5_s") <= value(by_seed[10.0][r["seed"]], "t_belief_0p5_s")
                            for r in group
                        )
                    ),
                    "kl_below_lambda_0": int(
                        sum(
                            value(r, "mean_prediction_kl") < value(by_seed[0.0][r["seed"]], "mean_prediction_kl")
                            for r in group
                        )
                    ),
                    "of": len(group),
                }
            entry[label] = stats
            cells = " ".join(f"{c}={stats[c][0]:.4g}+-{stats[c][1]:.2g}" for c in columns if stats[c][2])
            pairs = " ".join(
                f"vs{lam}:{p['mean']:+.4f}(t {p['t']:.1f}, {p['above']}/{p['n']} above)"
                for lam, p in stats["paired_pe_vs_fixed"].items()
            )
            print(
                f"{label}: runs {len(group)} {cells}\n    paired PE {pairs}"
                + (f" goals {stats.get('goals_per_seed')}" if name == "single-agent" else "")
            )
        report[name] = entry
    (HERE / "conflict_floor.json").write_text(json.dumps(report, indent=1) + "\n")
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    runner = sub.add_parser("run")
    runner.add_argument("experiment", choices=list(EXPERIMENTS))
    runner.add_argument("--modes", default="adaptive,lexicographic")
    runner.add_argument("--hysteresis", choices=("on", "off"), default="on")
    sub.add_parser("compare")
    args = parser.parse_args(argv)
    if args.command == "run":
        run(args.experiment, args.hysteresis == "on", args.modes.split(","))
    else:
        compare()
    return 0


if __name__ == "__main__":
    sys.exit(main())
