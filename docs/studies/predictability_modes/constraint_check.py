"""Issue 13: where the constrained lexicographic rule's constraint binds, on recorded samples.

Records every lexicographic importance step of seed 0 per experiment (``timing.record``) and reports,
for the steps whose lambda* is the bracket's top and for the others: their share, the weighted task
cost's change ``(E_{w(lambda*)}[J] - E_{w(0)}[J]) / (slack * (median J - min J))`` (1: the constraint
binds; <= 0: the weighting is no worse for the task than task-only MPPI's), and the Pearson
correlation of J and K over the step's samples.

    .venv/bin/python docs/studies/predictability_modes/constraint_check.py [experiments]

Writes ``constraint_check.json``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from pa_compare.costs import predictability_modes as modes
from planners.mppi.planner import softmax_temperature

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from timing import EXPERIMENTS, record  # noqa: E402 - the same recorded calls as the timing study


def summary(experiment: str) -> dict[str, object]:
    used, tops, correlations = [], [], []
    for config, mode, task, kl, _controls in record(experiment):

        def temperature_of(costs, config=config):
            return softmax_temperature(config, costs)

        found = modes.constrained_lambda(mode.slack, task, kl, temperature_of)
        base = modes.softmax_weights(task, temperature_of(task))
        combined = task + found * kl
        weights = modes.softmax_weights(combined, temperature_of(combined))
        used.append((weights @ task - base @ task) / (mode.slack * (np.median(task) - task.min())))
        top = modes.WEIGHT_SHIFT_BRACKET[1] * modes.robust_spread(task) / modes.robust_spread(kl)
        tops.append(np.isclose(found, top, rtol=1e-12, atol=0.0))  # the rule's order of operations: 1 ulp off
        correlations.append(float(np.corrcoef(task, kl)[0, 1]))
    used, tops, correlations = np.array(used), np.array(tops), np.array(correlations)
    out: dict[str, object] = {"steps": int(tops.size), "share_at_top": float(tops.mean())}
    for name, mask in (("at_top", tops), ("below_top", ~tops)):
        if mask.any():
            out[name] = {
                "budget_used_median": float(np.median(used[mask])),
                "share_no_worse_than_task_only": float(np.mean(used[mask] <= 0)),
                "correlation_median": float(np.median(correlations[mask])),
            }
    return out


def main(argv: list[str] | None = None) -> int:
    names = (argv if argv is not None else sys.argv[1:]) or list(EXPERIMENTS)
    results = {name: summary(name) for name in names}
    for name, result in results.items():
        print(name, json.dumps(result), flush=True)
    (HERE / "constraint_check.json").write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
