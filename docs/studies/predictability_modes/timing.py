"""Issue 13: what one lexicographic importance step costs, per rule, on recorded samples.

Records every ``mode_importance_step`` call (the task cost ``J``, the KL ``K``, the samples and the
planner's config) of one lexicographic episode per experiment (seed 0), then times, interleaved in
this one process over the same recorded calls, the step of the ``constrained`` rule (default), of the
``ess`` rule (before) and the plain ``importance_step`` on ``J`` (task-only MPPI's weighting, the
reference). Per experiment: the median over the passes of the mean time per call, and the ratios.
Timings on the shared machine are noisy: compare the ratios, and read the load printed with them.

    .venv/bin/python docs/studies/predictability_modes/timing.py [--passes 5] [single-agent swap-sym t-junction]

Writes ``timing.json`` (both sides of each ratio, the load average, the call counts).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import planners.mppi.planner as mppi
from pa_compare.costs.predictability_modes import PredictabilityMode
from pa_compare.experiment.sweep import Run

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from ess import episode  # noqa: E402 - the same episodes as the ESS study

EXPERIMENTS = ("single-agent", "swap-sym", "t-junction")


def record(experiment: str) -> list[tuple]:
    """The ``(config, mode, task, kl, controls)`` of every lexicographic importance step of seed 0."""
    calls: list[tuple] = []
    original = mppi.mode_importance_step

    def recording(config, mode, task, kl, controls, weights_out, closeness=0.0, floor=0.0):
        calls.append((config, mode, task.copy(), kl.copy(), controls.copy()))
        return original(config, mode, task, kl, controls, weights_out, closeness, floor)

    mppi.mode_importance_step = recording
    # The road planner imported the name: patch its copy too.
    import planners.mppi.road_planner as road

    road_original = road.mode_importance_step
    road.mode_importance_step = recording
    try:
        episode(experiment, Run(experiment, "mppi", 0.2, 0, 0, "lexicographic"))
    finally:
        mppi.mode_importance_step = original
        road.mode_importance_step = road_original
    return calls


def time_calls(calls: list[tuple], rule: str) -> float:
    """Mean seconds per call of one rule over ``calls``."""
    started = time.perf_counter()
    for config, mode, task, kl, controls in calls:
        weights = np.empty(task.shape[0])
        if rule == "task":
            mppi.importance_step(config, task, controls, weights)
        else:
            mppi.mode_importance_step(config, replace(mode, lexicographic_rule=rule), task, kl, controls, weights)
    return (time.perf_counter() - started) / len(calls)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--passes", type=int, default=5)
    parser.add_argument("experiments", nargs="*", default=list(EXPERIMENTS))
    args = parser.parse_args(argv)
    assert PredictabilityMode("lexicographic").lexicographic_rule == "constrained"
    out: dict[str, dict] = {}
    for experiment in args.experiments:
        calls = record(experiment)
        rules = ("constrained", "ess", "task")
        times: dict[str, list[float]] = {rule: [] for rule in rules}
        for _ in range(args.passes):  # interleaved: every pass times each rule once
            for rule in rules:
                times[rule].append(time_calls(calls, rule))
        median = {rule: float(np.median(values)) for rule, values in times.items()}
        out[experiment] = {
            "calls": len(calls),
            "samples": int(calls[0][2].shape[0]),
            "ms_per_call": {rule: 1e3 * value for rule, value in median.items()},
            "ratio_constrained_over_task": median["constrained"] / median["task"],
            "ratio_ess_over_task": median["ess"] / median["task"],
            "ratio_constrained_over_ess": median["constrained"] / median["ess"],
            "passes_ms": {rule: [1e3 * value for value in values] for rule, values in times.items()},
            "load_average": os.getloadavg(),
        }
        row = out[experiment]
        print(
            f"{experiment}: {row['calls']} calls of {row['samples']} samples; ms per call "
            + ", ".join(f"{rule} {value:.3f}" for rule, value in row["ms_per_call"].items())
            + f"; constrained / task {row['ratio_constrained_over_task']:.2f}, ess / task "
            f"{row['ratio_ess_over_task']:.2f}; load {os.getloadavg()[0]:.1f}",
            flush=True,
        )
    (HERE / "timing.json").write_text(json.dumps(out, indent=1))
    print("wrote", HERE / "timing.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
