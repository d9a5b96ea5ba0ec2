"""Issue 13: the effective sample size (ESS) of each predictability mode's importance weights.

Runs single-agent and swap-sym episodes in this process (the same ``Run`` as ``pa-compare run``
would, seeds ``0 .. runs-1``) with the MPPI weighting functions of ``planners.mppi.planner`` wrapped,
so every importance step of every agent is measured: the feasible-set size ``|F|`` and the ESS
``1 / sum w^2`` of the lexicographic weights, the ESS of the task stage's own softmax over ``F``
(what the task temperature would give on the same set), for the adaptive mode lambda_t, the two
spreads behind it and the ESS of the combined weights, and for the lexicographic ``constrained`` rule
lambda* and the ESS of its weights. Fixed lambda runs give the reference ESS.
Nothing is changed in the planners: the wrappers call the originals and return their results.
The modes run with the rules of before (``adaptive_rule="spread"`` at rho 0.5,
``lexicographic_rule="spread"`` and ``"ess"``) and with the defaults (``VARIANTS``); the results are in
docs/design.md, "Predictability modes".

    .venv/bin/python docs/studies/predictability_modes/ess.py [--runs 3] [--out ess.json]
        [--variants lexicographic,fixed] [single-agent swap-sym t-junction]

Prints one table per experiment (medians and 10/90 % over every importance step of the episodes,
warm-up iterations included) and writes the raw per-step arrays' summaries to JSON.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import numpy as np

import planners.mppi.planner as mppi
import planners.mppi.road_planner as road_mppi
from pa_compare.costs import predictability_modes as modes
from pa_compare.experiment.sweep import Run

HERE = Path(__file__).resolve().parent

#: The variants measured: (label, mode, lambda column, rule overrides of the PredictabilityMode).
#: ``before``: the rules of before (spread-relative lambda_t and KL temperature); ``now``: the defaults.
VARIANTS: tuple[tuple[str, str, float, dict], ...] = (
    ("fixed 0", "fixed", 0.0, {}),
    ("fixed 5", "fixed", 5.0, {}),
    ("adaptive before (spread, rho 0.5)", "adaptive", modes.SPREAD_RULE_RHO, {"adaptive_rule": "spread"}),
    (f"adaptive now (weight_shift, rho {modes.DEFAULT_RHO:g})", "adaptive", modes.DEFAULT_RHO, {}),
    (
        "lexicographic first rule (spread T_K)",
        "lexicographic",
        modes.DEFAULT_SLACK,
        {"lexicographic_rule": "spread"},
    ),
    ("lexicographic before (ESS T_K)", "lexicographic", modes.DEFAULT_SLACK, {"lexicographic_rule": "ess"}),
    ("lexicographic now (constrained)", "lexicographic", modes.DEFAULT_SLACK, {}),
)
EXPERIMENTS = ("single-agent", "swap-sym")
#: The closed-loop metrics kept per seed (mean in the printed table).
METRICS = ("planning_effort", "mean_prediction_kl", "time_to_goal_s", "t_belief_0p5_s", "collision", "deadlock")


def ess(weights: np.ndarray) -> float:
    """``1 / sum w^2`` of normalised weights (0 if all are 0)."""
    squares = float(np.dot(weights, weights))
    return 1.0 / squares if squares > 0 else 0.0


class Probe:
    """Wraps the MPPI module's weighting functions and keeps one record per importance step."""

    def __init__(self) -> None:
        self.records: list[dict[str, float]] = []
        self._pending: dict[str, float] = {}
        self._originals = {
            name: getattr(mppi, name) for name in ("importance_step", "lexicographic_weights", "adaptive_lambda")
        }
        # mode_importance_step imports it from the modes module at each call: wrapped there.
        self._original_constrained = modes.constrained_lambda
        # The road MPPI's fixed path weights inside one compiled call: its iteration is wrapped.
        self._original_road_iterate = road_mppi.RoadMPPIPlanner._iterate

    def install(self) -> None:
        original_step = self._originals["importance_step"]
        original_lex = self._originals["lexicographic_weights"]
        original_adaptive = self._originals["adaptive_lambda"]

        def importance_step(config, costs, controls, weights_out):
            nominal, value = original_step(config, costs, controls, weights_out)
            record = {"ess": float(value), "samples": float(np.isfinite(costs).sum()), **self._pending}
            self._pending = {}
            self.records.append(record)
            return nominal, value

        def lexicographic_weights(mode, task, kl, task_temperature):
            weights = original_lex(mode, task, kl, task_temperature)
            feasible = modes.lexicographic_feasible(task, mode.slack) & np.isfinite(kl)
            task_on_f = modes.softmax_weights(np.where(feasible, task, np.inf), task_temperature)
            self.records.append(
                {
                    "ess": ess(weights),
                    "feasible": float(feasible.sum()),
                    "task_ess_on_feasible": ess(task_on_f),
                    "task_ess_all": ess(modes.softmax_weights(task, task_temperature)),
                    "samples": float(np.isfinite(task).sum()),
                }
            )
            return weights

        def adaptive_lambda(mode, task, kl, closeness, temperature_of=None, floor=0.0):
            value = original_adaptive(mode, task, kl, closeness, temperature_of, floor)
            self._pending = {
                "lambda_t": float(value),
                "iqr_task": modes.robust_spread(task),
                "iqr_kl": modes.robust_spread(kl),
                "closeness": float(closeness),
            }
            return value

        original_constrained = self._original_constrained

        def constrained_lambda(slack, task, kl, temperature_of, saturation=None):
            value = original_constrained(slack, task, kl, temperature_of, saturation)
            self._pending = {"lambda_star": float(value), "iqr_task": modes.robust_spread(task)}
            self._pending["iqr_kl"] = modes.robust_spread(kl)
            self._pending["task_ess_all"] = ess(modes.softmax_weights(task, temperature_of(task)))
            finite = np.isfinite(task) & np.isfinite(kl)
            top = modes.WEIGHT_SHIFT_BRACKET[1] * modes.robust_spread(task[finite]) / modes.robust_spread(kl[finite])
            # isclose: the rule computes the top in another order of the same operations (1 ulp)
            self._pending["lambda_star_at_top"] = float(np.isclose(value, top, rtol=1e-12, atol=0.0))
            self._pending["lambda_star_zero"] = float(value == 0.0)
            return value

        modes.constrained_lambda = constrained_lambda
        mppi.importance_step = importance_step
        original_road_iterate = self._original_road_iterate
        records = self.records

        def road_iterate(planner, inputs):
            nominal, value = original_road_iterate(planner, inputs)
            records.append({"ess": float(value), "samples": float(np.isfinite(planner._costs).sum())})
            return nominal, value

        road_mppi.RoadMPPIPlanner._iterate = road_iterate
        mppi.lexicographic_weights = lexicographic_weights
        mppi.adaptive_lambda = adaptive_lambda

    def uninstall(self) -> None:
        for name, function in self._originals.items():
            setattr(mppi, name, function)
        modes.constrained_lambda = self._original_constrained
        road_mppi.RoadMPPIPlanner._iterate = self._original_road_iterate


def episode(experiment: str, run: Run) -> dict[str, object]:
    if experiment == "single-agent":
        from pa_compare.families.single_agent.episode import single_agent_episode
        from pa_compare.families.single_agent.scenario import SingleAgentScenario

        metrics, _ = single_agent_episode(SingleAgentScenario(), run)
        return metrics
    if experiment == "t-junction":
        from pa_compare.families.road.episode import run_road_episode

        metrics, _ = run_road_episode(run)
        return metrics
    from pa_compare.families.swapping.episode import run_multi_agent_episode

    metrics, _ = run_multi_agent_episode(run)
    return metrics


def quantiles(values: list[float]) -> dict[str, float]:
    array = np.asarray([v for v in values if np.isfinite(v)], dtype=float)
    if array.size == 0:
        return {"p10": float("nan"), "median": float("nan"), "p90": float("nan"), "n": 0}
    p10, p50, p90 = np.percentile(array, (10, 50, 90))
    return {
        "p10": float(p10),
        "median": float(p50),
        "p90": float(p90),
        "mean": float(array.mean()),
        "n": int(array.size),
    }


@contextlib.contextmanager
def mode_rules(overrides: dict):
    """Every ``PredictabilityMode.for_run`` (how a run's mode is built) with ``overrides`` applied."""
    original = modes.PredictabilityMode.__dict__["for_run"]

    def for_run(cls, kind, parameter):
        mode = original.__func__(cls, kind, parameter)
        return replace(mode, **overrides) if overrides and not mode.is_fixed else mode

    modes.PredictabilityMode.for_run = classmethod(for_run)
    try:
        yield
    finally:
        modes.PredictabilityMode.for_run = original


def measure(experiment: str, runs: int, prefixes: list[str] | None = None) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for label, kind, parameter, overrides in VARIANTS:
        if prefixes and not any(label.startswith(prefix) for prefix in prefixes):
            continue
        probe = Probe()
        probe.install()
        metrics_per_seed = []
        started = time.perf_counter()
        try:
            with mode_rules(overrides):
                for seed in range(runs):
                    run = Run(experiment, "mppi", parameter, seed, seed, kind)
                    metrics = episode(experiment, run)
                    metrics_per_seed.append({key: float(metrics[key]) for key in METRICS if key in metrics})
        finally:
            probe.uninstall()
        columns: dict[str, list[float]] = defaultdict(list)
        for record in probe.records:
            for key, value in record.items():
                columns[key].append(value)
        out[label] = {
            "steps": {key: quantiles(values) for key, values in columns.items()},
            "metrics": metrics_per_seed,
            "wall_s": time.perf_counter() - started,
        }
        if "ess" in columns and "feasible" in columns:
            ratio = np.asarray(columns["ess"]) / np.asarray(columns["feasible"])
            out[label]["steps"]["ess_over_feasible"] = quantiles(list(ratio))
        print(f"{experiment} {label}: {len(probe.records)} importance steps, {out[label]['wall_s']:.0f} s", flush=True)
    return out


def table(experiment: str, result: dict[str, dict]) -> str:
    keys = (
        "samples",
        "ess",
        "feasible",
        "ess_over_feasible",
        "task_ess_on_feasible",
        "task_ess_all",
        "lambda_t",
        "lambda_star",
        "iqr_task",
        "iqr_kl",
    )
    shares = ("lambda_star_at_top", "lambda_star_zero")  # 0/1 per step: their mean is a share of steps
    header = [*keys, *(f"share {name}" for name in shares), *(f"mean {name}" for name in METRICS)]
    lines = [f"## {experiment}", "", "| variant | " + " | ".join(header) + " |", "|---" * (len(header) + 1) + "|"]
    for label, entry in result.items():
        cells = []
        for key in keys:
            q = entry["steps"].get(key)
            cells.append("-" if q is None or q["n"] == 0 else f"{q['median']:.3g} ({q['p10']:.3g}-{q['p90']:.3g})")
        for key in shares:
            q = entry["steps"].get(key)
            cells.append("-" if q is None or q["n"] == 0 else f"{q['mean']:.2f}")
        for name in METRICS:
            values = [seed[name] for seed in entry["metrics"] if name in seed]
            cells.append(f"{np.mean(values):.4g}" if values else "-")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--out", type=Path, default=HERE / "ess.json")
    parser.add_argument("--variants", default="", help="comma-separated labels' prefixes to run (default: all)")
    parser.add_argument("experiments", nargs="*", default=list(EXPERIMENTS), help="also: t-junction")
    args = parser.parse_args(argv)
    prefixes = [prefix for prefix in args.variants.split(",") if prefix]
    results = {name: measure(name, args.runs, prefixes) for name in args.experiments}
    for name, result in results.items():
        print(table(name, result), "\n", sep="")
    # Merged into an existing file per experiment and variant (a rerun of some replaces only those).
    merged = json.loads(args.out.read_text()) if args.out.is_file() else {}
    for name, result in results.items():
        merged.setdefault(name, {}).update(result)
    args.out.write_text(json.dumps(merged, indent=1))
    print("wrote", args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
