"""Issue 13: lambda_t / lambda* per MPPI iteration on swap-sym, and where the rule binds.

Runs swap-sym episodes in this process (the ``Run`` of ``pa-compare run``, seeds given) with
``MPPIPlanner._iterate_mode`` and ``mode_importance_step`` wrapped (the originals are called and their
results returned), and keeps per iteration: the agent, its distance to the other agent's predicted
position, the closeness, the conflict floor, the lambda used, the rule's own branch
(``weight_shift_search`` / ``constrained_search``: ``top`` = the bracket's top, else the criterion
binds) and lambda over the bracket's top, the J-K correlation over the samples. ``--hysteresis off``:
the rule of before (no floor)::

    .venv/bin/python docs/studies/predictability_modes/lambda_trace.py adaptive --seeds 0,1,2 --hysteresis off

Writes ``lambda_trace/<mode>_<on|off>.json`` (the per-iteration records and the summary) and prints
the summary: the share of iterations where the rule binds, their distance to the other agent (median,
and the share while it approaches: the distance falls from the agent's previous iteration), the
rule's lambda over the bracket's top there (median), the lambda used and the rule's own while the
agents close in from 9 to 4 m (median, 10 %) and elsewhere, and the share of iterations the floor
binds in. ``--summarise`` recomputes the summary of a stored JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

import planners.mppi.planner as mppi
from pa_compare.costs import predictability_modes as modes
from pa_compare.experiment.sweep import Run
from pa_compare.families.swapping.episode import run_multi_agent_episode

HERE = Path(__file__).resolve().parent


def trace(kind: str, seeds: list[int]) -> list[dict]:
    records: list[dict] = []
    context: dict = {}
    iterate, step = mppi.MPPIPlanner._iterate_mode, mppi.mode_importance_step

    def wrapped_iterate(self, problem, tables, kernel_state, inputs):
        context["planner"] = id(self)
        obstacles = problem.obstacles
        context["distance"] = (
            float(np.linalg.norm(obstacles.centres[0] - problem.state[:2], axis=-1).min())
            if obstacles is not None
            else float("nan")
        )
        return iterate(self, problem, tables, kernel_state, inputs)

    def wrapped_step(config, mode, task, kl, controls, weights_out, closeness=0.0, floor=0.0):
        nominal, ess, weight = step(config, mode, task, kl, controls, weights_out, closeness, floor)

        def temperature_of(costs):
            return mppi.softmax_temperature(config, costs)

        if mode.kind == "adaptive":
            own, branch = modes.weight_shift_search(mode.rho, task, kl, temperature_of, mode.saturation)
            own *= 1.0 + mode.conflict_gain * closeness
        else:
            own, branch = modes.constrained_search(mode.slack, task, kl, temperature_of, mode.saturation)
        top = modes.WEIGHT_SHIFT_BRACKET[1] * modes.robust_spread(task) / modes.robust_spread(kl)
        records.append(
            {
                "planner": context["planner"],
                "distance_m": context["distance"],
                "closeness": float(closeness),
                "floor": float(floor),
                "lambda": float(weight),
                "own_lambda": float(own),
                "branch": branch,
                "top": float(top),
                "correlation": float(np.corrcoef(task, kl)[0, 1]),
            }
        )
        return nominal, ess, weight

    mppi.MPPIPlanner._iterate_mode, mppi.mode_importance_step = wrapped_iterate, wrapped_step
    parameter = modes.DEFAULT_RHO if kind == "adaptive" else modes.DEFAULT_SLACK
    episodes = []
    try:
        for seed in seeds:
            records.clear()
            metrics, _ = run_multi_agent_episode(Run("swap-sym", "mppi", parameter, seed, seed, kind))
            order = list(dict.fromkeys(r["planner"] for r in records))
            for r in records:
                r["agent"] = order.index(r.pop("planner"))
            episodes.append(
                {"seed": seed, "planning_effort": float(metrics["planning_effort"]), "records": list(records)}
            )
    finally:
        mppi.MPPIPlanner._iterate_mode, mppi.mode_importance_step = iterate, step
    return episodes


def summary(episodes: list[dict]) -> dict:
    binds, approaching, distance, ratio, floor_binds, lambdas_approach, own_approach = [], [], [], [], [], [], []
    for episode in episodes:
        for agent in (0, 1):
            rs = [r for r in episode["records"] if r["agent"] == agent]
            d = np.array([r["distance_m"] for r in rs])
            closing = np.r_[False, np.diff(d) < 0]
            for r, close in zip(rs, closing):
                bound = r["branch"] != "top"
                binds.append(bound)
                floor_binds.append(r["floor"] > r["own_lambda"])
                if bound:
                    approaching.append(bool(close))
                    distance.append(r["distance_m"])
                    ratio.append(r["own_lambda"] / r["top"])
                if close and 4.0 <= r["distance_m"] <= 9.0:
                    lambdas_approach.append(r["lambda"])
                    own_approach.append(r["own_lambda"])
    return {
        "iterations": len(binds),
        "share_rule_binds": float(np.mean(binds)),
        "binding_share_while_approaching": float(np.mean(approaching)) if approaching else float("nan"),
        "binding_distance_m_median": float(np.median(distance)) if distance else float("nan"),
        "binding_own_lambda_over_top_median": float(np.median(ratio)) if ratio else float("nan"),
        "share_floor_binds": float(np.mean(floor_binds)),
        "approach_4_to_9_m_lambda_used_median": float(np.median(lambdas_approach)),
        "approach_4_to_9_m_lambda_used_p10": float(np.percentile(lambdas_approach, 10)),
        "approach_4_to_9_m_rule_lambda_median": float(np.median(own_approach)),
        "outside_approach_lambda_used_median": float(
            np.median([r["lambda"] for e in episodes for r in e["records"] if not 4.0 <= r["distance_m"] <= 9.0])
        ),
        "planning_effort": [e["planning_effort"] for e in episodes],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("mode", choices=("adaptive", "lexicographic"))
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--hysteresis", choices=("on", "off"), default="on")
    parser.add_argument("--summarise", action="store_true", help="re-summarise the stored JSON, run nothing")
    args = parser.parse_args(argv)
    out = HERE / "lambda_trace" / f"{args.mode}_{args.hysteresis}.json"
    if args.summarise:
        result = json.loads(out.read_text())
        result["summary"] = summary(result["episodes"])
        out.write_text(json.dumps(result) + "\n")
        print(args.mode, args.hysteresis, json.dumps(result["summary"]))
        return 0
    modes.DEFAULT_CONFLICT_HYSTERESIS = args.hysteresis == "on"
    episodes = trace(args.mode, [int(s) for s in args.seeds.split(",")])
    result = {"mode": args.mode, "hysteresis": args.hysteresis, "summary": summary(episodes), "episodes": episodes}
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(result) + "\n")
    print(args.mode, args.hysteresis, json.dumps(result["summary"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
