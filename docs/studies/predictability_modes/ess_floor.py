"""Issue 13, a remedy measured, not adopted: the constrained lexicographic rule with an ESS floor.

The ``constrained`` rule (the default) bounds the importance-weighted task cost only. Under an
absolute softmax temperature a large lambda also sharpens the weights, and where the KL agrees with
the task the sharp weighting meets the task constraint: lambda* runs to the bracket's top and the
step averages one sample (t-junction, ``ess.py``). This study adds a second constraint with no new
parameter, ``ESS(w(lambda)) >= ESS(w(0))`` (no narrower average than task-only MPPI's), by wrapping
``pa_compare.costs.predictability_modes.constrained_lambda`` in this process:
``lambda = min(lambda*, the largest lambda meeting the floor)`` (bisection on ``log lambda`` as the
rule's own). It is measured on the judged experiments, so choosing it from these numbers would tune
on them: docs/design.md reports it as a candidate only.

    .venv/bin/python docs/studies/predictability_modes/ess_floor.py [--runs 5] [experiments]

Writes ``ess_floor.json`` (the per-seed metrics of each experiment; measured with ``--runs 5
single-agent t-junction`` and ``--runs 10 swap-sym``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from pa_compare.costs import predictability_modes as modes
from pa_compare.experiment.sweep import Run

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from ess import episode  # noqa: E402 - the same episodes as the ESS study

METRICS = (
    "reached_goal",
    "time_to_goal_s",
    "t_belief_0p5_s",
    "mean_prediction_kl",
    "planning_effort",
    "planning_effort_aligned",
    "collision",
    "deadlock",
    "distance_m",
    "mean_abs_acc",
)


def floored(original):
    def constrained_lambda(slack, task_costs, kl_costs, temperature_of, saturation=None):
        found = original(slack, task_costs, kl_costs, temperature_of, saturation)
        if found == 0.0:
            return 0.0
        finite = np.isfinite(task_costs) & np.isfinite(kl_costs)
        task, kl = task_costs[finite], kl_costs[finite]

        def ess_at(weight):
            combined = task + weight * kl if weight > 0 else task
            return modes.effective_sample_size(modes.softmax_weights(combined, temperature_of(combined)))

        floor = ess_at(0.0)
        if ess_at(found) >= floor:
            return found
        unit = modes.robust_spread(task) / modes.robust_spread(kl) if modes.robust_spread(task) > 0 else None
        low = modes.WEIGHT_SHIFT_BRACKET[0] * (unit if unit else found / modes.WEIGHT_SHIFT_BRACKET[1])
        high = found
        if ess_at(low) < floor:
            return 0.0
        while high / low > modes.WEIGHT_SHIFT_RESOLUTION:  # ess(low) >= floor > ess(high)
            middle = math.sqrt(low * high)
            if ess_at(middle) >= floor:
                low = middle
            else:
                high = middle
        return low

    return constrained_lambda


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("experiments", nargs="*", default=["single-agent", "swap-sym", "t-junction"])
    args = parser.parse_args(argv)
    original = modes.constrained_lambda
    modes.constrained_lambda = floored(original)
    out: dict[str, list[dict[str, float]]] = {}
    try:
        for experiment in args.experiments:
            started = time.perf_counter()
            rows = []
            for seed in range(args.runs):
                metrics = episode(experiment, Run(experiment, "mppi", modes.DEFAULT_SLACK, seed, seed, "lexicographic"))
                rows.append({key: float(metrics[key]) for key in METRICS if key in metrics})
            out[experiment] = rows
            means = {key: np.nanmean([row[key] for row in rows]) for key in rows[0]}
            print(
                f"{experiment} ({args.runs} seeds, {time.perf_counter() - started:.0f} s): "
                + ", ".join(f"{key} {value:.4g}" for key, value in means.items()),
                flush=True,
            )
    finally:
        modes.constrained_lambda = original
    path = HERE / "ess_floor.json"  # merged per experiment: a rerun of some replaces only those
    merged = json.loads(path.read_text()) if path.is_file() else {}
    merged.update(out)
    path.write_text(json.dumps(merged, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
